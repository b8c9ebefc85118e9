"""What the intent LSTM reads and writes: features in a track-centred, heading-aligned frame.

Inputs per sample are two histories over a window of ``L`` decision steps, oldest first:

- ``track`` ``(L, 4)``: the tracker's posterior ``[north_m, east_m, vn_m_s, ve_m_s]`` of one hostile;
- ``own`` ``(L, 4)``: the friendly's ``[north_m, east_m, vn_m_s, ve_m_s]`` at the same times
  (hostiles react to the friendly, so the model sees where it is).

Both are expressed in the *anchor frame*: origin at the track's latest position, x axis along its
latest velocity (y to the right of it, like north-east), so the model is translation- and
rotation-invariant. The network predicts, for each lead ``k dt`` (k = 1..K), a correction to the
filter's constant-velocity extrapolation in that frame; :func:`decode_positions` turns it back
into local-frame positions. A zero output therefore reproduces the Kalman filter's own forecast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icsrl_mav.errors import ConfigError, InputError

FEATURE_NAMES = (
    "track_dx",  # track position minus latest track position, anchor frame, / POS_SCALE_M
    "track_dy",
    "track_vx",  # track velocity, anchor frame, / VEL_SCALE_M_S
    "track_vy",
    "own_ux",  # unit vector from the track (at that step) to the friendly, anchor frame
    "own_uy",
    "own_range",  # distance to the friendly / RANGE_SCALE_M, clipped at RANGE_CLIP
    "own_vx",  # friendly velocity, anchor frame, / OWN_VEL_SCALE_M_S
    "own_vy",
)
POS_SCALE_M = 100.0
VEL_SCALE_M_S = 15.0
RANGE_SCALE_M = 1_500.0
RANGE_CLIP = 3.0
OWN_VEL_SCALE_M_S = 25.0
OUT_SCALE_M = 10.0
"""Network outputs are corrections in units of 10 m."""


@dataclass(frozen=True)
class IntentLayout:
    """Window, horizon and feature order the model was built for (stored in checkpoints)."""

    window_steps: int = 24
    """History length L (decision steps, oldest first; the last is the prediction time t)."""
    horizon_steps: int = 10
    """Number of predicted leads K: positions at t + dt, t + 2 dt, ..., t + K dt."""
    dt_s: float = 1.0
    """Decision step (s); leads are multiples of it."""

    def __post_init__(self) -> None:
        if self.window_steps < 2:
            raise ConfigError(f"IntentLayout: window_steps must be >= 2, got {self.window_steps}")
        if self.horizon_steps < 1:
            raise ConfigError(f"IntentLayout: horizon_steps must be >= 1, got {self.horizon_steps}")
        if self.dt_s <= 0:
            raise ConfigError(f"IntentLayout: dt_s must be positive, got {self.dt_s}")

    @property
    def n_features(self) -> int:
        return len(FEATURE_NAMES)

    @property
    def lead_s(self) -> np.ndarray:
        """Leads ``(K,)`` in seconds: dt, 2 dt, ..., K dt."""
        return self.dt_s * np.arange(1, self.horizon_steps + 1)

    def horizon_index(self, horizon_s: float) -> int:
        """Index into the K leads of ``horizon_s`` (must be a multiple of dt inside the horizon)."""
        k = horizon_s / self.dt_s
        if abs(k - round(k)) > 1e-9 or not 1 <= round(k) <= self.horizon_steps:
            raise ConfigError(
                f"horizon {horizon_s} s is not a multiple of dt={self.dt_s} s "
                f"in [dt, {self.horizon_steps * self.dt_s}] s"
            )
        return round(k) - 1

    def to_dict(self) -> dict[str, object]:
        return {
            "features": list(FEATURE_NAMES),
            "window_steps": self.window_steps,
            "horizon_steps": self.horizon_steps,
            "dt_s": self.dt_s,
            "frame": "anchor: origin latest track position, x along latest track velocity",
            "inputs": "track posterior [north_m, east_m, vn_m_s, ve_m_s]; own [north_m, east_m, vn_m_s, ve_m_s]",
            "output": "correction to constant-velocity extrapolation per lead, anchor frame, x OUT_SCALE_M",
            "scales": {
                "pos_m": POS_SCALE_M,
                "vel_m_s": VEL_SCALE_M_S,
                "range_m": RANGE_SCALE_M,
                "range_clip": RANGE_CLIP,
                "own_vel_m_s": OWN_VEL_SCALE_M_S,
                "out_m": OUT_SCALE_M,
            },
        }


def _anchor_axes(track_last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine and sine ``(B,)`` of each anchor frame's x axis (the latest velocity's direction)."""
    vn, ve = track_last[:, 2], track_last[:, 3]
    speed = np.hypot(vn, ve)
    moving = speed > 1e-6
    inv = 1.0 / np.maximum(speed, 1e-6)
    return np.where(moving, vn * inv, 1.0), np.where(moving, ve * inv, 0.0)


def anchor_rotation(track_last: np.ndarray) -> np.ndarray:
    """Rotation ``(B, 2, 2)`` taking local north-east vectors into each anchor frame.

    The anchor x axis is the direction of the latest velocity ``track_last[:, 2:4]``; a
    (near-)zero velocity gives the north-aligned identity.
    """
    c, s = _anchor_axes(np.asarray(track_last, dtype=float))
    # Rows are the anchor axes expressed in north-east: x = u, y = u rotated +90 deg (to the right).
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1)


