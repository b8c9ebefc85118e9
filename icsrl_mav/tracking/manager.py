"""Track manager: Kalman tracks with ids, driven by timestamped scans; the maths runs batched.

Roles, in the order :meth:`TrackManager.step` applies them to one scan at ``t_s``:

1. *validate* (before anything changes): the scan time ``t_s`` must be a finite number, later
   than the previous scan (dt is always ``t_s - previous t_s``, never assumed) and at most
   ``max_scan_gap_s`` after it; ``detections`` must be an iterable (a list, a tuple, ...); each
   detection must be a :class:`Detection` with a string id or none (not starting with ``#``:
   those are the automatic ids of untagged tracks, so a tagged detection can never take one
   over), finite, inside the envelope (``max_abs_position_m``, ``max_speed_m_s``), and the scan
   at most ``max_detections_per_scan`` long (an iterator is read no further than that). A
   refused scan becomes one :class:`Rejection` with ``index=None`` naming the argument and
   changes nothing (its ``t_s`` is NaN when ``t_s`` was not a number); a refused detection
   becomes a :class:`Rejection` with its index and the rest of the scan is applied (with
   ``strict=True`` the first rejection raises :class:`~icsrl_mav.errors.TrackingError` instead,
   before any state changes).
2. *delete* tracks unseen for longer than ``coast_timeout_s``: no track is ever predicted further.
3. *predict* every live track to ``t_s`` with the NCV model.
4. *associate*: a detection with an id (an ADS-B ICAO address) goes to the track of that id;
   one without an id goes to the nearest unassigned track inside a chi-square gate on the
   Mahalanobis distance of its innovation (greedy, smallest distance first; all pairs at once,
   with a k-d tree pre-gate on position for large scans). The work is bounded: at most
   :data:`MAX_GATE_PAIRS` candidate detection-track pairs are scored per scan (counted on the
   k-d trees before any pair is built); in a crowd that would make more (thousands of detections
   at one point, inside thousands of gates), the untagged detections are taken in scan order
   while their candidates fit and the rest are refused, with a reason naming the cap. With the
   default caps (1,000 detections, 1,000 tracks) a scan never reaches it.
5. *update* matched tracks (position, or position and velocity when the detection has both);
   *initiate* a track from every unmatched detection, while fewer than ``max_tracks`` live.
6. *coast* tracks that got no detection.

The filter state of all tracks lives in ``(K, 4)`` / ``(K, 4, 4)`` arrays (one world, ``K``
slots that grow as tracks are born) and every equation runs in :mod:`icsrl_mav.tracking.batched`.
Callers receive :class:`TrackSnapshot` values: frozen copies that later scans never change.
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from icsrl_mav.errors import TrackingError
from icsrl_mav.tracking import batched
from icsrl_mav.tracking.config import TrackerConfig
from icsrl_mav.tracking.model import MAX_DT_S

__all__ = ["Detection", "Rejection", "ScanResult", "TrackManager", "TrackSnapshot", "TrackerConfig"]

DENSE_GATE_PAIRS = 4096
"""Scans with at most this many detection-track pairs gate every pair; larger ones first keep
the pairs a k-d tree finds within each track's gate radius."""
PAIR_CHUNK = 65_536
"""Gated pairs are scored in chunks of this many (bounds memory)."""
MAX_GATE_PAIRS = 1_000_000
"""Most candidate (detection, track) pairs one scan's association scores: the default caps'
worst case (1,000 untagged detections each inside the gates of 1,000 tracks). Bounds a scan's
association to ~100 MB and well under a second whatever the caps; untagged detections past it
are refused (module docstring, step 4)."""
ANONYMOUS_PREFIX = "#"
"""Automatic ids of untagged tracks are ``#0001``, ``#0002``, ...; a detection's own id may not
start with it (it would take over the automatic track of that id without any gating)."""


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


@dataclass(frozen=True, slots=True)
class Rejection:
    """Input the tracker refused, and why. ``index`` is the detection's position in the scan
    (``None`` when the whole scan was refused)."""

    t_s: float
    reason: str
    index: int | None = None
    track_id: str | None = None


