"""A pymavlink script flies the lockstep vehicle: GUIDED, arm, take off, velocity setpoints, land."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.setpoint import MASK_VELOCITY
from sim_vehicle.testing import lockstep_vehicle

GUIDED = mav.COPTER_MODE_GUIDED
COMMAND_S = 10.0
VN_M_S, VE_M_S = 6.0, -3.0
SETPOINT_RATE_HZ = 10.0
# The velocity loop has a 0.5 s time constant and a 6 m/s^2 acceleration limit: the vehicle
# lags the step command by about 0.6 s of flight, so allow 10 % of the commanded distance.
DISPLACEMENT_TOLERANCE = 0.10


def test_pymavlink_script_takes_off_flies_velocity_setpoints_and_lands() -> None:
    with lockstep_vehicle() as fc:
        ready_s = fc.step_until(
            lambda m: (
                "SYS_STATUS" in m and m["SYS_STATUS"].onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
            ),
            limit_s=5.0,
        )
        assert ready_s is not None, "pre-arm checks not passed within 5 s of vehicle time"

        ack = fc.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"DO_SET_MODE GUIDED answered {ack.result}"
        assert (ack.target_system, ack.target_component) == (255, 190), "ACK not addressed to the sender"
        ack = fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"arming answered {ack.result}: {fc.texts}"
        fc.step(1, 1.0)
        hb = fc.latest["HEARTBEAT"]
        assert hb.custom_mode == GUIDED, f"heartbeat custom_mode {hb.custom_mode}, expected GUIDED (4)"
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, "heartbeat does not show armed"

        ack = fc.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 50.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"takeoff answered {ack.result}"
        climb_s = fc.step_until(lambda m: m["GLOBAL_POSITION_INT"].relative_alt >= 49_500, limit_s=30.0)
        alt_m = fc.latest["GLOBAL_POSITION_INT"].relative_alt / 1000
        assert climb_s is not None, f"altitude {alt_m:.1f} m after 30 s (expected >= 49.5 m)"
        fc.step(1, 2.0)  # settle

        start = fc.latest["LOCAL_POSITION_NED"]
        for _ in range(int(COMMAND_S * SETPOINT_RATE_HZ)):
            fc.conn.mav.set_position_target_local_ned_send(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, MASK_VELOCITY, 0, 0, 0, VN_M_S, VE_M_S, 0, 0, 0, 0, 0, 0
            )
            fc.step(1, 1.0 / SETPOINT_RATE_HZ)
        end = fc.latest["LOCAL_POSITION_NED"]
        moved = math.hypot(end.x - start.x, end.y - start.y)
        commanded = math.hypot(VN_M_S, VE_M_S) * COMMAND_S
        error = math.hypot(end.x - start.x - VN_M_S * COMMAND_S, end.y - start.y - VE_M_S * COMMAND_S)
        assert error <= DISPLACEMENT_TOLERANCE * commanded, (
            f"moved {moved:.1f} m, commanded {commanded:.1f} m: error {error:.1f} m "
            f"(> limit {DISPLACEMENT_TOLERANCE * commanded:.1f} m)"
        )
        assert abs(end.z - start.z) < 1.0, f"altitude shifted {abs(end.z - start.z):.2f} m (> limit 1 m)"
        echo = fc.latest["POSITION_TARGET_LOCAL_NED"]
        assert (echo.vx, echo.vy) == (VN_M_S, VE_M_S), f"POSITION_TARGET_LOCAL_NED echoes {echo.vx}, {echo.vy}"

        ack = fc.command(mav.MAV_CMD_NAV_LAND)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"NAV_LAND answered {ack.result}"
        land_s = fc.step_until(
            lambda m: (
                m["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
                and not m["HEARTBEAT"].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
            ),
            limit_s=60.0,
            step_s=1.0,
        )
        assert land_s is not None, f"not landed after 60 s: alt {fc.latest['GLOBAL_POSITION_INT'].relative_alt} mm"
        ack = fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"disarm answered {ack.result}"
