"""Guided-mode setpoints (SET_POSITION_TARGET_LOCAL_NED): type masks and message builders.

A set bit in ``type_mask`` means "ignore this field" (``POSITION_TARGET_TYPEMASK``); every mask
here is composed from pymavlink's enum, never written as a number. ArduPilot flies them in
GUIDED, PX4 in OFFBOARD; the same masks appear in their documentation as hex: velocity only
0x0DC7, velocity + yaw rate 0x05C7, velocity + yaw 0x09C7 (MAVSDK's offboard), position only
0x0DF8.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

IGNORE_POSITION = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
IGNORE_VELOCITY = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
IGNORE_ACCELERATION = (
    mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
IGNORE_YAW = mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

MASK_VELOCITY = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW | IGNORE_YAW_RATE
"""Velocity only; the vehicle keeps its yaw."""
MASK_VELOCITY_YAW_RATE = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW
"""Velocity and yaw rate: the decision loop's command (speed change and turn rate)."""
MASK_VELOCITY_YAW = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW_RATE
"""Velocity and absolute yaw (MAVSDK's ``offboard.set_velocity_ned``)."""
MASK_POSITION = IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW | IGNORE_YAW_RATE
"""Position only."""


def velocity_target(
    vn_m_s: float,
    ve_m_s: float,
    vd_m_s: float = 0.0,
    yaw_rate_rad_s: float | None = None,
    *,
    target_system: int = 1,
    target_component: int = 1,
    time_boot_ms: int = 0,
) -> mav.MAVLink_set_position_target_local_ned_message:
    """A NED velocity setpoint in ``MAV_FRAME_LOCAL_NED``, with a yaw rate if one is given."""
    mask = MASK_VELOCITY if yaw_rate_rad_s is None else MASK_VELOCITY_YAW_RATE
    return mav.MAVLink_set_position_target_local_ned_message(
        time_boot_ms,
        target_system,
        target_component,
        mav.MAV_FRAME_LOCAL_NED,
        mask,
        0.0,
        0.0,
        0.0,
        vn_m_s,
        ve_m_s,
        vd_m_s,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0 if yaw_rate_rad_s is None else yaw_rate_rad_s,
    )


def position_target(
    north_m: float,
    east_m: float,
    down_m: float,
    *,
    frame: int = mav.MAV_FRAME_LOCAL_NED,
    target_system: int = 1,
    target_component: int = 1,
    time_boot_ms: int = 0,
) -> mav.MAVLink_set_position_target_local_ned_message:
    """A position setpoint: from home in ``MAV_FRAME_LOCAL_NED``, an offset in the offset and body frames."""
    return mav.MAVLink_set_position_target_local_ned_message(
        time_boot_ms,
        target_system,
        target_component,
        frame,
        MASK_POSITION,
        north_m,
        east_m,
        down_m,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
