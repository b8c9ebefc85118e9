"""``icsrl replay`` of an ArduPilot dataflash log: a slice of the .bin of our pso flight on ArduCopter SITL.

``tests/data/arducopter_pso.bin`` was cut by ``tests/data/cut_dataflash.py`` from the log ArduCopter
SITL (master 2025-07, default quad, ``--speedup 5``) wrote during ``icsrl fly --method pso --threats
sim:4 --takeoff-alt 25`` (docs/fly.md); ``arducopter_pso_decisions.jsonl`` holds that flight's 187
decisions (time, command) from its ``decisions.jsonl``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import DFReader
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.dataflash import DataflashTruncated, dataflash_frames, read_dataflash

DATA = Path(__file__).parent / "data"
BIN = DATA / "arducopter_pso.bin"
DECISIONS = DATA / "arducopter_pso_decisions.jsonl"
ICSRL = [sys.executable, "-m", "icsrl_mav"]


def icsrl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ICSRL, *args], capture_output=True, text=True, timeout=300)


def test_the_reader_agrees_with_pymavlinks_dfreader_on_every_ekf_sample() -> None:
    ours = [m for m in read_dataflash(BIN, frozenset({"XKF1"}))]
    theirs = []
    reader = DFReader.DFReader_binary(str(BIN), zero_time_base=True)
    while (m := reader.recv_match(type="XKF1")) is not None:
        theirs.append(m)
    assert len(ours) == len(theirs) > 1000
    for a, b in zip(ours, theirs, strict=True):
        assert a.time_us == b.TimeUS
        assert (a.fields["PN"], a.fields["PE"], a.fields["VN"], a.fields["VE"]) == (b.PN, b.PE, b.VN, b.VE)


def test_ekf_samples_become_the_local_position_ned_the_vehicle_streams() -> None:
    parser = mav.MAVLink(None)
    xkf1 = {m.time_us // 1000: m.fields for m in read_dataflash(BIN, frozenset({"XKF1"}))}
    locals_ = []
    for _, record in dataflash_frames(BIN):
        for msg in parser.parse_buffer(record.frame) or []:
            assert msg.get_srcSystem() == 1
            if msg.get_type() == "LOCAL_POSITION_NED":
                locals_.append(msg)
    assert len(locals_) == len(xkf1)
    for msg in locals_[::50]:
        f = xkf1[msg.time_boot_ms]
        assert math.isclose(msg.x, f["PN"], rel_tol=1e-6, abs_tol=1e-4) and math.isclose(msg.vy, f["VE"], abs_tol=1e-6)


def test_replay_of_the_arducopter_bin_reruns_its_decisions_against_the_referee(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    done = icsrl(
        "replay",
        str(BIN),
        "--decisions",
        str(DECISIONS),
        "--method",
        "pso",
        "--threats",
        "sim:4",
        "--json",
        str(out),
        "--plot",
        str(tmp_path / "r.png"),
    )
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    assert report["decisions"] == 187 and report["scale"] == 0.286
    assert report["outcome"] == "success" and report["exposure_events"] == 1  # as flown: success, 1 exposure
    # the EKF log samples the state otherwise than the 10 Hz telemetry the flight decided on: commands
    # agree closely until pso replans on a slightly different state (104 of 187 when measured)
    assert report["close"] >= 80, report["close"]
    first = report["per_decision"][0]
    assert first["close"] and abs(first["replayed"][1] - first["recorded"][1]) < 1e-5
    flight = report["flight"]
    assert 9.5 < flight["max_speed_m_s"] < 10.5, flight  # WPNAV_SPEED = 10 m/s
    assert 24.0 < flight["max_altitude_m"] < 26.0, flight  # --takeoff-alt 25
    assert flight["modes"] == [mav.COPTER_MODE_GUIDED, mav.COPTER_MODE_LAND]
    assert (tmp_path / "r.png").stat().st_size > 0


def test_a_bin_without_decisions_reports_the_flight_and_plots_it(tmp_path: Path) -> None:
    done = icsrl("replay", str(BIN), "--json", str(tmp_path / "r.json"), "--plot", str(tmp_path / "r.png"))
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["decisions"] == 0 and report["outcome"] is None
    assert 1700 < report["flight"]["distance_m"] < 2000, report["flight"]  # 187 s at about 10 m/s
    assert "no decisions recorded" in done.stdout
    assert (tmp_path / "r.png").stat().st_size > 0


def test_the_plot_of_the_bin_draws_its_decisions_exposure_speed_and_altitude_over_time() -> None:
    """``--plot`` of the .bin with its decisions and referee, and without: what is drawn is the log's
    (tests/replay_figure.py): the mission as the demo draws it, the EKF's speed and height over time."""
    from replay_figure import check_replay_figure  # tests/replay_figure.py

    from icsrl_mav.link.decisions import load_decisions
    from icsrl_mav.link.replay import replay_log
    from icsrl_mav.methods import get_method
    from icsrl_mav.scenario import get_scenario

    config = get_scenario("static")
    decisions, scale = load_decisions(DECISIONS)
    build = get_method("pso").builder(None)
    result = replay_log(BIN, lambda: build(config, 0), config, scale or 1.0, decisions=decisions, threats_seed=4)
    drawn = check_replay_figure(result, config)
    assert result.exposure_events == 1 and len(drawn["spans"]) >= 1, drawn["spans"]  # the one exposure, shaded
    cruise = [a for t, _, a in result.flight.profile if drawn["spans"][0][0] <= t <= drawn["spans"][0][1]]
    assert min(cruise) > 24.0 and max(cruise) < 26.0, cruise  # exposed while cruising at --takeoff-alt 25
    check_replay_figure(replay_log(BIN, None, config), config)


def test_a_cut_bin_is_replayed_up_to_the_cut_and_names_its_byte_offset(tmp_path: Path) -> None:
    data = BIN.read_bytes()
    offsets = [m.offset for m in read_dataflash(BIN)]
    cut_at = offsets[len(offsets) * 3 // 4]
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[: cut_at + 7])
    with pytest.raises(DataflashTruncated) as info:
        list(read_dataflash(cut))
    assert info.value.offset == cut_at
    done = icsrl("replay", str(cut), "--decisions", str(DECISIONS), "--method", "pso", "--threats", "sim:4")
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"byte {cut_at} is cut short" in done.stderr, done.stderr
    assert "decisions" in done.stdout and " 0 frames" not in done.stdout


def test_corrupt_bytes_in_a_bin_stop_the_replay_at_their_offset(tmp_path: Path) -> None:
    data = bytearray(BIN.read_bytes())
    offsets = [m.offset for m in read_dataflash(BIN)]
    bad = offsets[len(offsets) // 2]
    data[bad] = 0x00
    broken = tmp_path / "broken.bin"
    broken.write_bytes(bytes(data))
    with pytest.raises(LinkError, match=f"byte {bad}: 0x00 0x95 starts no message"):
        list(read_dataflash(broken))
    done = icsrl("replay", str(broken), "--json", str(tmp_path / "r.json"))
    assert done.returncode == 2 and f"byte {bad}" in done.stderr, done.stderr
    assert json.loads((tmp_path / "r.json").read_text())["frames"] > 1000
