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

The three formats side by side (``--formats``): the tlog flown above, an ArduPilot DataFlash
``.bin`` (``--bin``, default ``tests/data/arducopter_pso.bin``) and a PX4 ULog (``--ulog``; without
one, a mission is flown on PX4 SIH first, :func:`fly_px4`, which needs the PX4 build that
``icsrl_mav.sitl.find_px4`` finds: ``ICSRL_SITL_BUNDLES`` or ``ICSRL_PX4_SITL``). Each file is read
in a fresh process (so its peak RSS, ``ru_maxrss``, is its own), ``--repeat`` times:

- ``read``: the format's reader (``replay.log_records``: the frames a ``.bin`` or ``.ulg`` makes,
  a tlog's records), every frame;
- ``replay``: ``replay_log`` with no decisions (frames parsed, ``Telemetry``, flight metrics), what
  ``icsrl replay FILE`` costs before any method runs.

One table (frames/s and MB/s of the fastest run, peak RSS) is printed and written to the JSON
under ``formats``. ``--keep DIR`` keeps the flown logs (``DIR/flight.tlog``, ``DIR/px4/...ulg``
with the PX4 mission's ``decisions.jsonl``) for ``icsrl replay --plot`` (docs/fly.md's figures).

Usage: ``python bench/replay_rate.py --formats [--ulog F.ulg] [--bin F.bin] [--keep DIR] [--json
bench/results/replay_rate_formats.json]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _timing import best_of, write_json
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mavlink import open_tlog
from icsrl_mav.link.replay import detect_format, log_records, replay_log, replay_tlog
from icsrl_mav.link.telemetry import Telemetry
from icsrl_mav.link.tlog import read_tlog_records
from icsrl_mav.link.ulog import TOPICS as ULOG_TOPICS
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


DATA = Path(__file__).resolve().parent.parent / "tests" / "data"
PX4_LOG_TOPICS = {name: 100 if name in ("vehicle_local_position", "vehicle_attitude") else 200 for name in ULOG_TOPICS}
"""PX4's logger writes what a replay reads of a ULog (topic -> interval in ms), about 1 MB a mission."""
PX4_SEED, PX4_SCENARIO = 7, "contested"
PX4_DISARM_WAIT_S = 120.0
"""After ``--on-exit land``: PX4 closes its ULog when it disarms on the ground."""


def fly_px4(out: Path) -> tuple[Path, Path]:
    """Fly one ``ics`` mission (``--threats sim:7 --scenario contested --on-exit land``, as
    tests/test_autopilots.py does) on PX4 SIH with its logger on; the ULog it wrote and the
    mission's ``decisions.jsonl``."""
    from pymavlink import mavutil

    from icsrl_mav import sitl

    build = sitl.find_px4()
    if isinstance(build, sitl.Missing):
        raise SystemExit(f"no --ulog given and no PX4 SIH to fly one: {build.reason}")
    flight = out / "fly"
    flight.mkdir(parents=True, exist_ok=True)
    with sitl.Px4Sih(build, speedup=5.0, run_dir=out / "px4", log_topics=PX4_LOG_TOPICS) as px4:
        fly = [sys.executable, "-m", "icsrl_mav", "fly", "--connect", px4.address, "--method", "ics"]
        fly += ["--scenario", PX4_SCENARIO, "--threats", f"sim:{PX4_SEED}", "--on-exit", "land", "--log", str(flight)]
        fly += ["--json", str(flight / "summary.json")]
        done = subprocess.run(fly, capture_output=True, text=True, timeout=600)
        if done.returncode not in (0, 1):  # 1: the mission failed, the log is still a log
            raise SystemExit(f"fly on PX4 SIH exited {done.returncode}:\n{(done.stdout + done.stderr)[-2000:]}")
        summary = json.loads((flight / "summary.json").read_text())
        print(
            f"PX4 SIH: ics {PX4_SCENARIO} --threats sim:{PX4_SEED}: {summary['outcome']}, "
            f"{summary['decisions']} decisions"
        )
        conn = mavutil.mavlink_connection(px4.address, source_system=254)
        try:
            deadline = time.monotonic() + PX4_DISARM_WAIT_S
            while time.monotonic() < deadline:
                hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
                if hb is not None and hb.get_srcSystem() == 1 and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
                    break
            else:
                raise SystemExit(f"PX4 did not disarm within {PX4_DISARM_WAIT_S:.0f} s of the LAND")
        finally:
            conn.close()
        time.sleep(2.0)  # the logger's last write
        logs = px4.logs()
    if not logs:
        raise SystemExit(f"PX4 wrote no ULog under {out / 'px4'}")
    return logs[-1], flight / "decisions.jsonl"


