"""SET_POSITION_TARGET_* messages -> a :class:`~sim_vehicle.dynamics.Setpoint` in local NED.

Pure: takes the decoded message fields, the vehicle's pose and its limits, and returns the
setpoint it will fly plus what was clipped, or a rejection. Conventions follow ArduCopter:

- ``LOCAL_NED``: position from home, velocity/acceleration in NED.
- ``LOCAL_OFFSET_NED``: position offset from the current position; velocity/acceleration NED.
- ``BODY_NED``, ``BODY_OFFSET_NED``, ``BODY_FRD``: position offset from the current position
  and velocity/acceleration, all rotated by the current yaw (x forward, y right, z down).
- ``GLOBAL_INT`` / ``GLOBAL`` (altitude AMSL), ``GLOBAL_RELATIVE_ALT_INT`` / ``..._ALT`` and
  ``GLOBAL_TERRAIN_ALT_INT`` (treated as relative to home: no terrain model) for the global message.
- Yaw is absolute (from north) in every frame.

``type_mask`` bits are pymavlink's ``POSITION_TARGET_TYPEMASK_*`` (a set bit ignores the field;
``FORCE_SET`` is read as acceleration). Each axis is honoured on its own (see ``Setpoint``);
ignored fields may hold anything, used fields must be finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import NedFrame
from sim_vehicle.dynamics import KinematicState, Limits, Setpoint

BODY_FRAMES = {mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED, mav.MAV_FRAME_BODY_FRD}
LOCAL_FRAMES = {mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, *BODY_FRAMES}
GLOBAL_AMSL_FRAMES = {mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT}
GLOBAL_REL_FRAMES = {
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}

# One ignore bit per axis, in x, y, z order.
IGNORE_POS = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE,
    mav.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    mav.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
IGNORE_VEL = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    mav.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)
IGNORE_ACC = (
    mav.POSITION_TARGET_TYPEMASK_AX_IGNORE,
    mav.POSITION_TARGET_TYPEMASK_AY_IGNORE,
    mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
)
IGNORE_YAW = mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


@dataclass(frozen=True)
class Decoded:
    """A setpoint ready to fly, with a note per clipped quantity (empty if nothing was clipped)."""

    setpoint: Setpoint
    clipped: tuple[str, ...]


@dataclass(frozen=True)
class Rejected:
    reason: str


def _used(mask: int, bits: tuple[int, int, int], values: tuple[float, float, float]) -> list[float | None]:
    return [None if mask & b else float(v) for b, v in zip(bits, values, strict=True)]


def _rotate(vec: list[float | None], yaw_rad: float) -> list[float | None]:
    """Body (forward, right, down) -> NED. A horizontal pair is rotated only if both are given."""
    x, y, z = vec
    if x is None and y is None:
        return vec
    fx, fy = x or 0.0, y or 0.0
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return [fx * c - fy * s, fx * s + fy * c, z]


def _check_finite(groups: dict[str, list[float | None]], yaw: float | None, yaw_rate: float | None) -> str | None:
    for name, vals in groups.items():
        for axis, v in zip("xyz", vals, strict=True):
            if v is not None and not math.isfinite(v):
                return f"non-finite {name}{axis}"
    if yaw is not None and not math.isfinite(yaw):
        return "non-finite yaw"
    if yaw_rate is not None and not math.isfinite(yaw_rate):
        return "non-finite yaw_rate"
    return None


def _clip(
    pos: list[float | None],
    vel: list[float | None],
    acc: list[float | None],
    yaw_rate: float | None,
    lim: Limits,
    notes: list[str],
) -> float | None:
    """Clip in place to the vehicle's limits, noting each change; returns the clipped yaw rate."""
    if pos[2] is not None and pos[2] > 0.0:
        notes.append(f"z {pos[2]:.1f}->0 m (below home)")
        pos[2] = 0.0
    for name, vec, lim_xy, lo_z, hi_z, unit in (
        ("v", vel, lim.speed_xy_max_m_s, -lim.speed_up_max_m_s, lim.speed_down_max_m_s, "m/s"),
        ("a", acc, lim.accel_xy_max_m_s2, -lim.accel_z_max_m_s2, lim.accel_z_max_m_s2, "m/s/s"),
    ):
        if vec[0] is not None or vec[1] is not None:
            x, y = vec[0] or 0.0, vec[1] or 0.0
            norm = math.hypot(x, y)
            if norm > lim_xy:
                s = lim_xy / norm
                vec[0] = None if vec[0] is None else vec[0] * s
                vec[1] = None if vec[1] is None else vec[1] * s
                notes.append(f"{name}xy {norm:.1f}->{lim_xy:.1f} {unit}")
        if vec[2] is not None and not lo_z <= vec[2] <= hi_z:
            clipped = min(max(vec[2], lo_z), hi_z)
            notes.append(f"{name}z {vec[2]:.1f}->{clipped:.1f} {unit}")
            vec[2] = clipped
    if yaw_rate is not None and abs(yaw_rate) > lim.yaw_rate_max_rad_s:
        clipped_rate = math.copysign(lim.yaw_rate_max_rad_s, yaw_rate)
        notes.append(f"yaw_rate {math.degrees(yaw_rate):.0f}->{math.degrees(clipped_rate):.0f} deg/s")
        yaw_rate = clipped_rate
    return yaw_rate


