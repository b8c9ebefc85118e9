"""No setpoint for longer than GUID_TIMEOUT (vehicle time) makes the vehicle stop and hold, as ArduCopter."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.setpoint import IGNORE_POSITION, velocity_target
from sim_vehicle.testing import lockstep_vehicle

GUIDED = mav.COPTER_MODE_GUIDED
VN_M_S = 8.0
HOLD_DRIFT_LIMIT_M = 0.5
STOP_WITHIN_S = 5.0
STOPPED_M_S = 0.2


def take_off(fc: LockstepClient, alt_m: float = 20.0) -> None:
    fc.step(2)
    assert fc.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED).result == (
        mav.MAV_RESULT_ACCEPTED
    )
    assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    assert fc.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m).result == mav.MAV_RESULT_ACCEPTED
    took = fc.step_until(
        lambda m: m["GLOBAL_POSITION_INT"].relative_alt >= (alt_m - 0.5) * 1000, limit_s=20, step_s=0.5
    )
    assert took is not None, f"takeoff did not reach {alt_m} m in 20 s"


def stream_velocity(fc: LockstepClient, seconds: float, rate_hz: float = 10.0) -> None:
    for _ in range(int(seconds * rate_hz)):
        fc.send(velocity_target(VN_M_S, 0.0))
        fc.step(1, 1.0 / rate_hz)


def speed_m_s(fc: LockstepClient) -> float:
    lp = fc.latest["LOCAL_POSITION_NED"]
    return math.hypot(lp.vx, lp.vy)


def test_setpoint_timeout_stops_the_vehicle_and_it_holds_position() -> None:
    with lockstep_vehicle() as fc:
        take_off(fc)
        stream_velocity(fc, 5.0)
        assert abs(speed_m_s(fc) - VN_M_S) < 0.1, f"speed {speed_m_s(fc):.2f} m/s before the timeout"

        fc.step(1, 0.8)  # silent, but still inside the default 1 s timeout
        assert abs(speed_m_s(fc) - VN_M_S) < 0.1, f"slowed to {speed_m_s(fc):.2f} m/s before GUID_TIMEOUT"

        stopped_s = fc.step_until(lambda m: speed_m_s(fc) < STOPPED_M_S, limit_s=STOP_WITHIN_S, step_s=0.2)
        assert stopped_s is not None, f"still at {speed_m_s(fc):.2f} m/s {STOP_WITHIN_S} s after the timeout"
        assert any("setpoint timeout" in t for t in fc.texts), f"no STATUSTEXT about the timeout: {fc.texts}"
        held = fc.latest["LOCAL_POSITION_NED"]
        fc.step(10)
        now = fc.latest["LOCAL_POSITION_NED"]
        drift = math.dist((held.x, held.y, held.z), (now.x, now.y, now.z))
        assert drift < HOLD_DRIFT_LIMIT_M, f"drifted {drift:.2f} m while holding (> limit {HOLD_DRIFT_LIMIT_M} m)"
        echo = fc.latest["POSITION_TARGET_LOCAL_NED"]
        assert not echo.type_mask & IGNORE_POSITION, f"hold should be a position target, echo mask {echo.type_mask:#x}"


def test_guid_timeout_parameter_changes_the_timeout() -> None:
    with lockstep_vehicle() as fc:
        fc.conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 3.0, mav.MAV_PARAM_TYPE_REAL32)
        fc.step(1, 0.1)
        assert fc.latest["PARAM_VALUE"].param_value == 3.0, "PARAM_SET GUID_TIMEOUT not echoed as 3.0"
        take_off(fc)
        stream_velocity(fc, 3.0)
        fc.step(1, 2.5)
        assert abs(speed_m_s(fc) - VN_M_S) < 0.1, f"slowed to {speed_m_s(fc):.2f} m/s 2.5 s into a 3 s timeout"
        fc.step(1, 3.0)
        assert speed_m_s(fc) < VN_M_S - 1.0, f"still at {speed_m_s(fc):.2f} m/s after the 3 s timeout"