def build_features(track: np.ndarray, own: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Features ``(B, L, F)`` float32 and the rotation ``(B, 2, 2)`` used, from histories ``(B, L, 4)``."""
    feats, c, s = anchor_features(track, own)
    return feats, np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1)


def anchor_features(
    track: np.ndarray, own: np.ndarray, time_major: bool = False, out: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`build_features` with the anchor frame as the cosine and sine ``(B,)`` of its x axis.

    Written out per component (no einsum): the intent stage calls it every decision step. With
    ``time_major`` the ``(B, L, F)`` features are a view of a C-contiguous ``(L, B, F)`` array
    (``feats.swapaxes(0, 1)``), what the network reads, so no copy is needed; ``out``, such an
    ``(L, B, F)`` float32 array, is written into instead of a new one (the network's bound buffer).
    """
    track = np.asarray(track, dtype=float)
    own = np.asarray(own, dtype=float)
    if track.ndim != 3 or track.shape[-1] != 4 or own.shape != track.shape:
        raise InputError(f"build_features: need track and own shaped (B, L, 4), got {track.shape} and {own.shape}")
    c, s = _anchor_axes(track[:, -1])
    batch, window = track.shape[:2]
    if out is not None:
        if out.shape != (window, batch, len(FEATURE_NAMES)) or out.dtype != np.float32:
            raise InputError(
                f"anchor_features: out must be float32 {(window, batch, len(FEATURE_NAMES))}, got {out.shape}"
            )
        feats = out.swapaxes(0, 1)
    elif time_major:
        feats = np.empty((window, batch, len(FEATURE_NAMES)), dtype=np.float32).swapaxes(0, 1)
    else:
        feats = np.empty((batch, window, len(FEATURE_NAMES)), dtype=np.float32)

    # The four north-east pairs (track offset, track velocity, unit vector to the friendly, friendly
    # velocity), rotated into the anchor frame all at once: x = (c n + s e) k, y = (c e - s n) k.
    pairs = np.empty((batch, window, 2, 4))  # (..., north/east, pair)
    pairs[..., 0, 0] = track[..., 0] - track[:, -1:, 0]
    pairs[..., 1, 0] = track[..., 1] - track[:, -1:, 1]
    pairs[..., 0, 1] = track[..., 2]
    pairs[..., 1, 1] = track[..., 3]
    to_n, to_e = own[..., 0] - track[..., 0], own[..., 1] - track[..., 1]
    dist = np.hypot(to_n, to_e)
    inv_dist = 1.0 / np.maximum(dist, 1e-6)
    pairs[..., 0, 2] = to_n * inv_dist
    pairs[..., 1, 2] = to_e * inv_dist
    pairs[..., :, 3] = own[..., 2:4]
    north, east = pairs[..., 0, :], pairs[..., 1, :]
    c3, s3 = c[:, None, None], s[:, None, None]
    rotated = np.empty((batch, window, 4, 2))  # (..., pair, x/y)
    rotated[..., 0] = (c3 * north + s3 * east) * _PAIR_SCALES
    rotated[..., 1] = (c3 * east - s3 * north) * _PAIR_SCALES
    feats[..., 0:6] = rotated[..., :3, :].reshape(batch, window, 6)
    feats[..., 6] = np.minimum(dist / RANGE_SCALE_M, RANGE_CLIP)
    feats[..., 7:9] = rotated[..., 3, :]
    return feats, c, s


_PAIR_SCALES = np.array([1.0 / POS_SCALE_M, 1.0 / VEL_SCALE_M_S, 1.0, 1.0 / OWN_VEL_SCALE_M_S])
"""Scales of the four rotated pairs (features 0-1, 2-3, 4-5, 7-8)."""


def cv_positions(track_last: np.ndarray, lead_s: np.ndarray) -> np.ndarray:
    """Constant-velocity positions ``(B, K, 2)`` from the latest track states ``(B, 4)``."""
    return track_last[:, None, :2] + lead_s[None, :, None] * track_last[:, None, 2:4]


def decode_positions(out: np.ndarray, track_last: np.ndarray, rot: np.ndarray, lead_s: np.ndarray) -> np.ndarray:
    """Local-frame positions ``(B, K, 2)`` from network outputs ``(B, K, 2)`` (anchor frame, /OUT_SCALE_M)."""
    return decode_anchor(out, track_last, rot[:, 0, 0], rot[:, 0, 1], lead_s)


def decode_anchor(
    out: np.ndarray, track_last: np.ndarray, c: np.ndarray, s: np.ndarray, lead_s: np.ndarray
) -> np.ndarray:
    """:func:`decode_positions` with the anchor frame as the cosine and sine ``(B,)`` of its x axis."""
    out = np.asarray(out, dtype=float) * OUT_SCALE_M
    ox, oy = out[..., 0], out[..., 1]
    c, s = c[:, None], s[:, None]
    positions = cv_positions(track_last, lead_s)
    # Anchor -> north-east: out_x along the x axis (c, s) plus out_y along the y axis (-s, c).
    positions[..., 0] += c * ox - s * oy
    positions[..., 1] += s * ox + c * oy
    return positions


def encode_targets(future: np.ndarray, track_last: np.ndarray, rot: np.ndarray, lead_s: np.ndarray) -> np.ndarray:
    """Training targets ``(B, K, 2)`` float32: the inverse of :func:`decode_positions` for true positions."""
    residual = np.asarray(future, dtype=float) - cv_positions(track_last, lead_s)
    return (np.einsum("bij,bkj->bki", rot, residual) / OUT_SCALE_M).astype(np.float32)
