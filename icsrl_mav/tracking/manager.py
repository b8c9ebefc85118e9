"""Track manager: one filterpy ``KalmanFilter`` per hostile, driven by timestamped scans.

Roles, in the order :meth:`TrackManager.step` applies them to one scan at ``t_s``:

1. *validate*: the scan time must be finite and later than the previous scan (dt is always
   ``t_s - previous t_s``, never assumed); each detection must be finite. Bad input becomes a
   :class:`Rejection` record (or a :class:`~icsrl_mav.errors.TrackingError` with ``strict=True``);
   nothing crashes and no state changes for a rejected scan.
2. *predict* every live track to ``t_s`` with the NCV model.
3. *associate*: a detection with an id (an ADS-B ICAO address) goes to the track of that id;
   one without an id goes to the nearest unassigned track inside a chi-square gate on the
   Mahalanobis distance of its innovation (greedy, smallest distance first).
4. *update* matched tracks (position, or position and velocity when the detection has both);
   *initiate* a track from every unmatched detection.
5. *coast* tracks that got no detection; *delete* those unseen for longer than the timeout.

Callers receive :class:`TrackSnapshot` values: frozen copies that later scans never change.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from icsrl_mav.errors import ConfigError, TrackingError
from icsrl_mav.tracking.model import H_POSITION, H_POSITION_VELOCITY, process_noise, transition


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters. Defaults match the scenario's sensor (10 m, 0.5 m/s noise)."""

    q_m2_s3: float = 5.0
    """Spectral density of the white-noise acceleration (m^2/s^3, per axis). Chosen by a sweep
    that minimises the constant-velocity 5 s prediction error on training rollouts (docs/intent.md)."""
    pos_noise_m: float = 10.0
    """Standard deviation of each measured position coordinate (m)."""
    vel_noise_m_s: float = 0.5
    """Standard deviation of each measured velocity coordinate (m/s), when velocity is reported."""
    use_velocity: bool = True
    """Fuse reported velocities (ADS-B gives them); False: position-only updates."""
    birth_vel_std_m_s: float = 20.0
    """Velocity standard deviation of a track started from a position-only detection (m/s)."""
    gate_probability: float = 0.997
    """Chi-square gate for association without an id (probability mass inside the gate)."""
    coast_timeout_s: float = 10.0
    """A track unseen for longer than this is deleted (s)."""

    def __post_init__(self) -> None:
        checks = [
            (self.q_m2_s3 >= 0, f"q_m2_s3 must be >= 0, got {self.q_m2_s3}"),
            (self.pos_noise_m > 0, f"pos_noise_m must be > 0, got {self.pos_noise_m}"),
            (self.vel_noise_m_s > 0, f"vel_noise_m_s must be > 0, got {self.vel_noise_m_s}"),
            (self.birth_vel_std_m_s > 0, f"birth_vel_std_m_s must be > 0, got {self.birth_vel_std_m_s}"),
            (0 < self.gate_probability < 1, f"gate_probability must be in (0, 1), got {self.gate_probability}"),
            (self.coast_timeout_s > 0, f"coast_timeout_s must be > 0, got {self.coast_timeout_s}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"TrackerConfig: {message}")


@dataclass(frozen=True)
class Detection:
    """One measurement of one hostile in the local frame (metres, m/s).

    ``track_id`` is the sender's identity (ADS-B ICAO address) when known. Velocity is
    optional: both components or neither.
    """

    north_m: float
    east_m: float
    vn_m_s: float | None = None
    ve_m_s: float | None = None
    track_id: str | None = None

    @property
    def has_velocity(self) -> bool:
        return self.vn_m_s is not None and self.ve_m_s is not None


@dataclass(frozen=True, eq=False)
class TrackSnapshot:
    """A track's estimate at ``t_s``: a copy; its arrays are read-only.

    ``state`` is ``[north_m, east_m, vn_m_s, ve_m_s]``, ``covariance`` its 4x4 covariance.
    ``coasting`` is true when the latest scan had no detection for it.
    """

    track_id: str
    t_s: float
    state: np.ndarray
    covariance: np.ndarray
    born_s: float
    last_update_s: float
    updates: int
    misses: int
    coasting: bool

    @property
    def position_m(self) -> np.ndarray:
        return self.state[:2]

    @property
    def velocity_m_s(self) -> np.ndarray:
        return self.state[2:]


@dataclass(frozen=True)
class Rejection:
    """Input the tracker refused, and why. ``index`` is the detection's position in the scan
    (``None`` when the whole scan was refused)."""

    t_s: float
    reason: str
    index: int | None = None
    track_id: str | None = None


@dataclass(frozen=True)
class ScanResult:
    """What one scan did: the live tracks after it (sorted by id) and the bookkeeping."""

    t_s: float
    tracks: tuple[TrackSnapshot, ...]
    rejections: tuple[Rejection, ...] = ()
    born: tuple[str, ...] = ()
    deleted: tuple[str, ...] = ()

    @property
    def accepted(self) -> bool:
        """False when the whole scan was refused (then ``tracks`` is the state before it)."""
        return not any(r.index is None for r in self.rejections)

    def by_id(self) -> dict[str, TrackSnapshot]:
        return {t.track_id: t for t in self.tracks}


class _Track:
    """Mutable per-track state owned by the manager (never handed out)."""

    __slots__ = ("born_s", "kf", "last_update_s", "misses", "track_id", "updates")

    def __init__(self, track_id: str, kf: KalmanFilter, t_s: float) -> None:
        self.track_id = track_id
        self.kf = kf
        self.born_s = t_s
        self.last_update_s = t_s
        self.updates = 1
        self.misses = 0

    def snapshot(self, t_s: float) -> TrackSnapshot:
        state = self.kf.x[:, 0].copy()
        cov = self.kf.P.copy()
        state.flags.writeable = False
        cov.flags.writeable = False
        return TrackSnapshot(
            track_id=self.track_id,
            t_s=t_s,
            state=state,
            covariance=cov,
            born_s=self.born_s,
            last_update_s=self.last_update_s,
            updates=self.updates,
            misses=self.misses,
            coasting=self.last_update_s < t_s,
        )


class TrackManager:
    """Initiate, associate, update, coast and delete NCV tracks from timestamped scans."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        c = self.config
        self._tracks: dict[str, _Track] = {}
        self._t_s: float | None = None
        self._next_anon = 1
        self._r_pos = np.eye(2) * c.pos_noise_m**2
        self._r_pos_vel = np.diag([c.pos_noise_m**2] * 2 + [c.vel_noise_m_s**2] * 2)
        self._gate = {2: float(chi2.ppf(c.gate_probability, 2)), 4: float(chi2.ppf(c.gate_probability, 4))}

    @property
    def t_s(self) -> float | None:
        """Time of the last accepted scan (None before the first)."""
        return self._t_s

    def tracks(self) -> tuple[TrackSnapshot, ...]:
        """Snapshots of the live tracks at the last scan time, sorted by id."""
        if self._t_s is None:
            return ()
        return tuple(self._tracks[k].snapshot(self._t_s) for k in sorted(self._tracks))

    # ------------------------------------------------------------------------------------
    def step(self, t_s: float, detections: Sequence[Detection], *, strict: bool = False) -> ScanResult:
        """Process one scan of ``detections`` taken at ``t_s`` (seconds, vehicle time).

        With ``strict=True`` the first rejection raises :class:`TrackingError` instead of
        being returned (a refused scan still changes nothing).
        """
        scan_problem = self._check_time(t_s)
        if scan_problem is not None:
            rejection = Rejection(t_s=float(t_s), reason=scan_problem)
            if strict:
                raise TrackingError(scan_problem)
            return ScanResult(t_s=float(t_s), tracks=self.tracks(), rejections=(rejection,))

        rejections: list[Rejection] = []
        valid: list[tuple[int, Detection]] = []
        seen_ids: set[str] = set()
        for i, det in enumerate(detections):
            reason = self._check_detection(det, seen_ids)
            if reason is not None:
                if strict:
                    raise TrackingError(f"detection {i} at t={t_s} s: {reason}")
                track_id = getattr(det, "track_id", None)
                rejections.append(Rejection(t_s=float(t_s), reason=reason, index=i, track_id=track_id))
                continue
            if det.track_id is not None:
                seen_ids.add(det.track_id)
            valid.append((i, det))

        t_s = float(t_s)
        if self._t_s is not None:  # dt from the timestamps, never assumed
            self._predict_all(t_s - self._t_s)
        self._t_s = t_s

        updated: set[str] = set()
        born: list[str] = []
        untagged: list[Detection] = []
        for _, det in valid:
            if det.track_id is None:
                untagged.append(det)
            elif det.track_id in self._tracks:
                self._update(self._tracks[det.track_id], det, t_s)
                updated.add(det.track_id)
            else:
                self._tracks[det.track_id] = self._initiate(det.track_id, det, t_s)
                updated.add(det.track_id)
                born.append(det.track_id)
        for det, track_id in self._associate(untagged, exclude=updated):
            if track_id is None:
                track_id = self._new_anonymous_id()
                self._tracks[track_id] = self._initiate(track_id, det, t_s)
                born.append(track_id)
            else:
                self._update(self._tracks[track_id], det, t_s)
            updated.add(track_id)

        deleted: list[str] = []
        for track_id in sorted(self._tracks):
            track = self._tracks[track_id]
            if track_id in updated:
                continue
            track.misses += 1
            if t_s - track.last_update_s > self.config.coast_timeout_s:
                del self._tracks[track_id]
                deleted.append(track_id)
        return ScanResult(
            t_s=t_s, tracks=self.tracks(), rejections=tuple(rejections), born=tuple(born), deleted=tuple(deleted)
        )

    def predict(self, t_s: float) -> tuple[TrackSnapshot, ...]:
        """Snapshots of every live track predicted to ``t_s`` (>= last scan) without changing the tracker."""
        if self._t_s is None:
            return ()
        if not (math.isfinite(t_s) and t_s >= self._t_s):
            raise TrackingError(f"predict: t_s={t_s} is before the last scan at {self._t_s} s or not finite")
        out = []
        for track_id in sorted(self._tracks):
            track = self._tracks[track_id]
            snap = track.snapshot(self._t_s)
            if t_s > self._t_s:
                f = transition(t_s - self._t_s)
                state = f @ snap.state
                cov = f @ snap.covariance @ f.T + process_noise(t_s - self._t_s, self.config.q_m2_s3)
                state.flags.writeable = False
                cov.flags.writeable = False
                snap = TrackSnapshot(**{**snap.__dict__, "t_s": float(t_s), "state": state, "covariance": cov})
            out.append(snap)
        return tuple(out)

    # ------------------------------------------------------------------------------------
    def _check_time(self, t_s: float) -> str | None:
        if isinstance(t_s, bool) or not isinstance(t_s, numbers.Real) or not math.isfinite(t_s):
            return f"scan time {t_s!r} is not a finite number"
        if self._t_s is not None and t_s == self._t_s:
            return f"duplicate scan time t={t_s} s (last scan at {self._t_s} s)"
        if self._t_s is not None and t_s < self._t_s:
            return f"out-of-order scan: t={t_s} s is before the last scan at {self._t_s} s"
        return None

    @staticmethod
    def _check_detection(det: Detection, seen_ids: set[str]) -> str | None:
        if not isinstance(det, Detection):
            return f"not a Detection: {type(det).__name__}"
        values = [det.north_m, det.east_m]
        if (det.vn_m_s is None) != (det.ve_m_s is None):
            return "velocity must have both components or neither"
        if det.has_velocity:
            values += [det.vn_m_s, det.ve_m_s]
        try:
            finite = all(math.isfinite(float(v)) for v in values)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return f"measurement is not numeric: {values!r}"
        if not finite:
            return f"non-finite measurement {values!r}"
        if det.track_id is not None and det.track_id in seen_ids:
            return f"duplicate detection of id {det.track_id!r} in one scan"
        return None

    def _measurement(self, det: Detection) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z column, H, R) for a detection: position+velocity when reported and used."""
        if self.config.use_velocity and det.has_velocity:
            z = np.array([[det.north_m], [det.east_m], [det.vn_m_s], [det.ve_m_s]], dtype=float)
            return z, H_POSITION_VELOCITY, self._r_pos_vel
        return np.array([[det.north_m], [det.east_m]], dtype=float), H_POSITION, self._r_pos

    def _initiate(self, track_id: str, det: Detection, t_s: float) -> _Track:
        c = self.config
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.H = H_POSITION.copy()
        kf.R = self._r_pos.copy()
        if c.use_velocity and det.has_velocity:
            kf.x = np.array([[det.north_m], [det.east_m], [det.vn_m_s], [det.ve_m_s]], dtype=float)
            kf.P = self._r_pos_vel.copy()
        else:
            # Position-only birth: velocity unknown, a broad prior around zero.
            kf.x = np.array([[det.north_m], [det.east_m], [0.0], [0.0]], dtype=float)
            kf.P = np.diag([c.pos_noise_m**2] * 2 + [c.birth_vel_std_m_s**2] * 2)
        return _Track(track_id, kf, t_s)

    def _predict_all(self, dt_s: float) -> None:
        f = transition(dt_s)
        q = process_noise(dt_s, self.config.q_m2_s3)
        for track in self._tracks.values():
            track.kf.predict(F=f, Q=q)  # x = F x ; P = F P F' + Q

    def _update(self, track: _Track, det: Detection, t_s: float) -> None:
        z, h, r = self._measurement(det)
        track.kf.update(z, R=r, H=h)  # y = z - Hx ; K = P H' (H P H' + R)^-1 ; x += K y ; Joseph-form P
        track.last_update_s = t_s
        track.updates += 1
        track.misses = 0

    def _associate(self, dets: list[Detection], exclude: set[str]) -> list[tuple[Detection, str | None]]:
        """Greedy gated nearest neighbour on the innovation's Mahalanobis distance."""
        candidates = [k for k in sorted(self._tracks) if k not in exclude]
        pairs: list[tuple[float, int, str]] = []
        for i, det in enumerate(dets):
            z, h, r = self._measurement(det)
            for track_id in candidates:
                kf = self._tracks[track_id].kf
                y = z - h @ kf.x
                s = h @ kf.P @ h.T + r
                d2 = float((y.T @ np.linalg.solve(s, y))[0, 0])
                if d2 <= self._gate[z.shape[0]]:
                    pairs.append((d2, i, track_id))
        pairs.sort()
        assigned: dict[int, str] = {}
        used: set[str] = set()
        for _, i, track_id in pairs:
            if i in assigned or track_id in used:
                continue
            assigned[i] = track_id
            used.add(track_id)
        return [(det, assigned.get(i)) for i, det in enumerate(dets)]

    def _new_anonymous_id(self) -> str:
        track_id = f"#{self._next_anon:04d}"
        self._next_anon += 1
        return track_id
