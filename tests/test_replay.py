"""``icsrl replay`` re-runs the pipeline on our own tlogs bit for bit, and names where a cut log ends."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from icsrl_mav.link.tlog import STAMP, read_tlog
from sim_vehicle.testing import VehicleProcess

SIM = [sys.executable, "-m", "sim_vehicle"]
ICSRL = [sys.executable, "-m", "icsrl_mav"]


def icsrl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ICSRL, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A pso mission with hostiles from the vehicle, and a straight one with the referee in fly."""
    out = {}
    for name, threats, seed in (("mavlink", "mavlink", "4"), ("sim", "sim:1", "2")):
        folder = tmp_path_factory.mktemp(name)
        method = "pso" if name == "mavlink" else "straight"
        with VehicleProcess(SIM, "--lockstep", "--seed", seed) as vehicle:
            done = icsrl(
                "fly",
                "--connect",
                vehicle.address,
                "--method",
                method,
                "--seed",
                seed,
                "--threats",
                threats,
                "--log",
                str(folder),
                "--json",
                str(folder / "s.json"),
            )
        assert done.returncode in (0, 1), done.stdout + done.stderr
        out[name] = folder
    return out


@pytest.mark.parametrize("name", ["mavlink", "sim"])
def test_replay_of_our_own_tlog_is_bit_exact(flights: dict[str, Path], name: str) -> None:
    folder = flights[name]
    done = icsrl(
        "replay", str(folder / "flight.tlog"), "--json", str(folder / "r.json"), "--plot", str(folder / "r.png")
    )
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((folder / "r.json").read_text())
    flown = json.loads((folder / "s.json").read_text())
    assert report["decisions"] == flown["decisions"] > 100
    assert report["matched"] == report["decisions"] and report["match_rate"] == 1.0, [
        d for d in report["per_decision"] if not d["match"]
    ][:3]
    assert report["outcome"] == flown["outcome"]
    assert report["frames"] > 10 * report["decisions"]
    logged = [json.loads(line)["command"] for line in (folder / "decisions.jsonl").read_text().splitlines()]
    assert [d["replayed"][:2] for d in report["per_decision"]] == logged  # the decision log, float64 exact
    assert (folder / "r.png").stat().st_size > 0


def test_the_plot_of_our_tlog_draws_the_mission_and_its_take_off_over_time(flights: dict[str, Path]) -> None:
    """``--plot`` draws what the log holds (tests/replay_figure.py): the pso mission against the
    vehicle's hostiles as the demo picture draws it, and the climb to the take-off height."""
    from replay_figure import check_replay_figure  # tests/replay_figure.py

    from icsrl_mav.link.replay import replay_log
    from icsrl_mav.methods import get_method
    from icsrl_mav.scenario import get_scenario

    config = get_scenario("static")
    build = get_method("pso").builder(None)
    result = replay_log(flights["mavlink"] / "flight.tlog", lambda: build(config, 4), config)
    assert len(result.records) == json.loads((flights["mavlink"] / "s.json").read_text())["decisions"]
    drawn = check_replay_figure(result, config)
    altitude = [a for _, _, a in result.flight.profile]
    assert altitude[0] < 5.0 and max(altitude) > 40.0, (altitude[0], max(altitude))  # from the ground up
    assert drawn["axes"][0].get_xlim() == (0.0, config.area_m)  # the mission in the area frame


def test_replaying_another_method_shows_where_it_would_have_decided_otherwise(flights: dict[str, Path]) -> None:
    folder = flights["mavlink"]
    done = icsrl("replay", str(folder / "flight.tlog"), "--method", "straight", "--json", str(folder / "o.json"))
    assert done.returncode == 0, done.stderr
    report = json.loads((folder / "o.json").read_text())
    assert report["method"] == "straight" and report["match_rate"] < 0.5, report["match_rate"]


def test_a_truncated_tlog_is_replayed_up_to_the_cut_and_names_its_byte_offset(
    flights: dict[str, Path], tmp_path: Path
) -> None:
    data = (flights["mavlink"] / "flight.tlog").read_bytes()
    offsets, offset = [], 0
    for record in read_tlog(flights["mavlink"] / "flight.tlog"):
        offsets.append(offset)
        offset += STAMP.size + len(record.frame)
    cut_record = offsets[len(offsets) // 2]
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: cut_record + STAMP.size + 4])  # the stamp and a few header bytes of one frame
    done = icsrl("replay", str(cut), "--json", str(tmp_path / "r.json"))
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"byte {cut_record}" in done.stderr, done.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["truncated_at_byte"] == cut_record
    assert 0 < report["decisions"] == report["matched"], report["decisions"]


def test_the_referee_rerun_in_the_replay_reproduces_the_flights_own(flights: dict[str, Path], tmp_path: Path) -> None:
    """``--threats sim:SEED`` ignores the hostiles fly logged and runs the referee again on the logged
    own state, given once per loop tick (our setpoints mark the ticks), as fly gave it: same world."""
    folder = flights["sim"]
    done = icsrl("replay", str(folder / "flight.tlog"), "--threats", "sim:1", "--json", str(tmp_path / "r.json"))
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    flown = json.loads((folder / "s.json").read_text())
    assert report["matched"] == report["decisions"] == flown["decisions"], report["match_rate"]
    assert report["outcome"] == flown["outcome"] and report["exposure_events"] == flown["exposure_events"]
    other = icsrl("replay", str(folder / "flight.tlog"), "--threats", "sim:7", "--json", str(tmp_path / "o.json"))
    assert json.loads((tmp_path / "o.json").read_text())["match_rate"] < 1.0, other.stdout  # another world


@pytest.mark.parametrize("name", ["mavlink", "sim"])
def test_the_replay_reports_the_flights_mission_time_exposures_and_modes_by_name(
    flights: dict[str, Path], name: str, tmp_path: Path
) -> None:
    folder = flights[name]
    done = icsrl("replay", str(folder / "flight.tlog"), "--json", str(tmp_path / "r.json"))
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    flown = json.loads((folder / "s.json").read_text())
    assert report["exposure_events"] == flown["exposure_events"] is not None, (report["exposure_events"], flown)
    assert report["mission_time_s"] == pytest.approx(flown["mission_time_s"]), (report["mission_time_s"], flown)
    assert report["expert_usage"] == flown["expert_usage"] == {}  # pso and straight have no experts
    modes = report["flight"]["mode_names"]
    assert "GUIDED" in modes and len(modes) == len(report["flight"]["modes"]), modes
    assert f"modes {' > '.join(modes)}" in done.stdout, done.stdout
    assert f"{report['mission_time_s']:.0f} s of mission time" in done.stdout, done.stdout
    assert "outcome: " in done.stdout and "outcome None" not in done.stdout, done.stdout
