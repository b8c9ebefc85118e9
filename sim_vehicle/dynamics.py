"""Multicopter point-mass model: tracks position / velocity / acceleration setpoints under limits.

Pure float math, no numpy (one vehicle, called at the physics rate). Frame: local NED, metres
from home; yaw from north, clockwise, radians. The controller is a cascade like ArduCopter's:
a square-root position controller (never asks for more speed than it can brake from) feeds a
first-order velocity loop whose output, plus any acceleration feed-forward, is the commanded
acceleration. Speeds and accelerations are clipped to :class:`Limits` (horizontal as vectors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

GRAVITY_M_S2 = 9.80665
POS_GAIN_1_S = 1.0
"""Position loop gain (1/s)."""
VEL_GAIN_1_S = 2.0
"""Velocity loop gain (1/s): a 0.5 s time constant."""
YAW_GAIN_1_S = 2.0

Vec3 = tuple[float, float, float]
OptVec3 = tuple[float | None, float | None, float | None]


@dataclass(frozen=True)
class Limits:
    """Kinematic limits (all positive)."""

    speed_xy_max_m_s: float
    speed_up_max_m_s: float
    speed_down_max_m_s: float
    accel_xy_max_m_s2: float
    accel_z_max_m_s2: float
    yaw_rate_max_rad_s: float
    velocity_tc_s: float = 1.0 / VEL_GAIN_1_S
    """Horizontal velocity loop time constant; 0: the velocity setpoint is flown at once, unclipped
    by the acceleration limit (a point mass, as the scenario's kinematics)."""


@dataclass(frozen=True)
class Setpoint:
    """What the vehicle flies, per axis in local NED. ``None`` = that component is not commanded.

    Per axis: a position target (with the velocity as feed-forward) wins; else a velocity
    target; else an acceleration; an axis with none of them holds ``hold_ned_m``.
    Yaw: an absolute ``yaw_rad`` wins over ``yaw_rate_rad_s``; neither means keep the heading.
    """

    pos_ned_m: OptVec3 = (None, None, None)
    vel_ned_m_s: OptVec3 = (None, None, None)
    acc_ned_m_s2: OptVec3 = (None, None, None)
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    hold_ned_m: Vec3 = (0.0, 0.0, 0.0)

    @cached_property
    def plans(self) -> tuple[AxisPlan, AxisPlan, AxisPlan]:
        return axis_plans(self)

    @cached_property
    def uses_velocity_or_accel(self) -> bool:
        return any(v is not None for v in self.vel_ned_m_s + self.acc_ned_m_s2) or self.yaw_rate_rad_s is not None


def hold_at(pos_ned_m: Vec3, yaw_rad: float | None = None) -> Setpoint:
    """Hold a position (and optionally a heading)."""
    return Setpoint(pos_ned_m=pos_ned_m, yaw_rad=yaw_rad, hold_ned_m=pos_ned_m)


@dataclass
class KinematicState:
    """The vehicle's state in local NED. Mutated in place by :func:`step`."""

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    an_m_s2: float = 0.0
    ae_m_s2: float = 0.0
    ad_m_s2: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0

    @property
    def pos(self) -> Vec3:
        return (self.north_m, self.east_m, self.down_m)

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.vn_m_s, self.ve_m_s)


