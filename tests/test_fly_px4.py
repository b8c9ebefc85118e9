"""The PX4 sequence against sim_vehicle's PX4 personality: OFFBOARD only after a setpoint stream;
its INT32 parameters byte-wise (PX4's encoding), set and restored by ``icsrl fly --set-params``."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.autopilot import px4_mode
from icsrl_mav.link.setpoint import velocity_target
from icsrl_mav.link.tlog import decode_tlog
from sim_vehicle.config import VehicleConfig
from sim_vehicle.params import PX4_SPECS
from sim_vehicle.px4 import field_to_int32, int32_to_field
from sim_vehicle.testing import SimThread, VehicleProcess, lockstep_vehicle

OFFBOARD = 6
AUTO, LOITER, TAKEOFF, LAND = 4, 3, 2, 6
TARGET = ("--target-ne", "900,400")
FLY = [sys.executable, "-m", "icsrl_mav", "fly", "--method", "straight", "--threats", "sim:2", "--takeoff-alt", "20"]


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


# --- parameters: PX4's INT32 byte-wise, over loopback -------------------------------------------
INT32, REAL32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32


def _param_answers(fc, msg) -> list:
    """The PARAM_VALUEs that answer ``msg`` (they arrive during the next lockstep step)."""
    fc.send(msg)
    return fc.step(1, 0.05).of_type("PARAM_VALUE")


def test_the_px4_personality_reports_and_takes_int32_parameters_bytewise() -> None:
    with lockstep_vehicle(VehicleConfig(autopilot="px4", seed=2)) as fc:
        (read,) = _param_answers(fc, mav.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1))
        assert read.param_type == INT32 and field_to_int32(read.param_value) == 0
        assert read.param_count == len(PX4_SPECS)
        (timeout,) = _param_answers(fc, mav.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
        assert timeout.param_type == REAL32 and timeout.param_value == 1.0
        # INT32 4 (Land mode) travels as the float whose bytes are 0x00000004, and is echoed so
        (echo,) = _param_answers(fc, mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", int32_to_field(4), INT32))
        assert echo.param_type == INT32 and struct.pack("<f", echo.param_value) == struct.pack("<i", 4)
        assert echo.param_value != 4.0
        # a C-cast value (4.0 as REAL32) is refused as PX4 refuses it: a text, no PARAM_VALUE, no change
        assert _param_answers(fc, mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", 3.0, REAL32)) == []
        assert "[pm] param types mismatch param: COM_OBL_RC_ACT" in fc.texts, fc.texts[-3:]
        (again,) = _param_answers(fc, mav.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1))
        assert field_to_int32(again.param_value) == 4
        names = [m.param_id for m in _param_answers(fc, mav.MAVLink_param_request_list_message(1, 1))]
        assert "COM_OBL_RC_ACT" in names and "GUID_TIMEOUT" not in names  # PX4's names, not ArduPilot's


def test_offboard_loss_switches_to_the_mode_com_obl_rc_act_names() -> None:
    """Land mode (4) after COM_OF_LOSS_T (set to 2 s) without a setpoint in OFFBOARD."""
    with lockstep_vehicle(VehicleConfig(autopilot="px4", seed=2)) as fc:
        _param_answers(fc, mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", int32_to_field(4), INT32))
        _param_answers(fc, mav.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.0, REAL32))
        fc.step(2)
        assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
        amsl = VehicleConfig().home.alt_m + 20.0
        assert fc.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, amsl).result == mav.MAV_RESULT_ACCEPTED
        assert fc.step_until(lambda m: px4_mode(m["HEARTBEAT"].custom_mode) == (AUTO, LOITER), 30.0, 1.0) is not None
        for _ in range(12):
            fc.send(velocity_target(5.0, 0.0, yaw_rate_rad_s=0.0))
            fc.step(1, 0.1)
        ok = fc.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
        assert ok.result == mav.MAV_RESULT_ACCEPTED
        fc.step(1, 1.5)  # the stream stopped: still OFFBOARD inside COM_OF_LOSS_T
        assert px4_mode(fc.latest["HEARTBEAT"].custom_mode) == (OFFBOARD, 0)
        landing = fc.step_until(lambda m: px4_mode(m["HEARTBEAT"].custom_mode) == (AUTO, LAND), 2.0, 0.5)
        assert landing is not None, fc.texts[-3:]
        assert fc.texts[-1] == "Failsafe: offboard lost, AUTO.LAND", fc.texts[-3:]


def test_fly_sets_and_restores_a_px4_int32_parameter_with_its_type_and_bytes(tmp_path: Path) -> None:
    SET = ("--set-params", "COM_OBL_RC_ACT=5,COM_OF_LOSS_T=2.5")
    with SimThread(VehicleConfig(autopilot="px4", seed=2), lockstep=True) as sim:
        done = subprocess.run(
            [*FLY, "--connect", sim.address, "--log", str(tmp_path), *TARGET, *SET],
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert done.returncode in (0, 1), done.stdout + done.stderr
        assert sim.vehicle.params["COM_OBL_RC_ACT"] == 0.0 and sim.vehicle.params["COM_OF_LOSS_T"] == 1.0
    assert "fly: set COM_OBL_RC_ACT = 5 (INT32), was 0" in done.stdout, done.stdout
    assert "fly: set COM_OF_LOSS_T = 2.5, was 1" in done.stdout, done.stdout
    assert "fly: restored COM_OBL_RC_ACT = 0" in done.stdout and "fly: restored COM_OF_LOSS_T = 1" in done.stdout
    sets = [
        (m.param_type, struct.pack("<f", m.param_value))
        for _, m in decode_tlog(tmp_path / "flight.tlog")
        if m.get_type() == "PARAM_SET" and m.param_id == "COM_OBL_RC_ACT"
    ]
    assert sets == [(INT32, struct.pack("<i", 5)), (INT32, struct.pack("<i", 0))], sets  # set, then restored


def test_fly_refuses_a_fraction_for_a_px4_int32_parameter_and_changes_nothing(tmp_path: Path) -> None:
    with SimThread(VehicleConfig(autopilot="px4", seed=2), lockstep=True) as sim:
        done = subprocess.run(
            [*FLY, "--connect", sim.address, *TARGET, "--set-params", "COM_OF_LOSS_T=2.5,COM_OBL_RC_ACT=4.5"],
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert done.returncode == 2, done.stdout + done.stderr
        assert "COM_OBL_RC_ACT is an INT32 parameter: 4.5 is not a whole number" in done.stderr, done.stderr
        assert "Traceback" not in done.stderr
        assert sim.vehicle.params["COM_OF_LOSS_T"] == 1.0 and sim.vehicle.params["COM_OBL_RC_ACT"] == 0.0
        assert not sim.vehicle.armed
