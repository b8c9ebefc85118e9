"""Setpoint-stream jitter at 20 Hz over loopback: how far each send falls from a fixed-rate grid.

A real-time ``sim_vehicle`` (its own process, speed-up 1: no shared GIL) is connected with
``runtime.open_session`` (a real-time session); the stream is the live loop's: send a
velocity + yaw-rate setpoint, then ``Session.advance(1 / rate)`` reading telemetry until the
next tick of the fixed-rate schedule. The send times are taken in the ground station's send
callback; jitter = |interval - 1 / rate|. Target of the issue: p99 <= 2 ms.

``--compare`` alternates, every 20 ticks of one stream, between ``advance`` as shipped (it
sleeps in ``select`` until ``SPIN_BEFORE_TICK_S`` before the tick, then spins) and a plain
``select`` until the tick (``SPIN_BEFORE_TICK_S = 0``), so both see the same machine load. The
garbage collector's pauses are counted too (``gc.callbacks``).

Usage: ``python bench/setpoint_jitter.py [--seconds 20] [--rate-hz 20] [--compare]
[--json bench/results/setpoint_jitter.json]``.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
from pathlib import Path

from _timing import percentiles, write_json

from icsrl_mav.link import session as session_module
from icsrl_mav.link.setpoint import velocity_target
from icsrl_mav.runtime import open_session
from sim_vehicle.testing import VehicleProcess

SWITCH_EVERY = 20


class GcPauses:
    """Every garbage collection during the run: (generation, seconds)."""

    def __init__(self) -> None:
        self.pauses: list[tuple[int, float]] = []
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.pauses.append((int(info["generation"]), time.perf_counter() - self._t0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate-hz", type=float, default=20.0)
    ap.add_argument("--compare", action="store_true", help="alternate shipped (spin) and plain select waits")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    tick = 1.0 / args.rate_hz
    spin_s = session_module.SPIN_BEFORE_TICK_S
    jitter: dict[str, list[float]] = {"shipped": [], "plain": []}
    gc_pauses = GcPauses()
    gc.callbacks.append(gc_pauses)
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"]) as sim:
        session = open_session(sim.address)
        last, mode = None, "shipped"
        try:
            for i in range(round(args.seconds * args.rate_hz)):
                session.send(velocity_target(5.0, 0.0, yaw_rate_rad_s=0.0))
                now = time.perf_counter()
                if args.compare and i % SWITCH_EVERY == 0:
                    mode = "plain" if mode == "shipped" else "shipped"
                    session_module.SPIN_BEFORE_TICK_S = spin_s if mode == "shipped" else 0.0
                elif last is not None:
                    jitter[mode].append(abs(now - last - tick))
                last = now
                session.advance(tick)
        finally:
            session_module.SPIN_BEFORE_TICK_S = spin_s
            session.close()
    gc.callbacks.remove(gc_pauses)
    out: dict = {"rate_hz": args.rate_hz, "seconds": args.seconds, "spin_before_tick_s": spin_s}
    load = os.getloadavg()[0]
    for mode, samples in jitter.items():
        if not samples:
            continue
        stats = percentiles(samples, "ms")
        out[f"jitter_{mode}"] = stats
        print(
            f"{mode:8s} {stats['n']:5d} intervals at {args.rate_hz:g} Hz: jitter p50 {stats['p50_ms']:.3f} ms, "
            f"p99 {stats['p99_ms']:.3f} ms, max {stats['max_ms']:.3f} ms (target p99 <= 2 ms); load {load:.2f}"
        )
    worst_gc = max((s for _, s in gc_pauses.pauses), default=0.0)
    out["gc"] = {"collections": len(gc_pauses.pauses), "max_pause_ms": worst_gc * 1e3}
    print(f"gc: {len(gc_pauses.pauses)} collections, longest {worst_gc * 1e3:.3f} ms")
    write_json(args.json, out)


if __name__ == "__main__":
    main()
