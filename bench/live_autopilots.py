"""Live missions against the real autopilots: decisions on time, setpoint gaps, link drops.

Each run is a whole ``icsrl fly --method ics --threats sim:SEED`` mission, as a user flies it, against
ArduCopter SITL and PX4 SITL with SIH (``icsrl_mav/sitl.py`` finds the builds: ``ICSRL_ARDUCOPTER_SITL``,
``ICSRL_PX4_SITL`` or the bundles in ``ICSRL_SITL_BUNDLES``), and, as the reference, ``sim_vehicle``
in real time at the same speed-up. From the mission's own logs:

- decision lateness (vehicle time from a decision step's time to the decision: fly decides on the
  first own fix at or after it) p50 / p99 / max, the share within 0.15 s ("on time"), and steps
  with no decision at all;
- setpoint gaps (wall time between consecutive setpoints fly sent, from the tlog's stamps) p50 /
  p99 / max, and the largest gap in the vehicle's time (x speed-up) beside its setpoint
  time-out (ArduCopter's GUID_TIMEOUT 3 s; PX4's offboard loss COM_OF_LOSS_T, 1 s x speed-up);
- link drops, the outcome and the wall time of the whole command.

Usage: ``python bench/live_autopilots.py [--scenarios static,contested] [--speedup 5]
[--json bench/results/live_autopilots.json]``. A build that is not found is reported and skipped.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _timing import percentiles, write_json

from icsrl_mav import sitl
from icsrl_mav.link.mavlink import GCS_SYSTEM_ID
from icsrl_mav.link.tlog import decode_tlog
from sim_vehicle.testing import VehicleProcess

DECISION_STEP_S = 1.0
ON_TIME_S = 0.15
"""A decision within this much vehicle time of its step counts as on time (one 10 Hz fix interval
and a half: fly decides on the first fix at or after the step's time)."""
SEED = {"arducopter": "sim:4711", "px4": "sim:7", "sim_vehicle": "sim:4711"}


def fly(address: str, out: Path, scenario: str, threats: str) -> dict[str, Any]:
    out.mkdir(parents=True)
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "icsrl_mav", "fly", "--connect", address, "--method", "ics", "--scenario", scenario,
         "--threats", threats, "--log", str(out), "--json", str(out / "summary.json")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    wall_s = time.monotonic() - started
    if not (out / "summary.json").is_file():
        return {"error": (done.stdout + done.stderr)[-800:], "exit_code": done.returncode, "wall_s": wall_s}
    summary = json.loads((out / "summary.json").read_text())
    rows = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    decisions = [r["t_s"] for r in rows]
    # lateness: a decision's time past its step's (first decision + step x 1 s); fly decides on the
    # first own fix at or after that time, so up to one fix interval (0.1 s at 10 Hz) is on time
    late = [r["t_s"] - (rows[0]["t_s"] + (r["step"] - rows[0]["step"]) * DECISION_STEP_S) for r in rows]
    sent = [
        t_s
        for t_s, m in decode_tlog(out / "flight.tlog")
        if m.get_srcSystem() == GCS_SYSTEM_ID and m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]
    intervals = np.diff(decisions)
    gaps = np.diff(sent)
    return {
        "outcome": summary["outcome"],
        "exit_code": summary["exit_code"],
        "mission_time_s": summary["mission_time_s"],
        "decisions": summary["decisions"],
        "link_drops": summary["link_drops"],
        "scale": summary["scale"],
        "wall_s": round(wall_s, 1),
        "decision_interval": percentiles(intervals, "s"),
        "decision_late": percentiles(late, "s"),
        "decisions_on_time": float(np.mean(np.asarray(late) <= ON_TIME_S)),
        "steps_skipped": int(rows[-1]["step"] - rows[0]["step"] + 1 - len(rows)),
        "setpoint_gap": percentiles(gaps, "ms"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default="static,contested")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results: dict[str, Any] = {"speedup": args.speedup, "runs": []}
    scratch = Path(tempfile.mkdtemp(prefix="icsrl-bench-live-"))
    vehicles: list[tuple[str, Any]] = []
    for kind, find, cls in (
        ("arducopter", sitl.find_arducopter, sitl.ArduCopterSitl),
        ("px4", sitl.find_px4, sitl.Px4Sih),
    ):
        build = find()
        if isinstance(build, sitl.Missing):
            print(f"{kind}: skipped ({build.reason})")
            results[f"{kind}_skipped"] = build.reason
            continue
        vehicles.append((kind, lambda cls=cls, build=build: cls(build, speedup=args.speedup)))
    vehicles.append(
        ("sim_vehicle", lambda: VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--speedup", f"{args.speedup:g}"))
    )
    print(f"{'vehicle':12} {'scenario':10} {'outcome':9} {'wall s':>7} {'on time':>8} {'late p99 s':>10} "
          f"{'gap p50 ms':>10} {'gap p99 ms':>10} {'gap max ms':>10} {'drops':>5}")  # fmt: skip
    for kind, start in vehicles:
        for scenario in args.scenarios.split(","):
            with start() as vehicle:  # a fresh vehicle for each mission
                run = {"vehicle": kind, "scenario": scenario}
                run.update(fly(vehicle.address, scratch / f"{kind}-{scenario}", scenario, SEED[kind]))
            results["runs"].append(run)
            if "error" in run:
                print(f"{kind:12} {scenario:10} failed (exit {run['exit_code']}): {run['error'][-200:]}")
                continue
            gap, late = run["setpoint_gap"], run["decision_late"]
            print(f"{kind:12} {scenario:10} {run['outcome']:9} {run['wall_s']:7.1f} {run['decisions_on_time']:8.1%} "
                  f"{late['p99_s']:10.3f} {gap['p50_ms']:10.1f} {gap['p99_ms']:10.1f} {gap['max_ms']:10.1f} "
                  f"{run['link_drops']:5d}")  # fmt: skip
    write_json(args.json, results)


if __name__ == "__main__":
    main()
