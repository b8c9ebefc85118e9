"""Tracker bounds under a huge scan: 10,000 untagged detections against 10,000 tracks (the issue's
target: under 1 s, was ~1,300 s with one solve per pair), and 10,000 detections refused at the
per-scan cap (target: under 10 ms). Median of ``--repeat`` runs, each on a fresh manager.

    .venv/bin/python bench/tracker_scale.py [--repeat 3] [--json bench/results/tracker_scale.json]
"""

from __future__ import annotations

import argparse
import statistics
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
    print(f"{'case':<40} {'median s':>9} {'target s':>9}")
    out = {"machine": machine(), "repeat": args.repeat, "cases": {}}
    for name, (samples, target) in rows.items():
        med = statistics.median(samples)
        print(f"{name:<40} {med:9.4f} {target:9.2f}")
        out["cases"][name] = {"median_s": med, "samples_s": samples, "target_s": target, "met": med < target}
    write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
