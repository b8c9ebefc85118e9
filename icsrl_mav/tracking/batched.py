"""The constant-velocity Kalman filter over arrays of tracks: predict, update, initiate, gate.

Every function takes a batch of states ``x`` ``(..., 4)`` = ``[north_m, east_m, vn_m_s, ve_m_s]``
and covariances ``P`` ``(..., 4, 4)`` of any batch shape (``(N, K)`` worlds by slots, or ``(M,)``
gathered tracks) and returns new arrays; nothing is changed in place. The model is the one in
:mod:`icsrl_mav.tracking.model` (same F, Q, H); measurement noise ``R`` comes from
:class:`~icsrl_mav.tracking.TrackerConfig`. The equations are filterpy's
(``KalmanFilter.predict`` / ``update``, Joseph-form covariance update), written once for a batch,
and equal its per-track results to rounding (tests/test_tracking_batched.py).

Masked updates are a gather and a scatter: ``i = np.nonzero(mask)``,
``x[i], P[i] = update(x[i], P[i], z[i], R)``.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.tracking.config import TrackerConfig
from icsrl_mav.tracking.model import H_POSITION, H_POSITION_VELOCITY, noise_terms, transition


def _q_basis() -> np.ndarray:
    """``(3, 16)``: Q = qpp B0 + qpv B1 + qvv B2 per axis pair (position, velocity); the axes do not couple."""
    basis = np.zeros((3, 4, 4))
    for pos, vel in ((0, 2), (1, 3)):
        basis[0, pos, pos] = 1.0
        basis[1, pos, vel] = basis[1, vel, pos] = 1.0
        basis[2, vel, vel] = 1.0
    return basis.reshape(3, 16)


_Q_BASIS = _q_basis()

try:  # the gufunc np.linalg.inv runs, without its Python-level checks (most of its time at a batch of 1-5)
    from numpy.linalg import _umath_linalg

    def _inverse(s: np.ndarray) -> np.ndarray:
        """``np.linalg.inv`` of float64 ``(..., m, m)``, bit for bit (S = H P H' + R, R > 0: never singular)."""
        return _umath_linalg.inv(s, signature="d->d")

except ImportError:  # pragma: no cover - a NumPy without the private module
    _inverse = np.linalg.inv
_EYE4 = np.eye(4)
_E_VEL = transition(1.0) - _EYE4  # F(dt) = I + dt E
_H = {  # measurement matrix by measurement size
    2: H_POSITION,
    4: H_POSITION_VELOCITY,
}


def predict(x: np.ndarray, p: np.ndarray, dt_s: np.ndarray | float, q_m2_s3: float) -> tuple[np.ndarray, np.ndarray]:
    """Predict ``dt_s`` ahead (broadcast against the batch shape ``x.shape[:-1]``; 0 leaves a track as it is).

    ``x = F x``; ``P = F P F' + Q`` with ``F = I + dt E`` (``E`` adds velocity to position:
    :func:`~icsrl_mav.tracking.model.transition`, here also for dt = 0).
    """
    dt = np.asarray(dt_s, dtype=float)
    f = _EYE4 + dt[..., None, None] * _E_VEL
    coef = noise_terms(dt, q_m2_s3)  # (..., 3)
    q = np.add.reduce(coef[..., None] * _Q_BASIS, axis=-2).reshape(*coef.shape[:-1], 4, 4)  # no BLAS: no threads
    return (f @ x[..., None])[..., 0], f @ p @ f.mT + q


def innovation(x: np.ndarray, p: np.ndarray, z: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Innovation ``y = z - H x`` ``(..., m)`` and its covariance ``S = H P H' + R`` ``(..., m, m)``.

    ``m = z.shape[-1]`` is 2 (position, ``H_POSITION``) or 4 (position and velocity, ``H = I``);
    both H select the first ``m`` state components, so ``H P H'`` is ``P[:m, :m]``.
    """
    m = z.shape[-1]
    return z - x[..., :m], p[..., :m, :m] + r


def mahalanobis2(y: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances ``y' S^-1 y`` ``(...,)`` of innovations ``y`` ``(..., m)``."""
    return np.einsum("...i,...i->...", y, np.linalg.solve(s, y[..., None])[..., 0])


def update(x: np.ndarray, p: np.ndarray, z: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fuse measurements ``z`` ``(..., m)`` with noise ``r`` ``(m, m)`` (or ``(..., m, m)``).

    ``m = 2``: position only (``H_POSITION``); ``m = 4``: position and velocity (``H = I``).
    filterpy's equations: ``K = P H' S^-1``; ``x = x + K y``;
    ``P = (I - K H) P (I - K H)' + K R K'`` (Joseph form).
    """
    h = _H[z.shape[-1]]
    y, s = innovation(x, p, z, r)
    if h is H_POSITION_VELOCITY:  # H = I: P H' = P and K H = K exactly, two products saved
        gain = p @ _inverse(s)
        i_kh = _EYE4 - gain
    else:
        gain = p @ h.T @ _inverse(s)  # (..., 4, m)
        i_kh = _EYE4 - gain @ h
    x_new = x + (gain @ y[..., None])[..., 0]
    p_new = i_kh @ p @ i_kh.mT + gain @ r @ gain.mT
    return x_new, p_new


def initiate(
    pos_m: np.ndarray, vel_m_s: np.ndarray | None, has_velocity: np.ndarray | bool, config: TrackerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """States ``(..., 4)`` and covariances ``(..., 4, 4)`` of tracks born from detections.

    With a velocity (and ``config.use_velocity``): ``x = z``, ``P = R`` (position and velocity
    noise). Position only: velocity unknown, ``x = [z, 0, 0]`` and a broad velocity prior
    (``birth_vel_std_m_s``).
    """
    pos_m = np.asarray(pos_m, dtype=float)
    batch = pos_m.shape[:-1]
    use_vel = np.broadcast_to(np.asarray(has_velocity, dtype=bool), batch) & config.use_velocity
    if vel_m_s is None:
        use_vel = np.zeros(batch, dtype=bool)
        vel_m_s = np.zeros((*batch, 2))
    x = np.zeros((*batch, 4))
    x[..., :2] = pos_m
    x[..., 2:] = np.where(use_vel[..., None], vel_m_s, 0.0)
    vel_var = np.where(use_vel, config.vel_noise_m_s**2, config.birth_vel_std_m_s**2)
    p = np.zeros((*batch, 4, 4))
    p[..., 0, 0] = p[..., 1, 1] = config.pos_noise_m**2
    p[..., 2, 2] = p[..., 3, 3] = vel_var
    return x, p
