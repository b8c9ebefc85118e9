"""A flooding, never-reading client against a flying client's position stream (issue 13).

A real-time ``sim_vehicle`` (its own process, speed-up 1) serves two TCP clients: the *flyer*
reads everything; the *flooder* (its own process) sends PARAM_REQUEST_LIST, REQUEST_MESSAGE and
SET_MESSAGE_INTERVAL(HEARTBEAT / LOCAL_POSITION_NED, -1) as fast as the vehicle takes them and
never reads. For a window of wall time, with and without the flood, it reports the flyer's
LOCAL_POSITION_NED rate (nominal 10 Hz), the longest wall-time gap between two of them, the
flyer's HEARTBEAT count and the vehicle's CPU use (user + system seconds per wall second, from
``/proc``). Prints a table and writes ``bench/results/sim_flood.json``.

    python bench/sim_flood.py [--window-s 10]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.testing import VehicleProcess, stop_process

RESULTS = Path(__file__).parent / "results" / "sim_flood.json"
FLOODER = Path(__file__).parents[1] / "tests" / "test_sim_routing.py"


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(port: int, pid: int, window_s: float) -> dict[str, float]:
    sock = socket.create_connection(("127.0.0.1", port))
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    stamps: list[float] = []
    beats = 0
    try:
        settle = time.monotonic() + 1.0
        while time.monotonic() < settle:
            if select.select([sock], [], [], 0.1)[0]:
                sock.recv(1 << 16)
        cpu0, start = cpu_s(pid), time.monotonic()
        while (left := start + window_s - time.monotonic()) > 0:
            if not select.select([sock], [], [], min(left, 0.2))[0]:
                continue
            data = sock.recv(1 << 16)
            now = time.monotonic()
            for m in parser.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "LOCAL_POSITION_NED":
                    stamps.append(now)
                beats += kind == "HEARTBEAT"
        cpu = (cpu_s(pid) - cpu0) / window_s
    finally:
        sock.close()
    gaps = [b - a for a, b in itertools.pairwise(stamps)] or [window_s]
    return {
        "position_hz": len(stamps) / window_s,
        "max_gap_s": max(gaps),
        "heartbeats": beats,
        "vehicle_cpu_s_per_s": cpu,
    }


def flooder_code() -> str:
    text = FLOODER.read_text()
    return text.split('FLOODER = r"""', 1)[1].split('"""', 1)[0]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--window-s", type=float, default=10.0, help="measured wall time per case (default 10)")
    args = p.parse_args()
    rows = {}
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"]) as vehicle:
        assert vehicle.proc is not None
        pid = vehicle.proc.pid
        rows["quiet"] = measure(vehicle.port, pid, args.window_s)
        flood = subprocess.Popen(
            [sys.executable, "-c", flooder_code(), str(vehicle.port), str(args.window_s + 5)],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert flood.stdout is not None and "flooding" in flood.stdout.readline()
            rows["flood"] = measure(vehicle.port, pid, args.window_s)
        finally:
            stop_process(flood)
    print(f"sim_vehicle, real time x1, window {args.window_s:g} s (wall)")
    print(f"{'case':<8} {'LPN Hz':>8} {'max gap s':>10} {'HEARTBEATs':>11} {'vehicle CPU s/s':>16}")
    for name, r in rows.items():
        print(
            f"{name:<8} {r['position_hz']:>8.2f} {r['max_gap_s']:>10.3f} {r['heartbeats']:>11d} "
            f"{r['vehicle_cpu_s_per_s']:>16.3f}"
        )
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"window_s": args.window_s, **rows}, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
