"""``icsrl fly`` for autopilots that know nothing of our scenario: ``--target-ne`` / ``--target-latlon``,
``--set-params`` (restored at the end, after SIGTERM too) and a scale measured on a full-speed leg.

Every flight takes off from a lockstep sim_vehicle served in this process (its parameters are
read directly afterwards) with the hostiles and referee in the fly process (``--threats sim:2``).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from icsrl_mav.geo import NedFrame
from icsrl_mav.link.replay import read_header
from icsrl_mav.scenario import get_scenario
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import SimThread

ICSRL = [sys.executable, "-m", "icsrl_mav", "fly"]
CONFIG = get_scenario("static")
FULL_SPEED_M_S = CONFIG.v_max_m_s
COMMON = ("--method", "straight", "--threats", "sim:2", "--takeoff-alt", "20")
WALL_CAP_S = 180.0


def fly(sim: SimThread, tmp_path: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], dict, list[dict]]:
    log = tmp_path / "log"
    tmp_path.mkdir(parents=True, exist_ok=True)  # --json needs an existing folder (issue 13)
    done = subprocess.run(
        [*ICSRL, "--connect", sim.address, *COMMON, "--log", str(log), "--json", str(tmp_path / "s.json"), *args],
        capture_output=True,
        text=True,
        timeout=WALL_CAP_S,
    )
    summary = json.loads((tmp_path / "s.json").read_text()) if (tmp_path / "s.json").exists() else {}
    path = log / "decisions.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    return done, summary, records


def test_set_params_sets_the_speed_limit_the_scale_comes_from_and_restores_it(tmp_path: Path) -> None:
    with SimThread(VehicleConfig(scenario=CONFIG, seed=2), lockstep=True) as sim:
        params = sim.vehicle.params
        done, summary, _ = fly(
            sim, tmp_path, "--set-params", "SIM_SPD_XY_MS=14,SIM_ACC_XY_MSS=2.4", "--target-ne", "900,400"
        )
        assert done.returncode in (0, 1), done.stdout + done.stderr
        assert "fly: set SIM_SPD_XY_MS = 14, was 35" in done.stdout, done.stdout
        assert "scale K = 0.4 (SIM_SPD_XY_MS = 14 m/s" in done.stdout, done.stdout
        assert summary["scale"] == 0.4
        assert params["SIM_SPD_XY_MS"] == FULL_SPEED_M_S and params["SIM_ACC_XY_MSS"] == CONFIG.lat_acc_max_m_s2
        assert "fly: restored SIM_SPD_XY_MS = 35" in done.stdout


def test_the_scale_is_measured_on_a_full_speed_leg_when_asked(tmp_path: Path) -> None:
    with SimThread(VehicleConfig(scenario=CONFIG, seed=2, speed_xy_max_m_s=12.0), lockstep=True) as sim:
        done, summary, records = fly(sim, tmp_path, "--scale", "measure", "--target-ne", "900,400")
        assert done.returncode in (0, 1), done.stdout + done.stderr
    # the vehicle flies 12 m/s at most: K = 12 / 35 = 0.343 (the leg's last 2 s are at its limit)
    assert "measured: 12.00 m/s over the last 2 s of a 10 s leg" in done.stdout, done.stdout
    assert summary["scale"] == 0.343 and records[0]["scale"] == 0.343, summary
    header = read_header(tmp_path / "log" / "flight.tlog")
    assert header is not None and header.scale == 0.343, header  # the tlog header logs the measured K


def test_target_ne_puts_the_target_there_and_target_latlon_the_same_place(tmp_path: Path) -> None:
    north, east = 900.0, 400.0
    with SimThread(VehicleConfig(scenario=CONFIG, seed=2), lockstep=True) as sim:
        done, summary, records = fly(sim, tmp_path / "ne", "--scale", "0.5", "--target-ne", f"{north:g},{east:g}")
        assert done.returncode == 0, done.stdout + done.stderr
        home = sim.vehicle.config.home
    lat, lon, _ = NedFrame(home).to_geodetic(north, east, 0.0)
    with SimThread(VehicleConfig(scenario=CONFIG, seed=2), lockstep=True) as sim:
        done2, summary2, records2 = fly(sim, tmp_path / "ll", "--scale", "0.5", f"--target-latlon={lat!r},{lon!r}")
        assert done2.returncode == 0, done2.stdout + done2.stderr
    first, own = records[0]["target"], records[0]["own"]
    # straight flies at the target: it gets there, 1 km full-scale = 2 km of area per 1 km flown at K = 0.5
    assert summary["outcome"] == "success" and summary2["outcome"] == "success"
    to_target = (first[0] - own["north_m"], first[1] - own["east_m"])
    assert abs(to_target[0] - north / 0.5) < 2.0 and abs(to_target[1] - east / 0.5) < 2.0, to_target  # from home
    assert abs(records2[0]["target"][0] - first[0]) < 0.01 and abs(records2[0]["target"][1] - first[1]) < 0.01
    assert f"target {north:.0f} m north, {east:.0f} m east of home" in done2.stdout, done2.stdout
    # replay with the referee re-run needs the same target to meet the same world
    tlog, report = tmp_path / "ne" / "log" / "flight.tlog", tmp_path / "replay.json"
    replay = [sys.executable, "-m", "icsrl_mav", "replay", str(tlog), "--threats", "sim:2", "--json", str(report)]
    done3 = subprocess.run([*replay, f"--target-ne={north:g},{east:g}"], capture_output=True, text=True, timeout=120)
    assert done3.returncode == 0, done3.stdout + done3.stderr
    assert json.loads(report.read_text())["match_rate"] == 1.0
    subprocess.run(replay, capture_output=True, text=True, timeout=120)
    assert json.loads(report.read_text())["match_rate"] < 1.0  # the scenario's own target: another mission


def test_a_target_outside_the_area_is_refused_and_the_params_are_restored(tmp_path: Path) -> None:
    with SimThread(VehicleConfig(scenario=CONFIG, seed=2), lockstep=True) as sim:
        done, _, _ = fly(sim, tmp_path, "--set-params", "GUID_TIMEOUT=2.5", "--target-ne", "90000,0")
        assert done.returncode == 2, done.stdout + done.stderr
        assert "outside its 0..10000 m square" in done.stderr and "Traceback" not in done.stderr, done.stderr
        assert sim.vehicle.params["GUID_TIMEOUT"] == 1.0


def test_bad_target_and_param_arguments_are_refused_before_connecting() -> None:
    for args, expected in (
        (("--target-ne", "12"), "--target-ne '12': expected two numbers"),
        (("--target-latlon=-35,nan",), "must be finite"),
        (("--set-params", "SIM_SPD_XY_MS"), "expected NAME=VALUE"),
        (("--set-params", "A=fast"), "the value is not a number"),
        (("--scale", "big"), "expected a number K > 0 or 'measure'"),
    ):
        done = subprocess.run(
            [*ICSRL, "--connect", "tcp:127.0.0.1:9", *COMMON, *args], capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 2 and expected in done.stderr, (args, done.stderr)
    done = subprocess.run(
        [*ICSRL, "--connect", "tcp:127.0.0.1:9", "--method", "straight", "--target-ne", "1,2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "needs threats_seed (--threats sim:SEED)" in done.stderr, done.stderr


def test_an_unknown_parameter_is_refused_and_nothing_is_left_changed(tmp_path: Path) -> None:
    with SimThread(VehicleConfig(scenario=CONFIG, seed=2), lockstep=True) as sim:
        done, _, _ = fly(sim, tmp_path, "--set-params", "GUID_TIMEOUT=2.5,WPNAV_SPEED=1500")
        assert done.returncode == 2, done.stdout + done.stderr
        assert "the vehicle has no parameter WPNAV_SPEED" in done.stderr, done.stderr
        assert sim.vehicle.params["GUID_TIMEOUT"] == 1.0
        assert not sim.vehicle.armed


def test_sigterm_mid_mission_restores_the_params(tmp_path: Path) -> None:
    with SimThread(VehicleConfig(scenario=CONFIG, seed=2), lockstep=True) as sim:
        proc = subprocess.Popen(
            [*ICSRL, "--connect", sim.address, *COMMON, "--set-params", "SIM_SPD_XY_MS=20"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        assert proc.stdout is not None
        lines = []
        deadline = time.monotonic() + WALL_CAP_S
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if not line or "fly: t=" in line:  # flying the mission
                break
        assert sim.vehicle.params["SIM_SPD_XY_MS"] == 20.0, "".join(lines)
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=WALL_CAP_S)
        out = "".join(lines) + rest
        assert proc.returncode == 1, out
        assert "fly: restored SIM_SPD_XY_MS = 35" in out, out
        assert sim.vehicle.params["SIM_SPD_XY_MS"] == FULL_SPEED_M_S
