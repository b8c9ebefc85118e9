"""A scaled mission (``--scale K``) on a vehicle K times slower ends like the full-scale one.

Both flights take off from a lockstep sim_vehicle and fly against the scenario's hostiles run in
the fly process (``--threats sim:SEED``, full scale); the K = 0.4 vehicle has its speed and
acceleration limits set to 0.4 of the full-scale ones, so it is geometrically similar.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from icsrl_mav.methods import make_method
from icsrl_mav.runtime import MissionOptions, MissionResult, fly_mission, open_session
from icsrl_mav.scenario import get_scenario
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import SimThread


def fly_at_scale(seed: int, scale: float) -> MissionResult:
    config = get_scenario("static")
    vehicle = VehicleConfig(
        scenario=config,
        seed=seed,
        speed_xy_max_m_s=config.v_max_m_s * scale,
        accel_xy_max_m_s2=config.lat_acc_max_m_s2 * scale,
    )
    options = MissionOptions(config, threats_seed=seed, scale=scale, progress=False, takeoff_alt_m=20.0)
    with SimThread(vehicle, lockstep=True) as sim:
        session = open_session(sim.address)
        try:
            return fly_mission(session, make_method("straight", config), options, say=lambda text: None)
        finally:
            session.close()


@pytest.mark.parametrize("seed", [1, 2])
def test_a_mission_at_scale_0_4_ends_like_the_full_scale_one(seed: int) -> None:
    full, small = fly_at_scale(seed, 1.0), fly_at_scale(seed, 0.4)
    assert small.outcome == full.outcome, f"K=0.4 ends {small.outcome}, K=1 ends {full.outcome}"
    assert abs(small.mission_time_s - full.mission_time_s) <= 3.0, (small.mission_time_s, full.mission_time_s)
    assert small.exposure_events == full.exposure_events
    assert small.scale == 0.4 and small.records[0].to_json()["scale"] == 0.4


def test_fly_picks_the_scale_the_vehicle_can_fly(tmp_path: Path) -> None:
    config = get_scenario("static")
    vehicle = VehicleConfig(scenario=config, seed=2, speed_xy_max_m_s=14.0, accel_xy_max_m_s2=2.4)
    with SimThread(vehicle, lockstep=True) as sim:
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "icsrl_mav",
                "fly",
                "--connect",
                sim.address,
                "--method",
                "straight",
                "--threats",
                "sim:2",
                "--takeoff-alt",
                "20",
                "--json",
                str(tmp_path / "s.json"),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "scale K = 0.4 (SIM_SPD_XY_MS = 14 m/s, v_max 35 m/s)" in done.stdout, done.stdout
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["scale"] == 0.4 and summary["outcome"] == "success", summary
