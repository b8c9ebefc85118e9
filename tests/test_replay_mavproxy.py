"""``icsrl replay`` of another ground station's tlog: MAVProxy's log of an ``icsrl fly`` flown through it.

``tests/data/mavproxy_straight.tlog`` is 70 s of vehicle time (160-230 s; the mission started at
69 s, hostiles come into sensor range from 175 s) of the tlog MAVProxy wrote (``--logfile``) as
the ground station between a real-time ``sim_vehicle --speedup 5 --seed 2`` and ``icsrl fly
--method straight --seed 2 --connect udpin:...`` flying through its ``--out``
(``tests/data/record_mavproxy_flight.sh``, cut by ``tests/data/cut_tlog.py``);
``mavproxy_straight_decisions.jsonl`` holds that flight's decisions inside the window.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from icsrl_mav.link.tlog import decode_tlog

DATA = Path(__file__).parent / "data"
TLOG = DATA / "mavproxy_straight.tlog"
DECISIONS = DATA / "mavproxy_straight_decisions.jsonl"
ICSRL = [sys.executable, "-m", "icsrl_mav"]


def icsrl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ICSRL, *args], capture_output=True, text=True, timeout=300)


def test_the_log_is_mavproxys_with_both_directions_and_no_records_of_ours() -> None:
    kinds = {(m.get_srcSystem(), m.get_type()) for _, m in decode_tlog(TLOG)}
    assert (1, "ADSB_VEHICLE") in kinds and (255, "SET_POSITION_TARGET_LOCAL_NED") in kinds
    assert (255, "MEMORY_VECT") not in kinds and (255, "STATUSTEXT") not in kinds  # no decision records, no header


def test_replay_reruns_the_flights_decisions_on_mavproxys_log(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    done = icsrl(
        "replay", str(TLOG), "--decisions", str(DECISIONS), "--method", "straight", "--seed", "2", "--json", str(out)
    )
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    assert report["decisions"] == 67 and report["close"] == 67
    # the live loop decided on its own tick, a few frames after the step (real time): bit-exact on
    # 65 of 67 when measured, the other two differ in the last bits of a ~1e-9 rad/s turn rate
    assert report["matched"] >= 60, [d for d in report["per_decision"] if not d["match"]][:3]
    assert report["outcome"] == "running"  # the window ends before the target
    flight = report["flight"]
    assert 24.0 < flight["max_speed_m_s"] < 26.0 and 1600 < flight["distance_m"] < 1900, flight


def test_without_decisions_the_flight_is_reported(tmp_path: Path) -> None:
    done = icsrl("replay", str(TLOG), "--plot", str(tmp_path / "r.png"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "70 s of vehicle time" in done.stdout and "no decisions recorded" in done.stdout
    assert (tmp_path / "r.png").stat().st_size > 0


def test_the_plot_of_mavproxys_log_draws_the_flight_from_it() -> None:
    """``--plot`` of another station's tlog, with the flight's decisions and without: what is drawn
    is the log's (tests/replay_figure.py); the window is a cruise at 25 m/s, 50 m up."""
    from replay_figure import check_replay_figure  # tests/replay_figure.py

    from icsrl_mav.link.decisions import load_decisions
    from icsrl_mav.link.replay import replay_log
    from icsrl_mav.methods import get_method
    from icsrl_mav.scenario import get_scenario

    config = get_scenario("static")
    decisions, scale = load_decisions(DECISIONS)
    build = get_method("straight").builder(None)
    result = replay_log(TLOG, lambda: build(config, 2), config, scale or 1.0, decisions=decisions)
    assert len(result.records) == 67
    check_replay_figure(result, config)
    bare = replay_log(TLOG, None, config)
    check_replay_figure(bare, config)
    _, speed, altitude = zip(*bare.flight.profile, strict=True)
    assert min(speed[1:]) > 24.0 and max(speed) < 26.0 and min(altitude) > 49.0 and max(altitude) < 51.0


def test_rerunning_a_method_needs_the_decision_times() -> None:
    done = icsrl("replay", str(TLOG), "--method", "pso")
    assert done.returncode == 2 and "give --decisions" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
