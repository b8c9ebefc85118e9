"""The PX4 sequence against sim_vehicle's PX4 personality: OFFBOARD only after a setpoint stream."""

from __future__ import annotations

import subprocess
import sys

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.autopilot import px4_mode
from icsrl_mav.link.setpoint import velocity_target
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import VehicleProcess, lockstep_vehicle

OFFBOARD = 6
AUTO, LOITER, TAKEOFF = 4, 3, 2


def test_offboard_is_refused_without_a_setpoint_stream_and_accepted_after_one_second_of_it() -> None:
    config = VehicleConfig(autopilot="px4", seed=2)
    with lockstep_vehicle(config) as fc:
        fc.step(2)
        hb = fc.latest["HEARTBEAT"]
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
        assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
        amsl = config.home.alt_m + 20.0
        assert fc.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, amsl).result == mav.MAV_RESULT_ACCEPTED
        fc.step(1)
        assert px4_mode(fc.latest["HEARTBEAT"].custom_mode) == (AUTO, TAKEOFF)
        climbed = fc.step_until(
            lambda m: px4_mode(m["HEARTBEAT"].custom_mode) == (AUTO, LOITER), limit_s=30.0, step_s=1.0
        )
        assert climbed is not None, "AUTO.TAKEOFF did not end in AUTO.LOITER within 30 s"
        assert -fc.latest["LOCAL_POSITION_NED"].z > 19.0
        refused = fc.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
        assert refused.result == mav.MAV_RESULT_FAILED
        assert any("Offboard rejected" in t for t in fc.texts), fc.texts[-3:]
        for _ in range(6):  # 0.6 s of a 10 Hz stream: not enough yet
            fc.send(velocity_target(5.0, 0.0, yaw_rate_rad_s=0.0))
            fc.step(1, 0.1)
        early = fc.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
        assert early.result == mav.MAV_RESULT_FAILED
        for _ in range(6):
            fc.send(velocity_target(5.0, 0.0, yaw_rate_rad_s=0.0))
            fc.step(1, 0.1)
        accepted = fc.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
        assert accepted.result == mav.MAV_RESULT_ACCEPTED
        fc.send(velocity_target(5.0, 0.0, yaw_rate_rad_s=0.0))
        fc.step(1, 1.0)
        assert px4_mode(fc.latest["HEARTBEAT"].custom_mode) == (OFFBOARD, 0)
        assert fc.latest["LOCAL_POSITION_NED"].vx > 2.0, "the stream's setpoint is flown in OFFBOARD"


def test_fly_flies_a_whole_mission_on_the_px4_personality() -> None:
    sim = [sys.executable, "-m", "sim_vehicle", "--lockstep", "--autopilot", "px4", "--seed", "2"]
    with VehicleProcess(sim) as vehicle:
        done = subprocess.run(
            [sys.executable, "-m", "icsrl_mav", "fly", "--connect", vehicle.address, "--method", "straight"],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "PX4 in OFFBOARD" in done.stdout and "vehicle left in HOLD" in done.stdout, done.stdout
