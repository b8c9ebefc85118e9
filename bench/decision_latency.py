"""Decision latency, first part: Kalman tracker update + LSTM intent inference for 5 tracks.

One decision = one ``TrackManager.step`` with a scan of 5 hostile detections (position and
velocity, ADS-B style), one ``HistoryBuffer.push`` and one ``IntentPredictor.predict`` on the 5
windows (features, LSTM, decoding). Scans come from a seeded world rollout, so the inputs are
realistic. Each pass starts a fresh tracker; the first window-fill steps of a pass are not timed.
Reports p50/p99 (and mean) in microseconds per decision, prints a table, and writes
``bench/results/decision_latency.json``.

    python bench/decision_latency.py                 # 3000 timed decisions
    python bench/decision_latency.py --quick         # 300, for a smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from icsrl_mav.intent.predictor import HistoryBuffer, IntentPredictor
from icsrl_mav.scenario import get_scenario
from icsrl_mav.tracking import Detection, TrackerConfig, TrackManager
from icsrl_mav.world import World


def record_scans(steps: int, seed: int) -> tuple[list[list[Detection]], np.ndarray]:
    """``steps`` scans of every hostile of one world (friendly flying straight ahead) and its own states."""
    config = get_scenario("static")
    try:
        world = World(config, n=1, seed=seed, measure_all=True)
    except TypeError:
        world = World(config, n=1, seed=seed)
    scans, own = [], []
    for _ in range(steps):
        pos, vel = world.meas_pos[0], world.meas_vel[0]
        scans.append(
            [Detection(float(p[0]), float(p[1]), float(v[0]), float(v[1]), track_id=f"ICAO{j:02d}")
             for j, (p, v) in enumerate(zip(pos, vel, strict=True))]
        )  # fmt: skip
        heading = float(world.heading[0])
        own.append([*world.pos[0], world.speed[0] * np.cos(heading), world.speed[0] * np.sin(heading)])
        world.step(np.zeros((1, 2)))
    return scans, np.asarray(own, dtype=float)


def percentiles(samples_s: list[float]) -> dict[str, float]:
    us = np.asarray(samples_s) * 1e6
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(us.mean()),
        "n": int(us.size),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=Path("policies/intent"), help="intent checkpoint dir")
    parser.add_argument("--decisions", type=int, default=3000, help="timed decisions")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the recorded world")
    parser.add_argument("--quick", action="store_true", help="300 decisions (smoke test)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "decision_latency.json")
    args = parser.parse_args()
    decisions = 300 if args.quick else args.decisions

    torch.set_num_threads(args.threads)
    predictor = IntentPredictor.load(args.checkpoint)
    window = predictor.layout.window_steps
    dt_s = predictor.layout.dt_s
    pass_steps = 300
    scans, own = record_scans(pass_steps, args.seed)

    tracker_s: list[float] = []
    intent_s: list[float] = []
    total_s: list[float] = []
    while len(total_s) < decisions:
        manager = TrackManager(TrackerConfig())
        buffer = HistoryBuffer(window, dt_s)
        for step in range(pass_steps):
            t_s = step * dt_s
            t0 = time.perf_counter()
            result = manager.step(t_s, scans[step])
            buffer.push(t_s, result.tracks, own[step])
            t1 = time.perf_counter()
            ids, track, own_hist = buffer.windows()
            if ids:
                predictor.predict(track, own_hist)
            t2 = time.perf_counter()
            if step >= window - 1:
                assert len(ids) == 5, ids
                tracker_s.append(t1 - t0)
                intent_s.append(t2 - t1)
                total_s.append(t2 - t0)
            if len(total_s) >= decisions:
                break

    result = {
        "what": "tracker update (5 detections) + intent LSTM inference (5 tracks) per decision",
        "tracks": 5,
        "window_steps": window,
        "horizon_steps": predictor.layout.horizon_steps,
        "hidden_size": predictor.model.config.hidden_size,
        "torch_threads": args.threads,
        "tracker_update": percentiles(tracker_s),
        "intent_inference": percentiles(intent_s),
        "total": percentiles(total_s),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "command": "python bench/decision_latency.py" + (" --quick" if args.quick else ""),
    }
    print(f"decision latency, 5 tracks, {len(total_s)} decisions, torch threads {args.threads}")
    print(f"{'stage':<18}{'p50 (us)':>10}{'p99 (us)':>10}{'mean (us)':>11}")
    for name in ("tracker_update", "intent_inference", "total"):
        r = result[name]
        print(f"{name:<18}{r['p50_us']:>10.0f}{r['p99_us']:>10.0f}{r['mean_us']:>11.0f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
