"""The 2-D nearly-constant-velocity (NCV) motion model, as plain matrices.

State ``x = [north_m, east_m, vn_m_s, ve_m_s]`` in the scenario's local north-east frame.
Process noise is continuous white acceleration with spectral density ``q`` (m^2/s^3) on each
axis (Bar-Shalom, *Estimation with Applications to Tracking and Navigation*, Sec. 6.2.2).
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.errors import TrackingError

STATE_NAMES = ("north_m", "east_m", "vn_m_s", "ve_m_s")

# Measurement matrices: position only, or position and velocity (ADS-B reports both).
H_POSITION = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
H_POSITION_VELOCITY = np.eye(4)


def transition(dt_s: float) -> np.ndarray:
    """State transition ``F(dt)``: position += velocity * dt, velocity unchanged."""
    if not dt_s > 0:
        raise TrackingError(f"transition: dt_s must be positive, got {dt_s}")
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def process_noise(dt_s: float, q_m2_s3: float) -> np.ndarray:
    """Process noise ``Q(dt)`` of the continuous white-noise-acceleration model.

    Per axis ``q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]``, interleaved into the state order.
    """
    if not dt_s > 0:
        raise TrackingError(f"process_noise: dt_s must be positive, got {dt_s}")
    q = np.zeros((4, 4))
    for pos, vel in ((0, 2), (1, 3)):
        q[pos, pos] = q_m2_s3 * dt_s**3 / 3.0
        q[pos, vel] = q[vel, pos] = q_m2_s3 * dt_s**2 / 2.0
        q[vel, vel] = q_m2_s3 * dt_s
    return q


def cv_extrapolate(state: np.ndarray, lead_s: np.ndarray) -> np.ndarray:
    """Constant-velocity positions ``(..., M, 2)`` of states ``(..., 4)`` after each lead in ``lead_s`` ``(M,)``."""
    state = np.asarray(state, dtype=float)
    lead = np.asarray(lead_s, dtype=float)
    return state[..., None, :2] + lead[:, None] * state[..., None, 2:4]
