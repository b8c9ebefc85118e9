"""Replay rate: frames per second of ``icsrl replay`` against a bare pymavlink parse of the same tlog.

A mission is flown once (``straight`` or the method given, on an in-process lockstep
``sim_vehicle`` through ``runtime.fly_mission``, tlog written by the ground station); then the
same file is read

- ``bare``: pymavlink's own tlog reader (``mavutil.mavmmaplog``, ``recv_msg`` until None), the
  reference of the issue (target: replay >= 0.5x of it);
- ``decode``: our record reader + one ``parse_buffer`` per record + ``Telemetry.update`` (no
  decisions);
- ``replay``: the whole ``replay_tlog`` (decoding, telemetry, the pipeline and the method at every
  recorded decision, bit-exact comparison).

Each is run ``--repeat`` times; the fastest is reported with the median beside it.

Usage: ``python bench/replay_rate.py [--method straight] [--repeat 3] [--json bench/results/replay_rate.json]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _timing import best_of, write_json
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.mavlink import open_tlog
from icsrl_mav.link.replay import replay_tlog
from icsrl_mav.link.telemetry import Telemetry
from icsrl_mav.link.tlog import read_tlog_records
from icsrl_mav.methods import make_method
from icsrl_mav.runtime import MissionOptions, fly_mission, open_session
from icsrl_mav.scenario import get_scenario
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import SimThread


def fly_once(path: Path, method: str, seed: int) -> int:
    config = get_scenario("static")
    with SimThread(VehicleConfig(scenario=config, seed=seed), lockstep=True) as sim:
        session = open_session(sim.address, tlog_path=path)
        try:
            header = f"{method} seed {seed} static K=1"
            result = fly_mission(
                session,
                make_method(method, config, seed=seed),
                MissionOptions(config, progress=False),
                say=lambda text: None,
                header=header,
            )
        finally:
            session.close()
    return result.decisions


def bare(path: Path) -> int:
    log = open_tlog(path)
    n = 0
    while log.recv_msg() is not None:
        n += 1
    log.close()
    return n


def decode(path: Path) -> int:
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    telemetry = Telemetry()
    n = 0
    for _, record in read_tlog_records(path):
        for msg in parser.parse_buffer(record.frame) or []:
            n += 1
            telemetry.update(msg)
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", default="straight")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    config = get_scenario("static")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "flight.tlog"
        decisions = fly_once(path, args.method, args.seed)

        def run_replay() -> int:
            result = replay_tlog(path, lambda: make_method(args.method, config, seed=args.seed), config)
            assert result.matched == len(result.decisions) == decisions, "replay is not bit-exact"
            return result.frames

        rows = {}
        for name, fn in (("bare", lambda: bare(path)), ("decode", lambda: decode(path)), ("replay", run_replay)):
            frames, best, median = best_of(fn, args.repeat)
            rows[name] = {
                "frames": frames,
                "best_s": round(best, 4),
                "median_s": round(median, 4),
                "frames_per_s": round(frames / best),
            }
            print(
                f"{name:7s} {frames:7d} frames  {best:7.3f} s  ({frames / best:9.0f} frames/s, median {median:.3f} s)"
            )
        size = path.stat().st_size
    ratio = rows["replay"]["frames_per_s"] / rows["bare"]["frames_per_s"]
    print(f"replay / bare pymavlink = {ratio:.2f}x (target >= 0.5x); {decisions} decisions, {size} bytes")
    out = {"method": args.method, "seed": args.seed, "decisions": decisions, "tlog_bytes": size, **rows}
    write_json(args.json, {**out, "replay_over_bare": round(ratio, 3)})


if __name__ == "__main__":
    main()