def wrap_pi(angle_rad: float) -> float:
    """Wrap into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _clip_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0.0:
        s = limit / n
        return x * s, y * s
    return x, y


def _sqrt_speed(err_m: float, gain: float, accel: float) -> float:
    """Speed towards a target ``err_m`` away: linear near it, braking-limited far from it."""
    a = abs(err_m)
    linear_limit = accel / (gain * gain)
    speed = gain * a if a <= linear_limit else math.sqrt(2.0 * accel * (a - 0.5 * linear_limit))
    return math.copysign(speed, err_m)


AxisPlan = tuple[float | None, float, float, bool]
"""Per axis: (position target or None, velocity target/feed-forward, acceleration feed-forward,
whether the velocity loop runs). Precomputed once per setpoint, used every tick."""


def _plan_axis(p: float | None, v: float | None, a: float | None, hold: float) -> AxisPlan:
    if p is None and v is None and a is None:
        return (hold, 0.0, 0.0, True)  # nothing commanded on this axis: hold it
    if p is None and v is None:
        return (None, 0.0, a or 0.0, False)  # pure acceleration
    return (p, v or 0.0, a or 0.0, True)


def axis_plans(sp: Setpoint) -> tuple[AxisPlan, AxisPlan, AxisPlan]:
    p, v, a, h = sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, sp.hold_ned_m
    return (_plan_axis(p[0], v[0], a[0], h[0]), _plan_axis(p[1], v[1], a[1], h[1]), _plan_axis(p[2], v[2], a[2], h[2]))


def desired_velocity(state: KinematicState, sp: Setpoint, lim: Limits) -> Vec3:
    """The velocity the position loop asks for (NED), clipped to the speed limits."""
    (pn, vn, _, _), (pe, ve, _, _), (pd, vd, _, _) = sp.plans
    half_xy, half_z = 0.5 * lim.accel_xy_max_m_s2, 0.5 * lim.accel_z_max_m_s2
    if pn is not None:
        vn = _sqrt_speed(pn - state.north_m, POS_GAIN_1_S, half_xy) + vn
    if pe is not None:
        ve = _sqrt_speed(pe - state.east_m, POS_GAIN_1_S, half_xy) + ve
    if pd is not None:
        vd = _sqrt_speed(pd - state.down_m, POS_GAIN_1_S, half_z) + vd
    vn, ve = _clip_norm(vn, ve, lim.speed_xy_max_m_s)
    return vn, ve, min(max(vd, -lim.speed_up_max_m_s), lim.speed_down_max_m_s)


def step(state: KinematicState, sp: Setpoint, lim: Limits, dt_s: float) -> None:
    """Advance ``state`` by ``dt_s`` flying ``sp`` (semi-implicit Euler). Ground is down = 0."""
    vdn, vde, vdd = desired_velocity(state, sp, lim)
    (_, _, afn, tn), (_, _, afe, te), (_, _, afd, td) = sp.plans
    vn0, ve0, vd0 = state.vn_m_s, state.ve_m_s, state.vd_m_s
    instant = lim.velocity_tc_s <= 0.0
    gain_xy = 1.0 / dt_s if instant else 1.0 / lim.velocity_tc_s
    an = (gain_xy * (vdn - vn0) if tn else 0.0) + afn
    ae = (gain_xy * (vde - ve0) if te else 0.0) + afe
    ad = (VEL_GAIN_1_S * (vdd - vd0) if td else 0.0) + afd
    if not instant:
        an, ae = _clip_norm(an, ae, lim.accel_xy_max_m_s2)
    ad = min(max(ad, -lim.accel_z_max_m_s2), lim.accel_z_max_m_s2)

    if instant and tn and te and afn == 0.0 and afe == 0.0:
        vn, ve = _clip_norm(vdn, vde, lim.speed_xy_max_m_s)  # exactly the setpoint, no rounding of v0 + dv
    else:
        vn, ve = _clip_norm(vn0 + an * dt_s, ve0 + ae * dt_s, lim.speed_xy_max_m_s)
    vd = min(max(vd0 + ad * dt_s, -lim.speed_up_max_m_s), lim.speed_down_max_m_s)
    state.an_m_s2, state.ae_m_s2, state.ad_m_s2 = (vn - vn0) / dt_s, (ve - ve0) / dt_s, (vd - vd0) / dt_s
    state.vn_m_s, state.ve_m_s, state.vd_m_s = vn, ve, vd
    state.north_m += vn * dt_s
    state.east_m += ve * dt_s
    state.down_m += vd * dt_s
    if state.down_m > 0.0:
        state.down_m = 0.0
        state.vd_m_s = min(state.vd_m_s, 0.0)
        state.ad_m_s2 = min(state.ad_m_s2, 0.0)

    rate = YAW_GAIN_1_S * wrap_pi(sp.yaw_rad - state.yaw_rad) if sp.yaw_rad is not None else sp.yaw_rate_rad_s or 0.0
    rate = min(max(rate, -lim.yaw_rate_max_rad_s), lim.yaw_rate_max_rad_s)
    state.yaw_rate_rad_s = rate
    state.yaw_rad = wrap_pi(state.yaw_rad + rate * dt_s)


def attitude_rad(state: KinematicState) -> tuple[float, float]:
    """(roll, pitch) a multicopter needs for its current acceleration (thrust along -z body)."""
    cy, sy = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
    a_fwd = state.an_m_s2 * cy + state.ae_m_s2 * sy
    a_right = -state.an_m_s2 * sy + state.ae_m_s2 * cy
    lift = max(GRAVITY_M_S2 - state.ad_m_s2, 1.0)
    pitch = -math.atan2(a_fwd, lift)
    roll = math.atan2(a_right * math.cos(pitch), lift)
    return roll, pitch
