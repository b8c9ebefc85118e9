"""Friendly kinematics: the paper's Eq. 5-6, shared by the world and the planners.

The command ``u = (a, w)`` is a longitudinal acceleration (m/s^2) and a turn rate (rad/s,
positive clockwise seen from above, i.e. towards east when heading north). One step of
length ``dt`` is semi-implicit Euler: speed and heading change first, then the position moves
with the *new* velocity. The limits are ``|a| <= a_max``, ``|w| <= w_max``, ``|v w| <=
lat_acc_max`` (the turn-rate limit tightens at high speed) and ``v_min <= v <= v_max``.

These are plain functions of arrays of any batch shape, in float64: the world steps ``(N,)``
friendlies with them, and the PSO and game-theory planners roll candidate manoeuvres forward
with the very same code, so a plan and its execution cannot drift apart.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.scenario import ScenarioConfig

TWO_PI = 2.0 * np.pi

SPEED_FLOOR_M_S = 1e-6
"""Ours: ``lat_acc_max / v`` is evaluated at ``max(v, this)`` so that a speed of 0 (an external
vehicle hovering, a test) gives the plain ``w_max`` limit instead of a division by zero."""


def row_norm(x: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """Euclidean norm over the last axis: ``np.linalg.norm(x, axis=-1)``'s exact arithmetic
    (``sqrt(add.reduce(x * x))``) without its Python-level dispatch, which dominates on the few
    rows of a partial reset."""
    return np.sqrt(np.add.reduce(x * x, axis=-1, keepdims=keepdims))


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi, pi)."""
    return (angle_rad + np.pi) % TWO_PI - np.pi


def clip_command(
    config: ScenarioConfig, accel_m_s2: np.ndarray, turn_rate_rad_s: np.ndarray, speed_m_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The limits of Eq. 6: ``|a| <= a_max``, ``|w| <= min(w_max, lat_acc_max / v)``; any batch shape."""
    c = config
    a = np.clip(accel_m_s2, -c.a_max_m_s2, c.a_max_m_s2)
    w_lim = np.minimum(c.w_max_rad_s, c.lat_acc_max_m_s2 / np.maximum(speed_m_s, SPEED_FLOOR_M_S))
    return a, np.clip(turn_rate_rad_s, -w_lim, w_lim)


def step_friendly(
    config: ScenarioConfig,
    pos_m: np.ndarray,
    speed_m_s: np.ndarray,
    heading_rad: np.ndarray,
    accel_m_s2: np.ndarray,
    turn_rate_rad_s: np.ndarray,
    dt_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Friendly kinematics (paper Eq. 5-6, semi-implicit Euler) over ``dt_s`` (default: one decision step).

    ``pos_m`` is ``(..., 2)`` [north_m, east_m]; the other arrays are ``(...)``. The command is
    clipped by :func:`clip_command` first. Returns new ``(pos_m, speed_m_s, heading_rad)``.
    """
    pos, speed, heading, _, _ = step_friendly_trig(
        config, pos_m, speed_m_s, heading_rad, accel_m_s2, turn_rate_rad_s, dt_s
    )
    return pos, speed, heading


def step_friendly_trig(
    config: ScenarioConfig,
    pos_m: np.ndarray,
    speed_m_s: np.ndarray,
    heading_rad: np.ndarray,
    accel_m_s2: np.ndarray,
    turn_rate_rad_s: np.ndarray,
    dt_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`step_friendly`, also returning ``cos`` and ``sin`` of the new heading (which it
    computes anyway), so the world need not compute them again for the step's observation."""
    c = config
    dt_s = c.dt_s if dt_s is None else dt_s
    a, w = clip_command(c, accel_m_s2, turn_rate_rad_s, speed_m_s)
    speed = np.clip(speed_m_s + a * dt_s, c.v_min_m_s, c.v_max_m_s)
    heading = wrap_angle(heading_rad + w * dt_s)
    step = speed * dt_s
    pos = np.empty(np.broadcast_shapes(np.shape(pos_m), (*np.shape(step), 2)))
    cos_h, sin_h = np.cos(heading), np.sin(heading)
    pos[..., 0] = pos_m[..., 0] + step * cos_h
    pos[..., 1] = pos_m[..., 1] + step * sin_h
    return pos, speed, heading, cos_h, sin_h
