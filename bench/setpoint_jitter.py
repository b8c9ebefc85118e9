"""Setpoint-stream jitter at 20 Hz over loopback: how far each send falls from a fixed-rate grid.

A real-time ``sim_vehicle`` (its own process, speed-up 1: no shared GIL) is connected with
``runtime.open_session`` (a real-time session); the stream is the live loop's: send a
velocity + yaw-rate setpoint, then ``Session.advance(1 / rate)`` reading telemetry until the
next tick of the fixed-rate schedule. The send times are taken in the ground station's send
callback; jitter = |interval - 1 / rate|. Target of the issue: p99 <= 2 ms.

Usage: ``python bench/setpoint_jitter.py [--seconds 20] [--rate-hz 20] [--json bench/results/setpoint_jitter.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from icsrl_mav.link.setpoint import velocity_target
from icsrl_mav.runtime import open_session
from sim_vehicle.testing import VehicleProcess


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate-hz", type=float, default=20.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    tick = 1.0 / args.rate_hz
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"]) as sim:
        session = open_session(sim.address)
        sent: list[float] = []
        try:
            for _ in range(round(args.seconds * args.rate_hz)):
                session.send(velocity_target(5.0, 0.0, yaw_rate_rad_s=0.0))
                sent.append(time.perf_counter())
                session.advance(tick)
        finally:
            session.close()
    intervals = np.diff(np.array(sent))
    jitter_ms = np.abs(intervals - tick) * 1e3
    p50, p99, worst = (float(np.percentile(jitter_ms, q)) for q in (50, 99, 100))
    mean_rate = 1.0 / float(intervals.mean())
    print(
        f"{len(sent)} setpoints at {args.rate_hz:g} Hz: mean rate {mean_rate:.3f} Hz, jitter p50 {p50:.3f} ms, "
        f"p99 {p99:.3f} ms, max {worst:.3f} ms (target p99 <= 2 ms); load {os.getloadavg()[0]:.2f}"
    )
    if args.json:
        out = {
            "rate_hz": args.rate_hz,
            "setpoints": len(sent),
            "mean_rate_hz": round(mean_rate, 4),
            "jitter_ms_p50": round(p50, 4),
            "jitter_ms_p99": round(p99, 4),
            "jitter_ms_max": round(worst, 4),
            "load_average": os.getloadavg(),
            "python": platform.python_version(),
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
