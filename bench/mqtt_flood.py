"""Setpoint gaps of ``icsrl fly --threats mqtt://`` under a flood of MQTT track messages (issue 24).

Each case is a whole ``icsrl fly --method ics`` mission against a fresh ``sim_vehicle`` (real time x
``--speedup``), run by ``bench/live_autopilots.py``'s :func:`fly` (which also reads the setpoint gaps
from the mission's tlog), its hostiles from a real Mosquitto on loopback (tests/mosquitto.py):
three real tracks at 10 Hz (tests/test_mqtt_fuzz.py's ``RealTracks``) and, but for the quiet case,
the fuzzer's flood in its own process (``FloodProcess``: distinct ICAO addresses at ``RATE`` msg/s,
one in 20 a hostile message, written by a bare MQTT publisher, ``tests/mqtt_raw.py``, so that the
flood reaches the broker at its rate without taking the CPU fly needs). Reported per case:

- setpoint gaps (wall time between consecutive setpoints fly sent) p50 / p99 / max, ms; the
  target is p99 <= 100 ms at 2,000 msg/s (fly streams at 20 Hz: 50 ms);
- fly's RSS (``/proc/PID/status``, sampled every 0.2 s): its last sample and its peak;
- what fly's feed did (accepted, rejected by kind, dropped unread, expired) and what the flood
  process handed to the broker;
- the load average (1 min) before and after; the CPU seconds fly used per wall second, and the
  seconds its loop thread waited for a CPU while runnable, per wall second (``/proc/PID/schedstat``):
  on a shared machine that wait, not fly's own work, is what stretches a gap.

Usage: ``python bench/mqtt_flood.py [--rates 0,500,2000] [--repeat 1] [--speedup 5]
[--json bench/results/mqtt_flood.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from _timing import write_json
from live_autopilots import fly

from sim_vehicle.testing import VehicleProcess

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from mosquitto import Mosquitto  # tests/mosquitto.py
from test_mqtt_fuzz import SEED, FloodProcess, RealTracks, RssSampler, mqtt_link

RESULTS = Path(__file__).parent / "results" / "mqtt_flood.json"
TARGET_P99_MS = 100.0


def find_fly(parent: int, wall_s: float = 60.0) -> int | None:
    """The pid of the ``icsrl_mav fly`` child of process ``parent`` (started by :func:`fly`)."""
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        for task in Path(f"/proc/{parent}/task").iterdir():
            try:
                children = (task / "children").read_text().split()
            except FileNotFoundError:  # a thread that ended meanwhile
                continue
            for pid in children:
                try:
                    argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                except FileNotFoundError:
                    continue
                if b"icsrl_mav" in argv and b"fly" in argv:
                    return int(pid)
        time.sleep(0.05)
    return None


def cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except FileNotFoundError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_wait_s(pid: int) -> float | None:
    """Seconds the main thread of ``pid`` (fly's loop, which sends the setpoints) has waited to run
    while runnable (``/proc/PID/schedstat``, its second field): the machine's share of a gap."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[1]) / 1e9
    except FileNotFoundError:
        return None


def wait_for_decision(log: Path, alive: threading.Thread, wall_s: float = 300.0) -> bool:
    """Whether fly wrote its first decision (the mission started) into ``log``, polled."""
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline and alive.is_alive():
        if log.is_file() and log.stat().st_size > 0:
            return True
        time.sleep(0.1)
    return False


def run_case(
    broker: Mosquitto, rate_hz: float, speedup: float, window_s: float, out: Path, seed: int
) -> dict[str, Any]:
    """One mission: the flood from its first decision, the operator's stop ``window_s`` later."""
    real = RealTracks(mqtt_link(broker, "feeder")).start()
    operator = mqtt_link(broker, "icsrl")
    run: dict[str, Any] = {}
    flood, flooded, rss = None, {}, None
    try:
        with VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--speedup", f"{speedup:g}") as vehicle:
            mission = threading.Thread(target=lambda: run.update(fly(vehicle.address, out, "static", broker.url())))
            mission.start()
            pid = find_fly(os.getpid())
            if pid is not None and wait_for_decision(out / "decisions.jsonl", mission):
                rss = RssSampler(pid).start()
                load_before, cpu_before, t0 = os.getloadavg()[0], cpu_s(pid), time.monotonic()
                wait_before = run_wait_s(pid)
                flood = FloodProcess(broker.url("icsrl"), seed, rate_hz, 3600.0).start() if rate_hz > 0 else None
                mission.join(window_s)
                cpu_after, wait_after, t1 = cpu_s(pid), run_wait_s(pid), time.monotonic()
                operator.publish("icsrl/command", b'{"command": "stop"}', qos=1)
                run["load_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
                if cpu_before is not None and cpu_after is not None:
                    run["fly_cpu_s_per_s"] = round((cpu_after - cpu_before) / (t1 - t0), 3)
                if wait_before is not None and wait_after is not None:
                    run["fly_run_wait_s_per_s"] = round((wait_after - wait_before) / (t1 - t0), 3)
            mission.join(180.0)
            if flood is not None:
                flooded = flood.result()
    finally:
        if flood is not None:
            flood.stop()
        if rss is not None:
            rss.stop()
        real.stop()
        for link in (real.link, operator):
            link.close()
    if rss is not None and rss.samples:
        kb = [k for _, k in rss.samples]
        run |= {"rss_flood_start_mb": round(kb[0] / 1024, 1), "rss_max_mb": round(max(kb) / 1024, 1)}
    summary_path = out / "summary.json"
    if summary_path.is_file():
        threats = json.loads(summary_path.read_text()).get("mqtt", {}).get("threats", {})
        run["feed"] = {k: threats.get(k) for k in ("accepted", "rejected", "rejected_by_kind", "dropped", "expired")}
    run["flood"] = {k: v for k, v in flooded.items() if k != "mixed"}
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", default="0,500,2000", help="flood rates, msg/s (0: no flood)")
    ap.add_argument("--repeat", type=int, default=1, help="missions per rate (interleaved)")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--window-s", type=float, default=30.0, help="wall s from the first decision to the stop")
    ap.add_argument("--json", type=Path, default=RESULTS)
    args = ap.parse_args()
    rates = [float(r) for r in args.rates.split(",")]
    scratch = Path(tempfile.mkdtemp(prefix="icsrl-bench-mqtt-flood-"))
    results: dict[str, Any] = {
        "speedup": args.speedup,
        "window_s": args.window_s,
        "target_p99_ms": TARGET_P99_MS,
        "runs": [],
    }
    print(f"{'flood msg/s':>11} {'outcome':9} {'gap p50 ms':>10} {'gap p99 ms':>10} {'gap max ms':>10} "
          f"{'RSS MB':>7} {'max MB':>7} {'fly CPU':>7} {'CPU wait':>8} {'load':>11} {'to broker/s':>11} "
          f"{'accepted':>8} {'rejected':>8} {'unread':>6}")  # fmt: skip
    with Mosquitto() as broker:
        for i in range(args.repeat):
            for rate in rates:
                out = scratch / f"{len(results['runs'])}-rate{rate:g}"
                run = {"rate_hz": rate, **run_case(broker, rate, args.speedup, args.window_s, out, SEED + i)}
                results["runs"].append(run)
                if "error" in run:
                    print(f"{rate:11g} failed (exit {run['exit_code']}): {run['error'][-300:]}")
                    continue
                gap, feed, flood = run["setpoint_gap"], run.get("feed", {}), run["flood"]
                per_s = flood["link_sent"] / flood["wall_s"] if flood else 0.0
                keys = ("rss_flood_start_mb", "rss_max_mb", "fly_cpu_s_per_s", "fly_run_wait_s_per_s")
                rss0, rss1, cpu, wait = (run.get(k) or 0 for k in keys)
                load = "{:5.1f}-{:<5.1f}".format(*run.get("load_1min", (0, 0)))
                counts = [feed.get(k) or 0 for k in ("accepted", "rejected", "dropped")]
                print(f"{rate:11g} {run['outcome']:9} {gap['p50_ms']:10.1f} {gap['p99_ms']:10.1f} "
                      f"{gap['max_ms']:10.1f} {rss0:7.0f} {rss1:7.0f} {cpu:7.2f} {wait:8.2f} {load} {per_s:11.0f} "
                      f"{counts[0]:8d} {counts[1]:8d} {counts[2]:6d}")  # fmt: skip
    write_json(args.json, results)


if __name__ == "__main__":
    main()
