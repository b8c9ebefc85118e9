"""Telemetry message builders: vehicle state -> pymavlink message objects (MAVLink 2, ardupilotmega).

One function per message, pure. Units on the wire follow the MAVLink spec (degE7, mm, cm/s,
cdeg); the conversion from our SI values happens here and nowhere else.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import NedFrame
from icsrl_mav.referee import HostileReport, Referee
from sim_vehicle.dynamics import KinematicState, Setpoint, attitude_rad
from sim_vehicle.setpoints import IGNORE_ACC, IGNORE_POS, IGNORE_VEL, IGNORE_YAW, IGNORE_YAW_RATE

# Sensors we claim present, enabled and healthy (MAVSDK's health flags read these bits).
SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)
ICAO_BASE = 0xC1C500
"""ICAO address of hostile j is ICAO_BASE + j."""
ADSB_FLAGS = (
    mav.ADSB_FLAGS_VALID_COORDS
    | mav.ADSB_FLAGS_VALID_ALTITUDE
    | mav.ADSB_FLAGS_VALID_HEADING
    | mav.ADSB_FLAGS_VALID_VELOCITY
    | mav.ADSB_FLAGS_VALID_CALLSIGN
    | mav.ADSB_FLAGS_SIMULATED
)


def _cdeg(angle_rad: float) -> int:
    return round(math.degrees(angle_rad) % 360.0 * 100.0) % 36000


def _i16(x: float) -> int:
    return int(max(-32767, min(32767, round(x))))


def heartbeat(
    custom_mode: int,
    armed: bool,
    guided_like: bool,
    system_status: int,
    autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
) -> mav.MAVLink_message:
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED if guided_like else 0
    base |= mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode, system_status, 3)


def sys_status(ready: bool, battery_remaining_pct: int) -> mav.MAVLink_message:
    # No fence is present; its health bit is set because ground stations (MAVProxy) read a
    # cleared bit as a fence breach.
    health = SENSORS | mav.MAV_SYS_STATUS_GEOFENCE | (mav.MAV_SYS_STATUS_PREARM_CHECK if ready else 0)
    present = SENSORS | mav.MAV_SYS_STATUS_PREARM_CHECK
    return mav.MAVLink_sys_status_message(
        present, present, health, 150, 12_600, 500, battery_remaining_pct, 0, 0, 0, 0, 0, 0
    )


def system_time(epoch_unix_s: float, t_s: float) -> mav.MAVLink_message:
    return mav.MAVLink_system_time_message(int((epoch_unix_s + t_s) * 1e6), int(t_s * 1000) & 0xFFFFFFFF)


def gps_raw_int(frame: NedFrame, s: KinematicState, t_s: float, fix: bool) -> mav.MAVLink_message:
    lat, lon, alt = frame.to_geodetic(s.north_m, s.east_m, s.down_m)
    speed = s.ground_speed_m_s
    cog = _cdeg(math.atan2(s.ve_m_s, s.vn_m_s)) if speed > 0.2 else 65535
    return mav.MAVLink_gps_raw_int_message(
        int(t_s * 1e6),
        3 if fix else 1,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        70,
        120,
        round(speed * 100),
        cog,
        14 if fix else 0,
        round(alt * 1000),
        300,
        500,
        150,
        0,
        0,
    )


def global_position_int(frame: NedFrame, s: KinematicState, t_ms: int) -> mav.MAVLink_message:
    lat, lon, alt = frame.to_geodetic(s.north_m, s.east_m, s.down_m)
    return mav.MAVLink_global_position_int_message(
        t_ms,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        round(-s.down_m * 1000),
        _i16(s.vn_m_s * 100),
        _i16(s.ve_m_s * 100),
        _i16(s.vd_m_s * 100),
        _cdeg(s.yaw_rad),
    )


def local_position_ned(s: KinematicState, t_ms: int) -> mav.MAVLink_message:
    return mav.MAVLink_local_position_ned_message(t_ms, s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s)


def attitude(s: KinematicState, t_ms: int) -> mav.MAVLink_message:
    roll, pitch = attitude_rad(s)
    return mav.MAVLink_attitude_message(t_ms, roll, pitch, s.yaw_rad, 0.0, 0.0, s.yaw_rate_rad_s)


def vfr_hud(frame: NedFrame, s: KinematicState, armed: bool) -> mav.MAVLink_message:
    alt = frame.home.alt_m - s.down_m
    throttle = 0 if not armed else int(max(0, min(100, 45 - 5 * s.ad_m_s2)))
    heading = round(math.degrees(s.yaw_rad) % 360.0) % 360
    speed = s.ground_speed_m_s
    return mav.MAVLink_vfr_hud_message(speed, speed, heading, throttle, alt, -s.vd_m_s)


def home_position(frame: NedFrame, t_s: float) -> mav.MAVLink_message:
    h = frame.home
    return mav.MAVLink_home_position_message(
        round(h.lat_deg * 1e7),
        round(h.lon_deg * 1e7),
        round(h.alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(t_s * 1e6),
    )


def extended_sys_state(landed_state: int) -> mav.MAVLink_message:
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, landed_state)


def position_target_local_ned(sp: Setpoint, t_ms: int) -> mav.MAVLink_message:
    """Echo of the setpoint flown, in LOCAL_NED with the ignore bits of its unset components."""
    mask = 0
    vals = []
    for bits, vec in ((IGNORE_POS, sp.pos_ned_m), (IGNORE_VEL, sp.vel_ned_m_s), (IGNORE_ACC, sp.acc_ned_m_s2)):
        for b, v in zip(bits, vec, strict=True):
            mask |= b if v is None else 0
            vals.append(0.0 if v is None else v)
    mask |= IGNORE_YAW if sp.yaw_rad is None else 0
    mask |= IGNORE_YAW_RATE if sp.yaw_rate_rad_s is None else 0
    return mav.MAVLink_position_target_local_ned_message(
        t_ms, mav.MAV_FRAME_LOCAL_NED, mask, *vals, sp.yaw_rad or 0.0, sp.yaw_rate_rad_s or 0.0
    )


def adsb_vehicle(frame: NedFrame, h: HostileReport, alt_above_home_m: float) -> mav.MAVLink_message:
    lat, lon, _ = frame.to_geodetic(h.north_m, h.east_m, -alt_above_home_m)
    return mav.MAVLink_adsb_vehicle_message(
        ICAO_BASE + h.index,
        round(lat * 1e7),
        round(lon * 1e7),
        mav.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        round((frame.home.alt_m + alt_above_home_m) * 1000),
        _cdeg(math.atan2(h.ve_m_s, h.vn_m_s)),
        round(math.hypot(h.vn_m_s, h.ve_m_s) * 100),
        0,
        f"HOST{h.index}".encode(),
        mav.ADSB_EMITTER_TYPE_UAV,
        0,
        ADSB_FLAGS,
        0,
    )


def autopilot_version(uid: int) -> mav.MAVLink_message:
    caps = (
        mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    )
    version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # reported as ArduCopter 4.5.0 "official"
    return mav.MAVLink_autopilot_version_message(
        caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741, uid, [0] * 18
    )


def statustext(severity: int, text: str) -> mav.MAVLink_message:
    return mav.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)


SCENARIO_VALUES = ("tgt_n_m", "tgt_e_m", "ep_t_s", "att_t_s", "outcome", "org_n_m", "org_e_m")
"""NAMED_VALUE_FLOAT names of the scenario state: target north/east from home (m), episode
time (s), accumulated time under attack (s), outcome code (index into ``world.OUTCOMES``), and
home's position in the scenario's area frame (m from its south-west corner), which a decision
method needs (``world = local + origin``)."""


def scenario_values(referee: Referee, t_ms: int) -> list[mav.MAVLink_message]:
    """The scenario state, one NAMED_VALUE_FLOAT per name of ``SCENARIO_VALUES``."""
    tn, te = referee.target_ne_m
    on, oe = (float(v) for v in referee.origin_ne_m)
    values = (tn, te, referee.episode_time_s, referee.attack_time_s, float(referee.outcome_code), on, oe)
    return [
        mav.MAVLink_named_value_float_message(t_ms, name.encode(), value)
        for name, value in zip(SCENARIO_VALUES, values, strict=True)
    ]
