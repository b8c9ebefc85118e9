"""``icsrl replay`` of a PX4 ULog without PX4: the first 50 s of a PX4 SIH mission's log, and its picture.

``tests/data/px4_sih_ics.ulg`` was cut by ``tests/data/cut_ulog.py --to-s 50`` from the ULog PX4
SIH (its logger on the six topics replay reads, ``bench/replay_rate.py``'s ``PX4_LOG_TOPICS``)
wrote during ``icsrl fly --method ics --scenario contested --threats sim:7 --on-exit land``, the
mission ``python bench/replay_rate.py --formats`` flies; ``px4_sih_ics_decisions.jsonl`` holds the
19 decisions of that flight inside the window (time, command, expert). The window holds the
arming, PX4's take-off to 50 m and the first 20 s of the mission in OFFBOARD.
(tests/test_autopilots.py replays whole ULogs of missions it flies when PX4 is there.)
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from replay_figure import check_replay_figure  # tests/replay_figure.py

from icsrl_mav.link.decisions import load_decisions
from icsrl_mav.link.replay import replay_log
from icsrl_mav.methods import get_method
from icsrl_mav.scenario import get_scenario

DATA = Path(__file__).parent / "data"
ULOG = DATA / "px4_sih_ics.ulg"
DECISIONS = DATA / "px4_sih_ics_decisions.jsonl"
ICSRL = [sys.executable, "-m", "icsrl_mav"]
pytestmark = pytest.mark.one_world  # a flight decided on the one-world copies replays on the batched code too


def test_the_ulog_window_replays_its_decisions_and_the_modes_px4_flew(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    done = subprocess.run(
        [*ICSRL, "replay", str(ULOG), "--method", "ics", "--decisions", str(DECISIONS), "--threats", "sim:7",
         "--scenario", "contested", "--json", str(out), "--plot", str(tmp_path / "r.png")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    assert report["decisions"] == 19 and report["scale"] == 0.343
    assert report["close"] == 19, report["command_error"]  # 19 of 19 bit for bit when measured
    assert report["outcome"] == "running"  # the window ends long before the target
    assert report["flight"]["mode_names"] == ["LOITER", "TAKEOFF", "LOITER", "OFFBOARD"], report["flight"]
    assert (tmp_path / "r.png").stat().st_size > 0


def test_the_plot_of_the_ulog_draws_the_take_off_and_the_mission_from_it() -> None:
    """What ``--plot`` draws is the log's (tests/replay_figure.py): PX4's climb from the ground to
    about 50 m, then the mission at the vehicle's 10 m/s; without decisions, the local track."""
    config = get_scenario("contested")
    decisions, scale = load_decisions(DECISIONS)
    build = get_method("ics").builder(None)
    result = replay_log(ULOG, lambda: build(config, 0), config, scale or 1.0, decisions=decisions, threats_seed=7)
    assert len(result.records) == 19
    check_replay_figure(result, config)
    _, speed, altitude = zip(*result.flight.profile, strict=True)
    assert altitude[0] < 2.0 and 48.0 < max(altitude) < 56.0, (altitude[0], max(altitude))
    assert max(speed[:10]) < 1.0 and 8.0 < max(speed) < 11.0, max(speed)  # armed on the ground, then flying
    check_replay_figure(replay_log(ULOG, None, config), config)