@dataclass(frozen=True)
class ScanResult:
    """What one scan did: the live tracks after it (sorted by id) and the bookkeeping.

    A track deleted for a timeout and started again by a detection of the same id in this scan
    is listed in both ``deleted`` and ``born``.
    """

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


@dataclass
class _Accepted:
    """The detections of a scan that passed validation, as arrays (scan order)."""

    index: list[int]
    ids: list[str | None]
    pos: np.ndarray  # (M, 2)
    vel: np.ndarray  # (M, 2), zero without velocity
    has_vel: np.ndarray  # (M,) bool


class TrackManager:
    """Initiate, associate, update, coast and delete NCV tracks from timestamped scans."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        c = self.config
        self._r_pos = c.r_position
        self._r_pos_vel = c.r_position_velocity
        self._gate = {2: float(chi2.ppf(c.gate_probability, 2)), 4: float(chi2.ppf(c.gate_probability, 4))}
        self.reset()

    def reset(self) -> None:
        """Forget every track and the scan time (e.g. after the vehicle clock restarted)."""
        self._t_s: float | None = None
        self._next_anon = 1
        self._ids: list[str] = []  # slot -> id
        self._x = np.zeros((0, 4))
        self._p = np.zeros((0, 4, 4))
        self._born_s = np.zeros(0)
        self._last_s = np.zeros(0)
        self._updates = np.zeros(0, dtype=np.int64)
        self._misses = np.zeros(0, dtype=np.int64)

    @property
    def t_s(self) -> float | None:
        """Time of the last accepted scan (None before the first)."""
        return self._t_s

    def tracks(self) -> tuple[TrackSnapshot, ...]:
        """Snapshots of the live tracks at the last scan time, sorted by id."""
        if self._t_s is None:
            return ()
        return self._snapshots(self._t_s, self._x, self._p)

    # ------------------------------------------------------------------------------------
    def step(self, t_s: float, detections: Sequence[Detection], *, strict: bool = False) -> ScanResult:
        """Process one scan of ``detections`` taken at ``t_s`` (seconds, vehicle time).

        With ``strict=True`` the first rejection raises :class:`TrackingError` instead of
        being returned (a refused scan or detection then changes nothing).
        """
        scan_problem = self._check_time(t_s)
        if scan_problem is None and (isinstance(detections, str | bytes) or not isinstance(detections, Iterable)):
            scan_problem = (
                f"detections must be an iterable of Detection (a list or tuple), got {type(detections).__name__}"
            )
        if scan_problem is not None:
            if strict:
                raise TrackingError(scan_problem)
            when = float(t_s) if _is_number(t_s) else math.nan
            return ScanResult(t_s=when, tracks=self.tracks(), rejections=(Rejection(when, scan_problem),))
        t_s = float(t_s)
        accepted, rejections, over_cap = self._validate(t_s, detections, strict)
        c = self.config

        # Delete tracks past the timeout, then predict the rest (new arrays; committed below).
        stale = (t_s - self._last_s) > c.coast_timeout_s
        keep = np.flatnonzero(~stale)
        deleted = sorted(self._ids[j] for j in np.flatnonzero(stale))
        ids = [self._ids[j] for j in keep]
        x, p = self._x[keep], self._p[keep]
        if self._t_s is not None and keep.size:
            x, p = batched.predict(x, p, t_s - self._t_s, c.q_m2_s3)

        # Associate: tagged detections by id, untagged by gated nearest neighbour.
        slot_of = {track_id: j for j, track_id in enumerate(ids)}
        target = np.full(len(accepted.ids), -1)  # surviving track index per accepted detection
        tagged_births: list[int] = []
        untagged: list[int] = []
        for a, track_id in enumerate(accepted.ids):
            if track_id is None:
                untagged.append(a)
            elif track_id in slot_of:
                target[a] = slot_of[track_id]
            else:
                tagged_births.append(a)
        if untagged:
            free = np.ones(len(ids), dtype=bool)
            free[target[target >= 0]] = False
            rows = np.array(untagged)
            free_slots = np.flatnonzero(free)
            fits = self._within_pair_budget(accepted.pos[rows], x[free_slots], p[free_slots])
            if not fits.all():
                reason = (
                    f"crowded scan: its untagged detections have more than MAX_GATE_PAIRS={MAX_GATE_PAIRS:,} candidate "
                    f"detection-track pairs; detections past the first {int(fits.sum())} untagged are refused"
                )
                if strict:
                    raise TrackingError(f"scan at t={t_s} s: {reason}")
                for a in rows[~fits].tolist():
                    rejections.append(Rejection(t_s, reason, accepted.index[a], None))
                target[rows[~fits]] = _REFUSED
                untagged = rows[fits].tolist()
                rows = rows[fits]
            target[rows] = self._associate(accepted, rows, x, p, ids, free_slots)
        births = tagged_births + [a for a in untagged if target[a] == -1]
        room = max(c.max_tracks - len(ids), 0)
        for a in births[room:]:
            reason = f"track limit reached: {len(ids)} live tracks, max_tracks={c.max_tracks}"
            if strict:
                raise TrackingError(f"detection {accepted.index[a]} at t={t_s} s: {reason}")
            rejections.append(Rejection(t_s, reason, accepted.index[a], accepted.ids[a]))
        births = births[:room]

        # Commit: updates, births, bookkeeping.
        matched = np.flatnonzero(target >= 0)  # not the refused (_REFUSED) nor the unmatched (-1)
        use_vel = accepted.has_vel & c.use_velocity
        for group in (matched[use_vel[matched]], matched[~use_vel[matched]]):
            if group.size:
                j = target[group]
                z = (
                    np.concatenate([accepted.pos[group], accepted.vel[group]], 1)
                    if use_vel[group[0]]
                    else accepted.pos[group]
                )
                x[j], p[j] = batched.update(x[j], p[j], z, self._r_pos_vel if z.shape[1] == 4 else self._r_pos)
        updated = np.zeros(len(ids), dtype=bool)
        updated[target[matched]] = True
        self._updates = self._updates[keep] + updated
        self._misses = np.where(updated, 0, self._misses[keep] + 1)
        self._last_s = np.where(updated, t_s, self._last_s[keep])
        self._born_s = self._born_s[keep]
        born_ids: list[str] = []
        if births:
            b = np.array(births)
            bx, bp = batched.initiate(accepted.pos[b], accepted.vel[b], accepted.has_vel[b], c)
            x, p = np.concatenate([x, bx]), np.concatenate([p, bp])
            for a in births:
                track_id = accepted.ids[a]
                born_ids.append(track_id if track_id is not None else self._new_anonymous_id())
            ids += born_ids
            m = len(births)
            self._updates = np.concatenate([self._updates, np.ones(m, dtype=np.int64)])
            self._misses = np.concatenate([self._misses, np.zeros(m, dtype=np.int64)])
            self._last_s = np.concatenate([self._last_s, np.full(m, t_s)])
            self._born_s = np.concatenate([self._born_s, np.full(m, t_s)])
        self._ids, self._x, self._p, self._t_s = ids, x, p, t_s
        rejections.sort(key=lambda r: -1 if r.index is None else r.index)
        rejections += over_cap  # indices >= cap: after every other rejection, in order already
        return ScanResult(
            t_s=t_s, tracks=self.tracks(), rejections=tuple(rejections), born=tuple(born_ids), deleted=tuple(deleted)
        )

    def predict(self, t_s: float) -> tuple[TrackSnapshot, ...]:
        """Snapshots of every live track predicted to ``t_s`` (>= last scan) without changing the tracker."""
        if self._t_s is None:
            return ()
        if not (isinstance(t_s, numbers.Real) and math.isfinite(t_s) and t_s >= self._t_s):
            raise TrackingError(f"predict: t_s={t_s} is before the last scan at {self._t_s} s or not finite")
        dt = float(t_s) - self._t_s
        if dt > MAX_DT_S:
            raise TrackingError(f"predict: implausible time step dt={dt:g} s (> {MAX_DT_S:g} s)")
        x, p = batched.predict(self._x, self._p, dt, self.config.q_m2_s3) if dt > 0 else (self._x, self._p)
        return self._snapshots(float(t_s), x, p)

    # ------------------------------------------------------------------------------------
    def _snapshots(self, t_s: float, x: np.ndarray, p: np.ndarray) -> tuple[TrackSnapshot, ...]:
        x, p = x.copy(), p.copy()
        x.flags.writeable = False
        p.flags.writeable = False
        last, born = self._last_s.tolist(), self._born_s.tolist()
        updates, misses = self._updates.tolist(), self._misses.tolist()
        order = sorted(range(len(self._ids)), key=self._ids.__getitem__)
        return tuple(
            TrackSnapshot(
                track_id=self._ids[j],
                t_s=t_s,
                state=x[j],
                covariance=p[j],
                born_s=born[j],
                last_update_s=last[j],
                updates=updates[j],
                misses=misses[j],
                coasting=last[j] < t_s,
            )
            for j in order
        )

    def _check_time(self, t_s: float) -> str | None:
        if not _is_number(t_s) or not math.isfinite(t_s):
            return f"scan time t_s={_short(t_s)} is not a finite number"
        if self._t_s is None:
            return None
        if t_s == self._t_s:
            return f"duplicate scan time t={t_s} s (last scan at {self._t_s} s)"
        if t_s < self._t_s:
            return f"out-of-order scan: t={t_s} s is before the last scan at {self._t_s} s"
        if t_s - self._t_s > self.config.max_scan_gap_s:
            return (
                f"implausible time step: t={t_s:g} s is {t_s - self._t_s:g} s after the last scan at {self._t_s} s "
                f"(max_scan_gap_s={self.config.max_scan_gap_s:g}); reset() the tracker if the clock restarted"
            )
        return None

    def _validate(
        self, t_s: float, detections: Sequence[Detection], strict: bool
    ) -> tuple[_Accepted, list[Rejection], list[Rejection]]:
        """Check every detection before anything is applied: (accepted, rejections, the excess over
        the cap, refused unread)."""
        cap = self.config.max_detections_per_scan
        unread = False
        if not isinstance(detections, Sequence):  # an iterator (maybe endless): read no more than the cap and one
            detections = list(itertools.islice(detections, cap + 1))
            unread = len(detections) > cap
        n_total = len(detections)
        rejections: list[Rejection] = []
        over_cap: list[Rejection] = []
        accepted = _Accepted([], [], np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=bool))
        rows: list[tuple[float, float, float, float, bool]] = []
        seen_ids: set[str] = set()
        for i, det in enumerate(detections[:cap]):
            reason = self._check_detection(det, seen_ids)
            if reason is not None:
                if strict:
                    raise TrackingError(f"detection {i} at t={t_s} s: {reason}")
                track_id = getattr(det, "track_id", None)
                rejections.append(Rejection(t_s, reason, i, track_id if isinstance(track_id, str) else None))
                continue
            if det.track_id is not None:
                seen_ids.add(det.track_id)
            has_vel = det.has_velocity
            vn, ve = (float(det.vn_m_s), float(det.ve_m_s)) if has_vel else (0.0, 0.0)  # type: ignore[arg-type]
            rows.append((float(det.north_m), float(det.east_m), vn, ve, has_vel))
            accepted.index.append(i)
            accepted.ids.append(det.track_id)
        if n_total > cap:
            count = f"more than {cap} detections (the rest unread)" if unread else f"{n_total} detections"
            reason = f"scan has {count}; max_detections_per_scan={cap}"
            if strict:
                raise TrackingError(f"scan at t={t_s} s: {reason}")
            over_cap = [Rejection(t_s, reason, i) for i in range(cap, n_total)]
        if rows:
            table = np.array(rows, dtype=float)
            accepted.pos, accepted.vel, accepted.has_vel = table[:, :2], table[:, 2:4], table[:, 4] > 0
        return accepted, rejections, over_cap

    def _check_detection(self, det: Detection, seen_ids: set[str]) -> str | None:
        if not isinstance(det, Detection):
            return f"not a Detection: {type(det).__name__}"
        if det.track_id is not None and not isinstance(det.track_id, str):
            return f"track_id must be a string or None, got {type(det.track_id).__name__} {_short(det.track_id)}"
        if det.track_id is not None and det.track_id.startswith(ANONYMOUS_PREFIX):
            return (
                f"track_id {_short(det.track_id)} starts with {ANONYMOUS_PREFIX!r}, the prefix of the automatic ids "
                "of untagged tracks"
            )
        values = [det.north_m, det.east_m]
        if (det.vn_m_s is None) != (det.ve_m_s is None):
            return "velocity must have both components or neither"
        if det.has_velocity:
            values += [det.vn_m_s, det.ve_m_s]
        try:
            floats = [float(v) for v in values]  # type: ignore[arg-type]
        except (TypeError, ValueError, OverflowError):
            return f"measurement is not numeric: {_short(values)}"
        if not all(math.isfinite(v) for v in floats):
            return f"non-finite measurement {values!r}"
        c = self.config
        if abs(floats[0]) > c.max_abs_position_m or abs(floats[1]) > c.max_abs_position_m:
            return f"position {floats[:2]} m outside +-max_abs_position_m={c.max_abs_position_m:g}"
        if det.has_velocity and math.hypot(floats[2], floats[3]) > c.max_speed_m_s:
            return f"speed {math.hypot(floats[2], floats[3]):g} m/s above max_speed_m_s={c.max_speed_m_s:g}"
        if det.track_id is not None and det.track_id in seen_ids:
            return f"duplicate detection of id {det.track_id!r} in one scan"
        return None

    def _associate(
        self, accepted: _Accepted, rows: np.ndarray, x: np.ndarray, p: np.ndarray, ids: list[str], free: np.ndarray
    ) -> np.ndarray:
        """Greedy gated nearest neighbour: the track index (or -1) of each untagged detection ``rows``.

        Every detection-track pair inside the gate is scored by the innovation's squared
        Mahalanobis distance and pairs are taken smallest first (ties: detection order, then id).
        """
        out = np.full(rows.size, -1)
        if free.size == 0:
            return out
        use_vel = accepted.has_vel[rows] & self.config.use_velocity
        det, trk = self._candidate_pairs(accepted.pos[rows], x[free], p[free])
        if det.size == 0:
            return out
        # Innovation covariances per free track, both measurement kinds, inverted once.
        s_inv = {2: np.linalg.inv(p[free][:, :2, :2] + self._r_pos), 4: np.linalg.inv(p[free] + self._r_pos_vel)}
        z_all = np.concatenate([accepted.pos[rows], accepted.vel[rows]], 1)
        d2 = np.empty(det.size)
        keep = np.zeros(det.size, dtype=bool)
        for start in range(0, det.size, PAIR_CHUNK):
            sl = slice(start, start + PAIR_CHUNK)
            di, ti = det[sl], trk[sl]
            four = use_vel[di]
            for m, sel in ((4, four), (2, ~four)):
                if sel.any():
                    y = z_all[di[sel], :m] - x[free[ti[sel]], :m]
                    d = np.einsum("bi,bij,bj->b", y, s_inv[m][ti[sel]], y)
                    idx = np.flatnonzero(sel) + start
                    d2[idx] = d
                    keep[idx] = d <= self._gate[m]
        det, trk, d2 = det[keep], trk[keep], d2[keep]
        rank = np.empty(free.size, dtype=np.int64)
        rank[sorted(range(free.size), key=lambda j: ids[free[j]])] = np.arange(free.size)
        order = np.lexsort((rank[trk], det, d2))
        for i, j in _greedy(det[order], trk[order]):
            out[i] = free[j]
        return out

    def _gate_radius(self, p: np.ndarray) -> np.ndarray:
        """Per track, a distance from its predicted position beyond which no detection is in its gate.

        d2 = y' S^-1 y >= |y_pos|^2 / lambda_max(S) >= |y_pos|^2 / trace(S): a detection farther
        than sqrt(gate * trace(S)) from a track's predicted position cannot be inside its gate."""
        trace = np.trace(p, axis1=1, axis2=2) + np.trace(self._r_pos_vel)
        return np.sqrt(max(self._gate.values()) * trace)

    def _within_pair_budget(self, det_pos: np.ndarray, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Which untagged detections (a prefix, in scan order) the association takes: those whose
        candidate pairs (:meth:`_candidate_pairs`' upper bound, tracks within the largest gate
        radius) add up to at most :data:`MAX_GATE_PAIRS`. Counted on k-d trees (O(detections)
        memory), no pair is built."""
        n_det, n_trk = det_pos.shape[0], x.shape[0]
        fits = np.ones(n_det, dtype=bool)
        if n_det * n_trk <= MAX_GATE_PAIRS or n_trk == 0:
            return fits
        radius = float(self._gate_radius(p).max())
        counts = cKDTree(x[:, :2]).query_ball_point(det_pos, radius, return_length=True)
        fits &= np.cumsum(counts) <= MAX_GATE_PAIRS
        return fits

    def _candidate_pairs(self, det_pos: np.ndarray, x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(detection, track) index pairs that may lie inside the gate."""
        n_det, n_trk = det_pos.shape[0], x.shape[0]
        if n_det * n_trk <= DENSE_GATE_PAIRS:
            return np.repeat(np.arange(n_det), n_trk), np.tile(np.arange(n_trk), n_det)
        radius = self._gate_radius(p)
        found = cKDTree(x[:, :2]).sparse_distance_matrix(cKDTree(det_pos), float(radius.max()), output_type="ndarray")
        near = found["v"] <= radius[found["i"]]
        return found["j"][near].astype(np.int64), found["i"][near].astype(np.int64)

    def _new_anonymous_id(self) -> str:
        track_id = f"{ANONYMOUS_PREFIX}{self._next_anon:04d}"
        self._next_anon += 1
        return track_id


_REFUSED = -2
"""``target`` of an untagged detection refused for the pair budget (neither matched nor born)."""


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _short(value: object, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (a rejection never carries a huge input whole)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def _greedy(det: np.ndarray, trk: np.ndarray) -> list[tuple[int, int]]:
    """Greedy one-to-one matching of pairs listed best first: the (det, trk) pairs taken.

    Equal to walking the list and taking each pair whose detection and track are both still
    free, but in rounds of array operations: a pair that comes first for its detection and
    first for its track among the pairs left is one the walk takes, and each round takes at
    least the best pair left. A round that takes few pairs for the work left (ties in a crowd:
    one pair a round) hands the rest to that walk itself, so the time stays linear in the pairs.
    """
    taken: list[tuple[int, int]] = []
    if det.size == 0:
        return taken
    det_free = np.ones(int(det.max()) + 1, dtype=bool)
    trk_free = np.ones(int(trk.max()) + 1, dtype=bool)
    while det.size:
        pos = np.arange(det.size)
        first_det = np.full(det_free.size, det.size)
        first_trk = np.full(trk_free.size, det.size)
        np.minimum.at(first_det, det, pos)
        np.minimum.at(first_trk, trk, pos)
        both = (first_det[det] == pos) & (first_trk[trk] == pos)
        taken += zip(det[both].tolist(), trk[both].tolist(), strict=True)
        det_free[det[both]] = False
        trk_free[trk[both]] = False
        left = det_free[det] & trk_free[trk]
        det, trk = det[left], trk[left]
        if det.size > WALK_AFTER_PAIRS and int(both.sum()) * WALK_RATIO < det.size:
            return taken + _walk(det, trk, det_free, trk_free)
    return taken


WALK_AFTER_PAIRS = 4096
WALK_RATIO = 16
""":func:`_greedy` walks the pairs left one by one when a round took fewer than 1 in this many."""


def _walk(det: np.ndarray, trk: np.ndarray, det_free: np.ndarray, trk_free: np.ndarray) -> list[tuple[int, int]]:
    """The greedy walk over pairs listed best first (``*_free``: who is still unmatched)."""
    taken: list[tuple[int, int]] = []
    dfree, tfree = det_free.tolist(), trk_free.tolist()
    room = min(sum(dfree), sum(tfree))
    for i, j in zip(det.tolist(), trk.tolist(), strict=True):
        if dfree[i] and tfree[j]:
            dfree[i] = tfree[j] = False
            taken.append((i, j))
            if len(taken) == room:
                break
    return taken