def _finish(
    pos: list[float | None],
    vel: list[float | None],
    acc: list[float | None],
    mask: int,
    yaw: float,
    yaw_rate: float,
    state: KinematicState,
    lim: Limits,
) -> Decoded | Rejected:
    yaw_v = None if mask & IGNORE_YAW else float(yaw)
    rate_v = None if mask & IGNORE_YAW_RATE else float(yaw_rate)
    bad = _check_finite({"": pos, "v": vel, "a": acc}, yaw_v, rate_v)
    if bad:
        return Rejected(bad)
    notes: list[str] = []
    rate_v = _clip(pos, vel, acc, rate_v, lim, notes)
    sp = Setpoint(
        pos_ned_m=(pos[0], pos[1], pos[2]),
        vel_ned_m_s=(vel[0], vel[1], vel[2]),
        acc_ned_m_s2=(acc[0], acc[1], acc[2]),
        yaw_rad=yaw_v,
        yaw_rate_rad_s=rate_v,
        hold_ned_m=state.pos,
    )
    return Decoded(sp, tuple(notes))


def decode_local(
    msg: mav.MAVLink_set_position_target_local_ned_message, state: KinematicState, lim: Limits
) -> Decoded | Rejected:
    """SET_POSITION_TARGET_LOCAL_NED fields -> setpoint in local NED."""
    frame = int(msg.coordinate_frame)
    if frame not in LOCAL_FRAMES:
        return Rejected(f"frame {frame} unsupported")
    mask = int(msg.type_mask)
    pos = _used(mask, IGNORE_POS, (msg.x, msg.y, msg.z))
    vel = _used(mask, IGNORE_VEL, (msg.vx, msg.vy, msg.vz))
    acc = _used(mask, IGNORE_ACC, (msg.afx, msg.afy, msg.afz))
    bad = _check_finite({"": pos, "v": vel, "a": acc}, None, None)
    if bad:
        return Rejected(bad)
    if frame in BODY_FRAMES:
        pos, vel, acc = (_rotate(v, state.yaw_rad) for v in (pos, vel, acc))
    if frame != mav.MAV_FRAME_LOCAL_NED:
        pos = [None if p is None else p + c for p, c in zip(pos, state.pos, strict=True)]
    return _finish(pos, vel, acc, mask, msg.yaw, msg.yaw_rate, state, lim)


def decode_global(
    msg: mav.MAVLink_set_position_target_global_int_message, state: KinematicState, lim: Limits, frame_ned: NedFrame
) -> Decoded | Rejected:
    """SET_POSITION_TARGET_GLOBAL_INT fields -> setpoint in local NED."""
    frame = int(msg.coordinate_frame)
    if frame not in GLOBAL_AMSL_FRAMES | GLOBAL_REL_FRAMES:
        return Rejected(f"frame {frame} unsupported")
    mask = int(msg.type_mask)
    lat, lon, alt = _used(mask, IGNORE_POS, (msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt))
    vel = _used(mask, IGNORE_VEL, (msg.vx, msg.vy, msg.vz))
    acc = _used(mask, IGNORE_ACC, (msg.afx, msg.afy, msg.afz))
    bad = _check_finite({"": [lat, lon, alt], "v": vel, "a": acc}, None, None)
    if bad:
        return Rejected(bad)
    pos: list[float | None] = [None, None, None]
    home = frame_ned.home
    if lat is not None or lon is not None:
        if lat is None or lon is None or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return Rejected("lat/lon must be given together and valid")
        n, e, _ = frame_ned.to_ned(lat, lon, home.alt_m)
        pos[0], pos[1] = n, e
    if alt is not None:
        pos[2] = -(alt - home.alt_m) if frame in GLOBAL_AMSL_FRAMES else -alt
    return _finish(pos, vel, acc, mask, msg.yaw, msg.yaw_rate, state, lim)