def measure_format(path: str, repeat: int) -> dict[str, float]:
    """In this process: frames, fastest and median seconds of ``read`` and ``replay`` (docstring),
    the RSS after the imports and the peak RSS (MB)."""
    import resource

    def rss_mb() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    from icsrl_mav.scenario import get_scenario

    config = get_scenario("static")
    row: dict[str, float] = {"import_rss_mb": rss_mb()}

    def read() -> int:
        n = 0
        try:
            for _ in log_records(path):
                n += 1
        except LinkError:
            pass  # a cut last record (SITL stopped mid-write): read up to it, as replay does
        return n

    for name, fn in (("read", read), ("replay", lambda: replay_log(path, None, config).frames)):
        frames, best, median = best_of(fn, repeat)
        row |= {f"{name}_frames": frames, f"{name}_best_s": best, f"{name}_median_s": median}
    row["peak_rss_mb"] = rss_mb()
    return row


def compare_formats(paths: dict[str, Path], repeat: int) -> dict[str, dict[str, float]]:
    """Each log read in a fresh process (:func:`measure_format`): one row per format, printed as a table."""
    rows: dict[str, dict[str, float]] = {}
    print(f"{'format':10s} {'MB':>6s} {'frames':>7s} {'read f/s':>9s} {'MB/s':>6s} {'replay f/s':>10s} "
          f"{'MB/s':>6s} {'RSS MB':>7s} (imports)")  # fmt: skip
    for name, path in paths.items():
        code = (
            f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import replay_rate as r; "
            f"print(json.dumps(r.measure_format({str(path)!r}, {repeat})))"
        )
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        size = path.stat().st_size
        row |= {"file": str(path), "format": detect_format(path), "bytes": size}
        for kind in ("read", "replay"):
            row[f"{kind}_frames_per_s"] = row[f"{kind}_frames"] / row[f"{kind}_best_s"]
            row[f"{kind}_mb_per_s"] = size / 1e6 / row[f"{kind}_best_s"]
        rows[name] = {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
        print(
            f"{name:10s} {size / 1e6:6.2f} {row['read_frames']:7d} {row['read_frames_per_s']:9.0f} "
            f"{row['read_mb_per_s']:6.2f} {row['replay_frames_per_s']:10.0f} {row['replay_mb_per_s']:6.2f} "
            f"{row['peak_rss_mb']:7.0f} ({row['import_rss_mb']:.0f})"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", default="straight")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--formats", action="store_true", help="also tlog, DataFlash and ULog side by side (docstring)")
    ap.add_argument("--bin", type=Path, default=DATA / "arducopter_pso.bin", help="the DataFlash log (--formats)")
    ap.add_argument("--ulog", type=Path, default=None, help="the ULog (--formats; default: fly PX4 SIH for one)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the flown logs in DIR")
    args = ap.parse_args()
    config = get_scenario("static")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "flight.tlog"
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
        formats = None
        if args.formats:
            ulog = args.ulog or fly_px4(folder)[0]
            formats = compare_formats({"tlog": path, "dataflash": args.bin, "ulog": ulog}, args.repeat)
            flown = f"flown: PX4 SIH, ics {PX4_SCENARIO} --threats sim:{PX4_SEED}, logger topics {PX4_LOG_TOPICS}"
            formats["ulog"]["source"] = "given" if args.ulog else flown
    ratio = rows["replay"]["frames_per_s"] / rows["bare"]["frames_per_s"]
    print(f"replay / bare pymavlink = {ratio:.2f}x (target >= 0.5x); {decisions} decisions, {size} bytes")
    out = {"method": args.method, "seed": args.seed, "decisions": decisions, "tlog_bytes": size, **rows}
    if formats is not None:
        out["formats"] = formats
    write_json(args.json, {**out, "replay_over_bare": round(ratio, 3)})


if __name__ == "__main__":
    main()
