"""The constant-velocity Kalman filter of :mod:`~icsrl_mav.tracking.batched` on Python floats, one axis at a time.

The model's two axes never couple: F, Q and R are per axis (R diagonal), and every track is
born with a diagonal covariance, so the 4x4 covariance stays two 2x2 blocks, north and east
(the cross terms are exact zeros in the batched filter too). One axis of one track is then a
position ``p``, a velocity ``v`` and a covariance ``(a, b, c)`` = ``[[a, b], [b, c]]``.

:class:`~icsrl_mav.tracking.BatchTracker` uses these for a single world (live flight: ``N = 1``,
a handful of tracks), where NumPy's cost per call on ``(1, 5, 4, 4)`` arrays was most of a
decision's tracking time. The equations are the batched ones (``x = F x``, ``P = F P F' + Q``;
``K = P H' S^-1``, Joseph-form update), written out per axis; the two agree to rounding
(tests/test_one_world.py).
"""

from __future__ import annotations

Axis = tuple[float, float, float, float, float]
"""One axis of one track: ``(p, v, a, b, c)``, position, velocity and covariance ``[[a, b], [b, c]]``."""


def predict(axis: Axis, dt_s: float, q_m2_s3: float) -> Axis:
    """``dt_s`` ahead: ``p += dt v``; ``P = F P F' + Q`` with the white-noise-acceleration ``Q(dt)``."""
    p, v, a, b, c = axis
    fb = b + dt_s * c  # row 0 of F P, second column
    return (
        p + dt_s * v,
        v,
        a + dt_s * b + dt_s * fb + dt_s**3 * (q_m2_s3 / 3.0),
        fb + dt_s**2 * (q_m2_s3 / 2.0),
        c + dt_s * q_m2_s3,
    )


def update_position_velocity(axis: Axis, z_p: float, z_v: float, r_p: float, r_v: float) -> Axis:
    """Fuse a measured position ``z_p`` and velocity ``z_v`` with variances ``r_p``, ``r_v`` (``H = I``)."""
    p, v, a, b, c = axis
    s00, s11 = a + r_p, c + r_v
    det = s00 * s11 - b * b  # S = P + R > 0: never singular
    i00, i01, i11 = s11 / det, -b / det, s00 / det
    k00, k01 = a * i00 + b * i01, a * i01 + b * i11  # K = P S^-1
    k10, k11 = b * i00 + c * i01, b * i01 + c * i11
    y0, y1 = z_p - p, z_v - v
    m00, m01, m10, m11 = 1.0 - k00, -k01, -k10, 1.0 - k11  # I - K
    ap00, ap01 = m00 * a + m01 * b, m00 * b + m01 * c  # (I - K) P
    ap10, ap11 = m10 * a + m11 * b, m10 * b + m11 * c
    return (
        p + k00 * y0 + k01 * y1,
        v + k10 * y0 + k11 * y1,
        ap00 * m00 + ap01 * m01 + k00 * k00 * r_p + k01 * k01 * r_v,
        ap00 * m10 + ap01 * m11 + k00 * k10 * r_p + k01 * k11 * r_v,
        ap10 * m10 + ap11 * m11 + k10 * k10 * r_p + k11 * k11 * r_v,
    )


def update_position(axis: Axis, z_p: float, r_p: float) -> Axis:
    """Fuse a measured position ``z_p`` with variance ``r_p`` (``H = [1, 0]``)."""
    p, v, a, b, c = axis
    s = a + r_p
    k0, k1 = a / s, b / s
    y = z_p - p
    m00 = 1.0 - k0  # I - K H = [[m00, 0], [-k1, 1]]
    ap00, ap01 = m00 * a, m00 * b
    ap10, ap11 = b - k1 * a, c - k1 * b
    return (
        p + k0 * y,
        v + k1 * y,
        ap00 * m00 + k0 * k0 * r_p,
        ap01 - ap00 * k1 + k0 * k1 * r_p,
        ap11 - ap10 * k1 + k1 * k1 * r_p,
    )
