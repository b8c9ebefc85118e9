"""Lockstep speed of ``sim_vehicle``: vehicle seconds flown per wall second, client over loopback TCP.

The vehicle runs as its own process (``python -m sim_vehicle --lockstep``); a pymavlink client
takes off, then for each decision step sends one SET_POSITION_TARGET_LOCAL_NED (velocity +
yaw rate, as the ICS-RL pipeline does) and the step request (COMMAND_LONG 31010), and waits
for the step's COMMAND_ACK, reading all telemetry the vehicle sent meanwhile. Three client
set-ups:

- ``mavutil``: pymavlink's ``recv_match`` (reads the TCP stream a frame at a time), default rates;
- ``buffered``: ``icsrl_mav.link.lockstep.LockstepClient`` (reads in 64 KiB chunks), default rates;
- ``decision-rate``: buffered, with SET_MESSAGE_INTERVAL cutting telemetry to what one decision
  needs (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ADSB_VEHICLE at 1 Hz; HEARTBEAT 1 Hz; rest off).

Wall-clock speed-up depends on what else runs on the machine (the load average is recorded);
``speedup_one_core_cpu_bound`` divides vehicle time by the CPU time vehicle and client used
together, i.e. the speed-up on one otherwise idle core, which does not.

Each case runs ``--repeat`` times; the fastest run is reported (with the median beside it).

Usage: ``python bench/sim_speed.py [--steps 300] [--repeat 3] [--json bench/results/sim_speed.json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.lockstep import LOCKSTEP_STEP_CMD, LockstepClient
from icsrl_mav.link.mavlink import connect
from icsrl_mav.link.setpoint import velocity_target
from sim_vehicle.config import DEFAULT_RATES_HZ, VehicleConfig
from sim_vehicle.testing import VehicleProcess
from sim_vehicle.vehicle import GUIDED, STREAM_IDS

DECISION_RATE = {"HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ADSB_VEHICLE"}
TARGET_SPEEDUP = 200.0


def take_off(fc: LockstepClient) -> None:
    fc.step(2)
    for cmd, params in (
        (mav.MAV_CMD_DO_SET_MODE, (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)),
        (mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
        (mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 50.0)),
    ):
        ack = fc.command(cmd, *params)
        if ack.result != mav.MAV_RESULT_ACCEPTED:
            raise SystemExit(f"command {cmd} refused ({ack.result}): {fc.texts}")
    fc.step(15)


def mavutil_step(fc: LockstepClient, step_s: float) -> int:
    """One step read with pymavlink's recv_match; returns the number of messages received."""
    fc.conn.mav.command_long_send(1, 1, LOCKSTEP_STEP_CMD, 0, 1, step_s, 0, 0, 0, 0, 0)
    n = 0
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        msg = fc.conn.recv_match(blocking=True, timeout=1.0)
        if msg is None:
            continue
        n += 1
        if msg.get_type() == "COMMAND_ACK" and msg.command == LOCKSTEP_STEP_CMD:
            return n
    raise SystemExit("step not acknowledged within 10 s")


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc), 0.0 where unavailable."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_case(name: str, steps: int, step_s: float) -> dict[str, object]:
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--lockstep", "--epoch", "0") as vehicle:
        assert vehicle.proc is not None
        fc = LockstepClient(connect(vehicle.address))
        try:
            if name == "decision-rate":
                for stream, msg_id in STREAM_IDS.items():
                    interval_us = 1e6 if stream in DECISION_RATE else -1
                    fc.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
            take_off(fc)
            per_step: list[float] = []
            n_msgs = 0
            cpu_vehicle0, cpu_client0 = process_cpu_s(vehicle.proc.pid), time.process_time()
            t0 = time.perf_counter()
            for k in range(steps):
                ts = time.perf_counter()
                yaw_rate = 0.1 * math.sin(0.05 * k)
                fc.send(velocity_target(20.0, 5.0, yaw_rate_rad_s=yaw_rate))
                if name == "mavutil":
                    n_msgs += mavutil_step(fc, step_s)
                else:
                    n_msgs += len(fc.step(1, step_s).messages) + 1
                per_step.append(time.perf_counter() - ts)
            wall = time.perf_counter() - t0
            cpu_vehicle = process_cpu_s(vehicle.proc.pid) - cpu_vehicle0
            cpu_client = time.process_time() - cpu_client0
        finally:
            fc.close()
    vehicle_s = steps * step_s
    return {
        "client": name,
        "steps": steps,
        "step_s": step_s,
        "vehicle_s": vehicle_s,
        "wall_s": round(wall, 4),
        "speedup": round(vehicle_s / wall, 1),
        "vehicle_cpu_s": round(cpu_vehicle, 3),
        "client_cpu_s": round(cpu_client, 3),
        # Load-independent: the speed-up if vehicle and client had one otherwise idle core to share.
        "speedup_one_core_cpu_bound": round(vehicle_s / max(cpu_vehicle + cpu_client, 1e-9), 1),
        "messages_per_step": round(n_msgs / steps, 1),
        "step_wall_ms_mean": round(1e3 * statistics.fmean(per_step), 3),
        "step_wall_ms_p95": round(1e3 * sorted(per_step)[int(0.95 * len(per_step))], 3),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="decision steps per case (default 300)")
    parser.add_argument("--step-s", type=float, default=1.0, help="vehicle seconds per step (default 1.0)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per case; the best is reported (default 3)")
    parser.add_argument("--json", type=Path, default=Path(__file__).parent / "results" / "sim_speed.json")
    args = parser.parse_args()

    results = []
    for name in ("mavutil", "buffered", "decision-rate"):
        runs = [run_case(name, args.steps, args.step_s) for _ in range(args.repeat)]
        best_run = max(runs, key=lambda r: float(r["speedup"]))  # the run least disturbed by other load
        best_run["speedup_median_of_repeats"] = statistics.median(float(r["speedup"]) for r in runs)
        best_run["speedup_all_repeats"] = [r["speedup"] for r in runs]
        results.append(best_run)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{os.cpu_count()} CPUs, load average {load:.2f} before the run")
    header = (
        f"{'client':<14} {'speed-up':>9} {'median':>8} {'CPU-bound':>10} {'msgs/step':>10} {'ms/step':>8} {'p95 ms':>8}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r['client']:<14} {r['speedup']:>8.1f}x {r['speedup_median_of_repeats']:>7.1f}x "
            f"{r['speedup_one_core_cpu_bound']:>9.1f}x "
            f"{r['messages_per_step']:>10.1f} "
            f"{r['step_wall_ms_mean']:>8.2f} {r['step_wall_ms_p95']:>8.2f}"
        )
    best = max(float(r["speedup"]) for r in results)
    buffered = next(float(r["speedup"]) for r in results if r["client"] == "buffered")
    verdict = "met" if buffered >= TARGET_SPEEDUP else "MISSED"
    print(f"target >= {TARGET_SPEEDUP:.0f}x real time with default telemetry rates (buffered client): {verdict}")
    out = {
        "benchmark": "sim_vehicle lockstep speed (vehicle s per wall s), client streaming setpoints over loopback TCP",
        "target_speedup": TARGET_SPEEDUP,
        "best_speedup": best,
        "default_rates_hz": DEFAULT_RATES_HZ,
        "physics_rate_hz": VehicleConfig().physics_rate_hz,
        "load_average_before": load,
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "processor": platform.processor(),
        },
        "results": results,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
