"""The 2-D nearly-constant-velocity (NCV) motion model, as plain matrices.

State ``x = [north_m, east_m, vn_m_s, ve_m_s]`` in the scenario's local north-east frame.
Process noise is continuous white acceleration with spectral density ``q`` (m^2/s^3) on each
axis (Bar-Shalom, *Estimation with Applications to Tracking and Navigation*, Sec. 6.2.2).

:func:`transition` and :func:`process_noise` take a scalar ``dt_s`` (a ``(4, 4)`` matrix) or an
array of them (``(..., 4, 4)``); :mod:`icsrl_mav.tracking.batched` uses the same noise terms.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.errors import TrackingError

STATE_NAMES = ("north_m", "east_m", "vn_m_s", "ve_m_s")

# Measurement matrices: position only, or position and velocity (ADS-B reports both).
H_POSITION = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
H_POSITION_VELOCITY = np.eye(4)

MAX_DT_S = 1e9
"""Longest time step the model accepts (about 32 years). Longer steps are not a tracking
problem but a broken clock, and ``dt^3`` overflows long before ``1e300``."""


def _check_dt(dt_s: float | np.ndarray, where: str) -> np.ndarray:
    dt = np.asarray(dt_s, dtype=float)
    if not np.all((dt > 0) & (dt <= MAX_DT_S)):  # NaN fails both comparisons
        bad = dt[~((dt > 0) & (dt <= MAX_DT_S))].ravel()[:3].tolist()
        raise TrackingError(f"{where}: implausible time step dt_s={bad} (need 0 < dt_s <= {MAX_DT_S:g})")
    return dt


_NOISE_POWERS = np.array([3.0, 2.0, 1.0])


def noise_terms(dt_s: np.ndarray, q_m2_s3: float) -> np.ndarray:
    """Per-axis entries of ``Q(dt)``, ``(..., 3)``: ``q dt^3/3, q dt^2/2, q dt`` (position-position,
    position-velocity, velocity-velocity). No checks: callers pass ``0 <= dt <= MAX_DT_S``."""
    return np.asarray(dt_s, dtype=float)[..., None] ** _NOISE_POWERS * (q_m2_s3 / _NOISE_POWERS)


def transition(dt_s: float | np.ndarray) -> np.ndarray:
    """State transition ``F(dt)``: position += velocity * dt, velocity unchanged."""
    dt = _check_dt(dt_s, "transition")
    f = np.broadcast_to(np.eye(4), (*dt.shape, 4, 4)).copy()
    f[..., 0, 2] = f[..., 1, 3] = dt
    return f


def process_noise(dt_s: float | np.ndarray, q_m2_s3: float) -> np.ndarray:
    """Process noise ``Q(dt)`` of the continuous white-noise-acceleration model.

    Per axis ``q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]``, interleaved into the state order. A time
    step outside ``(0, MAX_DT_S]`` raises :class:`~icsrl_mav.errors.TrackingError`.
    """
    dt = _check_dt(dt_s, "process_noise")
    qpp, qpv, qvv = np.moveaxis(noise_terms(dt, q_m2_s3), -1, 0)
    q = np.zeros((*dt.shape, 4, 4))
    for pos, vel in ((0, 2), (1, 3)):
        q[..., pos, pos] = qpp
        q[..., pos, vel] = q[..., vel, pos] = qpv
        q[..., vel, vel] = qvv
    return q


def cv_extrapolate(state: np.ndarray, lead_s: np.ndarray) -> np.ndarray:
    """Constant-velocity positions ``(..., M, 2)`` of states ``(..., 4)`` after each lead in ``lead_s`` ``(M,)``."""
    state = np.asarray(state, dtype=float)
    lead = np.asarray(lead_s, dtype=float)
    return state[..., None, :2] + lead[:, None] * state[..., None, 2:4]
