"""The personalities alone, on a stand-in airframe (no vehicle, no sockets): what PX4 does where it
differs from ArduPilot (the OFFBOARD stream, AUTO.TAKEOFF, offboard loss, byte-wise INT32)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import GeoPoint, NedFrame
from sim_vehicle.ardupilot import ArduPilot
from sim_vehicle.config import VehicleConfig
from sim_vehicle.dynamics import hold_at
from sim_vehicle.params import PX4_SPECS, SPECS, ParamStore, initial_values
from sim_vehicle.px4 import AUTO, OFFBOARD, SUB_LOITER, SUB_TAKEOFF, Px4, encode
from sim_vehicle.setpoints import Decoded

GUIDED, LOITER, RTL, LAND = mav.COPTER_MODE_GUIDED, mav.COPTER_MODE_LOITER, mav.COPTER_MODE_RTL, mav.COPTER_MODE_LAND
HOME = GeoPoint(47.0, 8.0, 400.0)
NAN = math.nan


@dataclass
class Airframe:
    """Records what a personality asks of the vehicle."""

    params: ParamStore
    t_s: float = 0.0
    mode: int = mav.COPTER_MODE_STABILIZE
    armed: bool = True
    landed: bool = True
    frame: NedFrame = field(default_factory=lambda: NedFrame(HOME))
    texts: list[str] = field(default_factory=list)
    flown: list[Decoded] = field(default_factory=list)
    takeoffs: list[float] = field(default_factory=list)

    def set_mode(self, mode: int) -> bool:
        self.mode = mode
        return True

    def text(self, severity: int, text: str) -> None:
        self.texts.append(text)

    def accept_setpoint(self, decoded: Decoded) -> None:
        self.flown.append(decoded)

    def begin_takeoff(self, alt_m: float) -> int:
        self.takeoffs.append(alt_m)
        return mav.MAV_RESULT_ACCEPTED


def px4() -> tuple[Px4, Airframe]:
    frame = Airframe(ParamStore(initial_values(VehicleConfig()), PX4_SPECS))
    return Px4(frame), frame


def setpoint() -> Decoded:
    return Decoded(hold_at((1.0, 2.0, -10.0)), ())


def test_px4_refuses_offboard_until_setpoints_streamed_for_a_second_then_flies_the_last_one() -> None:
    p, v = px4()
    assert p.set_mode(OFFBOARD, 0) == mav.MAV_RESULT_FAILED and "no setpoint stream" in v.texts[-1]
    for i in range(10):  # 10 Hz for 0.9 s: not yet
        v.t_s = 0.1 * i
        assert not p.admits_setpoint(setpoint()), "a setpoint outside OFFBOARD must only feed the stream"
    assert p.set_mode(OFFBOARD, 0) == mav.MAV_RESULT_FAILED
    v.t_s = 1.0
    last = setpoint()
    p.admits_setpoint(last)
    assert p.set_mode(OFFBOARD, 0) == mav.MAV_RESULT_ACCEPTED and v.mode == GUIDED
    assert v.flown == [last], "entering OFFBOARD flies the stream's last setpoint at once"
    assert p.admits_setpoint(last), "the pending setpoint is not counted twice"


def test_px4_stream_restarts_after_a_gap_over_half_a_second() -> None:
    p, v = px4()
    for t_s in (0.0, 0.4, 0.8, 1.4, 1.8, 2.2):  # 0.6 s gap before 1.4
        v.t_s = t_s
        p.admits_setpoint(setpoint())
    assert not p.offboard_stream_ok(), "the stream restarted at 1.4 s: 0.8 s is not 1 s"
    v.t_s = 2.4
    p.admits_setpoint(setpoint())
    assert p.offboard_stream_ok()
    v.t_s = 3.0
    assert not p.offboard_stream_ok(), "the last setpoint is 0.6 s old"


def test_px4_takeoff_reports_auto_takeoff_and_ends_in_auto_loiter() -> None:
    p, v = px4()
    assert p.takeoff((NAN,) * 6 + (HOME.alt_m + 20.0,)) == mav.MAV_RESULT_ACCEPTED
    assert v.takeoffs == [20.0] and v.mode == GUIDED, "param7 is AMSL"
    assert p.mode() == (AUTO, SUB_TAKEOFF) and p.heartbeat_mode() == (encode(AUTO, SUB_TAKEOFF), mav.MAV_AUTOPILOT_PX4)
    p.takeoff_reached()
    assert p.mode() == (AUTO, SUB_LOITER) and v.mode == LOITER
    assert p.takeoff((NAN,) * 7) == mav.MAV_RESULT_ACCEPTED and v.takeoffs[-1] == 2.5
    v.landed = False
    assert p.takeoff((NAN,) * 7) == mav.MAV_RESULT_FAILED, "PX4 takes off from the ground only"


def test_px4_offboard_loss_switches_to_the_mode_com_obl_rc_act_names() -> None:
    for action, mode, name in ((0, mav.COPTER_MODE_STABILIZE, "POSCTL"), (3, RTL, "AUTO.RTL"), (4, LAND, "AUTO.LAND")):
        p, v = px4()
        v.params.values["COM_OBL_RC_ACT"] = float(action)
        v.mode = GUIDED
        p.setpoint_lost()
        assert v.mode == mode and v.texts == [f"Failsafe: offboard lost, {name}"], (action, v.texts)
    assert p.setpoint_timeout_param == "COM_OF_LOSS_T"


def test_px4_int32_parameters_travel_byte_wise_and_a_wrong_type_is_refused() -> None:
    p, v = px4()
    spec = v.params.spec("COM_OBL_RC_ACT")
    field_3 = p.param_field(mav.MAV_PARAM_TYPE_INT32, 3.0)
    assert field_3 != 3.0 and math.isclose(field_3, 4.2e-45, rel_tol=0.1), "3's bytes read as a float"
    msg = mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", field_3, mav.MAV_PARAM_TYPE_INT32)
    assert p.param_set_value("COM_OBL_RC_ACT", spec, msg) == 3.0
    msg = mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", 3.0, mav.MAV_PARAM_TYPE_REAL32)
    assert p.param_set_value("COM_OBL_RC_ACT", spec, msg) is None
    assert v.texts == ["[pm] param types mismatch param: COM_OBL_RC_ACT"]


def test_ardupilot_passes_its_mode_numbers_and_real32_values_through() -> None:
    v = Airframe(ParamStore(initial_values(VehicleConfig()), SPECS), mode=GUIDED)
    a = ArduPilot(v)
    assert a.heartbeat_mode() == (GUIDED, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert a.admits_setpoint(setpoint()) and a.param_field(mav.MAV_PARAM_TYPE_INT32, 3.0) == 3.0
    assert a.set_mode_command((1, RTL, 0, 0, 0, 0, 0)) == mav.MAV_RESULT_ACCEPTED and v.mode == RTL
    v.mode = GUIDED
    assert a.takeoff((NAN,) * 6 + (15.0,)) == mav.MAV_RESULT_ACCEPTED and v.takeoffs == [15.0], "param7 above home"
    assert a.setpoint_timeout_param == "GUID_TIMEOUT"
