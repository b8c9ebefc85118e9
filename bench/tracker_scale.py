"""Tracker bounds under a huge scan: 10,000 untagged detections against 10,000 tracks (the issue's
target: under 1 s, was ~1,300 s with one solve per pair), and 10,000 detections refused at the
per-scan cap (target: under 10 ms). Median of ``--repeat`` runs, each on a fresh manager.

The worst case (issue 24): every detection and every track at one point, so every pair is inside
every gate (caps raised to 10,000). Before the pair budget (``MAX_GATE_PAIRS``) this built all
10^8 pairs: 148 s and 8.3 GB; target: under 2 s and 1 GB. Also the default caps' own worst case,
1,000 x 1,000 at one point (every pair scored, the greedy ties handed to the walk; was 6.4 s).
Each crowded case runs in a fresh process so its peak RSS (``ru_maxrss``, the whole process:
Python, NumPy and SciPy included) is its own.

    .venv/bin/python bench/tracker_scale.py [--repeat 3] [--json bench/results/tracker_scale.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
from _timing import lap, machine, write_json

from icsrl_mav.tracking import Detection, TrackerConfig, TrackManager


def _grid(n: int, spacing_m: float) -> np.ndarray:
    side = int(np.ceil(np.sqrt(n)))
    north, east = np.divmod(np.arange(n), side)
    return np.stack([north, east], 1)[:n] * spacing_m


def untagged_scan(n: int) -> float:
    manager = TrackManager(TrackerConfig(use_velocity=False, max_detections_per_scan=n, max_tracks=n))
    truth = _grid(n, 1_000.0)
    manager.step(0.0, [Detection(*p) for p in truth.tolist()])
    rng = np.random.default_rng(0)
    noisy = truth[rng.permutation(n)] + rng.normal(0, 10.0, (n, 2))
    dets = [Detection(*p) for p in noisy.tolist()]
    samples: list[float] = []
    with lap(samples):
        result = manager.step(1.0, dets)
    assert len(result.tracks) == n and not result.born
    return samples[0]


def capped_scan(n: int, cap: int) -> float:
    manager = TrackManager(TrackerConfig(max_detections_per_scan=cap))
    dets = [Detection(float(i), 0.0, track_id=f"T{i}") for i in range(n)]
    samples: list[float] = []
    with lap(samples):
        result = manager.step(0.0, dets)
    assert len(result.rejections) == n - cap
    return samples[0]


def crowd_scan(n: int) -> tuple[float, int]:
    """One scan of ``n`` detections at one point against ``n`` tracks there: (seconds, rejections)."""
    manager = TrackManager(TrackerConfig(use_velocity=False, max_detections_per_scan=n, max_tracks=n))
    manager.step(0.0, [Detection(0.0, 0.0)] * n)
    dets = [Detection(0.0, 0.0)] * n
    samples: list[float] = []
    with lap(samples):
        result = manager.step(1.0, dets)
    assert len(result.tracks) == n and not result.born
    return samples[0], len(result.rejections)


def crowd_in_subprocess(n: int) -> dict[str, float]:
    """:func:`crowd_scan` in a fresh interpreter: its time, rejections and peak RSS (MB)."""
    code = (
        "import json, resource, sys; sys.path.insert(0, 'bench'); import tracker_scale as t; "
        f"s, r = t.crowd_scan({n}); "
        "print(json.dumps({'s': s, 'rejections': r, "
        "'rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--detections", type=int, default=10_000)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", type=Path, default=Path("bench/results/tracker_scale.json"))
    args = p.parse_args()
    rows = {
        f"{args.detections:,} untagged x {args.detections:,} tracks": (
            [untagged_scan(args.detections) for _ in range(args.repeat)],
            1.0,
        ),
        f"{args.detections:,} over a cap of 100": (
            [capped_scan(args.detections, 100) for _ in range(args.repeat)],
            0.01,
        ),
    }
    print(f"{'case':<48} {'median s':>9} {'target s':>9} {'peak RSS MB':>12} {'refused':>8}")
    out = {"machine": machine(), "repeat": args.repeat, "cases": {}}
    for name, (samples, target) in rows.items():
        med = statistics.median(samples)
        print(f"{name:<48} {med:9.4f} {target:9.2f} {'':>12} {'':>8}")
        out["cases"][name] = {"median_s": med, "samples_s": samples, "target_s": target, "met": med < target}
    for n, before in ((args.detections, {"s": 148.0, "rss_mb": 8300.0}), (1_000, {"s": 6.35, "rss_mb": 198.0})):
        runs = [crowd_in_subprocess(n) for _ in range(args.repeat)]
        med = statistics.median(r["s"] for r in runs)
        rss = max(r["rss_mb"] for r in runs)
        name = f"{n:,} at one point x {n:,} tracks there"
        print(f"{name:<48} {med:9.4f} {2.0:9.2f} {rss:12.0f} {runs[0]['rejections']:8d}")
        out["cases"][name] = {
            "median_s": med,
            "samples_s": [r["s"] for r in runs],
            "peak_rss_mb": rss,
            "refused": runs[0]["rejections"],
            "target_s": 2.0,
            "target_rss_mb": 1024.0,
            "met": med < 2.0 and rss < 1024.0,
            "before": before,
        }
    write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
