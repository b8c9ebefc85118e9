"""Tracks for ``N`` worlds at once, one per hostile slot: the tracker of in-process evaluation and training.

A :class:`BatchTracker` holds ``(N, K)`` slots; slot ``k`` of world ``i`` is the hostile with
stable id ``k`` there (association is by id, so there is no gating). Each :meth:`BatchTracker.update`
is one scan per world at that world's time ``t_s[i]``, with the same roles as
:class:`~icsrl_mav.tracking.TrackManager`, all as array operations:

1. *validate*: times must be finite and later than the world's previous scan (else
   :class:`~icsrl_mav.errors.InputError`); a measurement that is non-finite or outside the
   configured envelope (``max_abs_position_m``, ``max_speed_m_s``) is dropped and flagged in
   ``rejected`` (the slot then coasts);
2. *delete* tracks unseen for longer than ``coast_timeout_s`` (before predicting, so no track is
   ever predicted further than that);
3. *predict* every live track to its world's ``t_s``;
4. *update* measured live tracks, *initiate* tracks in measured empty slots (birth);
5. live tracks without a measurement *coast* on the prediction.

One world (``n = 1``, live flight) runs the same steps on Python floats, slot by slot and axis by
axis (:mod:`~icsrl_mav.tracking.axis`): equal to the batched filter to rounding, and several times
faster for a handful of tracks. :func:`icsrl_mav.one_world.scalar_path` chooses, when the tracker
is built (tests/test_one_world.py compares the two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from icsrl_mav.errors import InputError
from icsrl_mav.one_world import scalar_path
from icsrl_mav.tracking import axis, batched
from icsrl_mav.tracking.config import TrackerConfig


@dataclass(frozen=True, eq=False)
class BatchUpdate:
    """What one :meth:`BatchTracker.update` left: copies, shaped ``(N, K, ...)``.

    ``state``/``covariance`` are the posteriors of live slots (zero elsewhere). ``coasting``:
    live but not measured this scan; ``born``: started this scan; ``deleted``: removed this scan
    (timed out); ``rejected``: a measurement was given but refused (non-finite or outside the envelope).
    """

    t_s: np.ndarray
    state: np.ndarray
    covariance: np.ndarray
    live: np.ndarray
    coasting: np.ndarray
    born: np.ndarray
    deleted: np.ndarray
    rejected: np.ndarray


class BatchTracker:
    """Constant-velocity Kalman tracks in ``n`` worlds x ``k`` id slots."""

    def __init__(self, n: int, k: int, config: TrackerConfig | None = None) -> None:
        if n < 1 or k < 1:
            raise InputError(f"BatchTracker: need n >= 1 and k >= 1, got n={n}, k={k}")
        self.n, self.k = n, k
        self.config = config or TrackerConfig()
        self._r_pos = self.config.r_position
        self._r_pos_vel = self.config.r_position_velocity
        self.x = np.zeros((n, k, 4))
        self.p = np.zeros((n, k, 4, 4))
        self.live = np.zeros((n, k), dtype=bool)
        self.last_update_s = np.zeros((n, k))
        self.t_s = np.full(n, np.nan)
        """Time of each world's last scan; NaN before the first (and after a reset)."""
        self._one_world = scalar_path(n)
        """Scans run :meth:`_update_one` (Python floats), chosen by :mod:`icsrl_mav.one_world`."""

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget every track in the worlds where ``mask`` is true (all worlds if None)."""
        rows = slice(None) if mask is None else self._mask(mask, (self.n,), "reset: mask")
        self.x[rows] = 0.0
        self.p[rows] = 0.0
        self.live[rows] = False
        self.last_update_s[rows] = 0.0
        self.t_s[rows] = np.nan

    def drop(self, mask: np.ndarray) -> None:
        """End the tracks in the slots where ``mask`` ``(N, K)`` is true (e.g. a slot given to another id)."""
        mask = self._mask(mask, (self.n, self.k), "drop: mask")
        self.live &= ~mask
        self.x[mask] = 0.0
        self.p[mask] = 0.0

    def update(
        self,
        t_s: np.ndarray,
        pos_m: np.ndarray,
        vel_m_s: np.ndarray | None,
        valid: np.ndarray,
        restart: np.ndarray | None = None,
    ) -> BatchUpdate:
        """One scan per world: times ``(N,)``, positions ``(N, K, 2)``, velocities ``(N, K, 2)``
        or None (position only), ``valid`` ``(N, K)``: the slot was measured. ``restart`` ``(N, K)``
        ends the tracks of those slots before the scan (another hostile took the slot), so a
        measurement there starts a new track.

        Raises :class:`InputError` on wrong shapes or on times that are not finite or not later
        than the world's previous scan (nothing is changed then).
        """
        n, k, c = self.n, self.k, self.config
        try:
            t_s = np.asarray(t_s, dtype=float)
            pos_m = np.asarray(pos_m, dtype=float)
            valid = np.asarray(valid, dtype=bool)
            if vel_m_s is not None:
                vel_m_s = np.asarray(vel_m_s, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError(
                f"BatchTracker.update: t_s, pos_m, vel_m_s and valid must be numeric arrays: {exc}"
            ) from None
        if t_s.shape != (n,) or np.shape(pos_m) != (n, k, 2) or valid.shape != (n, k):
            raise InputError(
                f"BatchTracker.update: need t_s ({n},), pos_m ({n}, {k}, 2), valid ({n}, {k}); "
                f"got {t_s.shape}, {np.shape(pos_m)}, {valid.shape}"
            )
        if vel_m_s is not None and vel_m_s.shape != (n, k, 2):
            raise InputError(f"BatchTracker.update: vel_m_s must be ({n}, {k}, 2), got {np.shape(vel_m_s)}")
        if restart is not None:
            restart = self._mask(restart, (n, k), "update: restart")
        if self._one_world:
            return self._update_one(t_s, pos_m, vel_m_s, valid, restart)
        dt = t_s - self.t_s
        bad = ~np.isfinite(t_s) | (dt <= 0)  # NaN dt (first scan) compares False: fine
        if bad.any():
            rows = np.flatnonzero(bad)[:10].tolist()
            raise InputError(
                f"BatchTracker.update: scan time not finite or not after the previous scan in world(s) {rows} "
                f"(t_s={t_s[rows].tolist()}, previous {self.t_s[rows].tolist()}); reset those worlds first"
            )
        measured, rejected = self._accept(pos_m, vel_m_s, valid)
        use_vel = vel_m_s is not None and c.use_velocity

        if restart is not None and restart.any():
            self.drop(restart)
        # Delete first: a track past the timeout is never predicted (bounds the prediction step).
        deleted = self.live & ((t_s[:, None] - self.last_update_s) > c.coast_timeout_s)
        if deleted.any():
            self.drop(deleted)
        live = self.live
        if live.any():
            self.x, self.p = batched.predict(self.x, self.p, np.where(live, dt[:, None], 0.0), c.q_m2_s3)

        fuse = measured & live
        born = measured & ~live
        r = self._r_pos_vel if use_vel else self._r_pos
        if fuse.all():  # every slot measured and tracked (full coverage): no gather
            z = np.concatenate([pos_m, vel_m_s], axis=-1) if use_vel else pos_m  # type: ignore[list-item]
            self.x, self.p = batched.update(self.x, self.p, z, r)
        elif fuse.any():
            i = np.nonzero(fuse)
            z = np.concatenate([pos_m[i], vel_m_s[i]], axis=-1) if use_vel else pos_m[i]  # type: ignore[index]
            self.x[i], self.p[i] = batched.update(self.x[i], self.p[i], z, r)
        if born.any():
            i = np.nonzero(born)
            self.x[i], self.p[i] = batched.initiate(pos_m[i], vel_m_s[i] if use_vel else None, use_vel, c)  # type: ignore[index]
            self.live = live | born
        np.copyto(self.last_update_s, t_s[:, None], where=measured)
        self.t_s = t_s.copy()
        return self._result(measured, born, deleted, rejected)

    def _update_one(
        self,
        t_s: np.ndarray,
        pos_m: np.ndarray,
        vel_m_s: np.ndarray | None,
        valid: np.ndarray,
        restart: np.ndarray | None,
    ) -> BatchUpdate:
        """:meth:`update` of a single world on Python floats (the steps and the checks of the batched code)."""
        c = self.config
        t, previous = float(t_s[0]), float(self.t_s[0])
        if not math.isfinite(t) or t - previous <= 0:  # NaN previous (first scan) compares False: fine
            raise InputError(
                f"BatchTracker.update: scan time not finite or not after the previous scan in world(s) [0] "
                f"(t_s=[{t}], previous [{previous}]); reset those worlds first"
            )
        dt = t - previous
        use_vel = vel_m_s is not None and c.use_velocity
        r_p, r_v = c.pos_noise_m**2, c.vel_noise_m_s**2
        pos, vel = pos_m[0].tolist(), None if vel_m_s is None else vel_m_s[0].tolist()
        given, restarted = valid[0].tolist(), [False] * self.k if restart is None else restart[0].tolist()
        x, p = self.x.ravel().tolist(), self.p.ravel().tolist()  # slot j: x[4j : 4j + 4], p[16j : 16j + 16]
        live, last = self.live[0].tolist(), self.last_update_s[0].tolist()
        measured, rejected, born, deleted = ([False] * self.k for _ in range(4))
        for j in range(self.k):
            if given[j]:  # the envelope check of _accept (NaN fails the comparisons)
                ok = abs(pos[j][0]) <= c.max_abs_position_m and abs(pos[j][1]) <= c.max_abs_position_m
                if ok and vel is not None:
                    ok = math.hypot(vel[j][0], vel[j][1]) <= c.max_speed_m_s
                measured[j], rejected[j] = ok, not ok
            xo, po = 4 * j, 16 * j
            if live[j] and (restarted[j] or t - last[j] > c.coast_timeout_s):  # restart, or delete first
                live[j], deleted[j] = False, not restarted[j]
                x[xo : xo + 4], p[po : po + 16] = [0.0] * 4, [0.0] * 16
            if not (live[j] or measured[j]):
                continue
            if not live[j]:  # birth (batched.initiate)
                x[xo : xo + 4] = [pos[j][0], pos[j][1], *(vel[j] if use_vel and vel is not None else (0.0, 0.0))]
                pv = r_v if use_vel else c.birth_vel_std_m_s**2
                p[po : po + 16] = [r_p, 0.0, 0.0, 0.0, 0.0, r_p, 0.0, 0.0, 0.0, 0.0, pv, 0.0, 0.0, 0.0, 0.0, pv]
                live[j] = born[j] = True
            else:
                out = []
                for a in (0, 1):  # north, east: state [a], [a + 2]; covariance [a, a], [a, a + 2], [a + 2, a + 2]
                    state = (x[xo + a], x[xo + a + 2], p[po + 5 * a], p[po + 5 * a + 2], p[po + 5 * a + 10])
                    state = axis.predict(state, dt, c.q_m2_s3)
                    if measured[j] and use_vel and vel is not None:
                        state = axis.update_position_velocity(state, pos[j][a], vel[j][a], r_p, r_v)
                    elif measured[j]:
                        state = axis.update_position(state, pos[j][a], r_p)
                    out.append(state)
                (pn, vn, an, bn, cn), (pe, ve, ae, be, ce) = out
                x[xo : xo + 4] = [pn, pe, vn, ve]
                p[po : po + 16] = [an, 0.0, bn, 0.0, 0.0, ae, 0.0, be, bn, 0.0, cn, 0.0, 0.0, be, 0.0, ce]
            if measured[j]:
                last[j] = t
        self.x, self.p = np.array(x).reshape(1, self.k, 4), np.array(p).reshape(1, self.k, 4, 4)
        self.live = np.array([live])
        self.last_update_s = np.array([last])
        self.t_s = np.array([t])
        return self._result(np.array([measured]), np.array([born]), np.array([deleted]), np.array([rejected]))

    @staticmethod
    def _mask(mask: object, shape: tuple[int, ...], what: str) -> np.ndarray:
        """``mask`` as a boolean array of ``shape``, else :class:`InputError` naming it (no broadcast:
        a mask of another shape would silently reach other worlds or slots)."""
        if isinstance(mask, np.ndarray) and mask.dtype == bool and mask.shape == shape:
            return mask
        try:
            out = np.asarray(mask)
        except (TypeError, ValueError) as exc:
            raise InputError(f"BatchTracker.{what} must be a boolean array of shape {shape}: {exc}") from None
        if out.shape != shape or not (out.dtype == bool or np.issubdtype(out.dtype, np.integer)):
            raise InputError(
                f"BatchTracker.{what} must be a boolean array of shape {shape}, got {out.dtype} {out.shape}"
            )
        return out.astype(bool)

    def _result(self, measured: np.ndarray, born: np.ndarray, deleted: np.ndarray, rejected: np.ndarray) -> BatchUpdate:
        """The :class:`BatchUpdate` of the scan just made (copies of the tracker's state)."""
        return BatchUpdate(
            t_s=self.t_s.copy(),
            state=self.x.copy(),
            covariance=self.p.copy(),
            live=self.live.copy(),
            coasting=self.live & ~measured,
            born=born,
            deleted=deleted,
            rejected=rejected,
        )

    def _accept(
        self, pos_m: np.ndarray, vel_m_s: np.ndarray | None, valid: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(measured, rejected) ``(N, K)``: valid measurements inside the envelope, and the others."""
        c = self.config
        # NaN fails the comparisons; neither they nor hypot warn on NaN, inf or 1e308 (no errstate needed)
        ok = (np.abs(pos_m) <= c.max_abs_position_m).all(axis=-1)
        if vel_m_s is not None:
            ok &= np.hypot(vel_m_s[..., 0], vel_m_s[..., 1]) <= c.max_speed_m_s
        measured = valid & ok
        return measured, valid ^ measured
