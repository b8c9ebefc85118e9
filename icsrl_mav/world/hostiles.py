"""The hostile kernel: patrol, detect, intercept with lead, search, give up; turn-rate-limited steering.

Behaviour (the paper gives it as a heuristic; the numbers are the scenario's):

- ``PATROL``: fly a closed loop of :data:`N_LOOP_CORNERS` waypoints (drawn by
  :mod:`icsrl_mav.world.spawn`), aiming at the current corner; inside ``waypoint_radius_m`` of
  it, switch to the next corner, wrapping round, so the loop repeats for ever.
- ``INTERCEPT``: on every step the friendly is inside ``detect_radius_m``, aim at where it
  will be if it holds its velocity, led by the time the hostile needs to cover the distance
  (:func:`lead_pursuit_aim`), at most ``intercept_lead_max_s`` ahead.
- ``SEARCH``: once contact is lost, fly to the last sighting dead-reckoned with the velocity
  seen then (:func:`dead_reckoned_aim`, again at most ``intercept_lead_max_s`` ahead), for
  ``give_up_s``; then resume ``PATROL`` towards the corner it was heading for.

Whatever the aim, a hostile flies at the constant ``hostile_speed_m_s`` and turns its heading
towards the aim by at most ``hostile_w_max_rad_s * dt`` per step, so patrol turns and intercept
onsets are real manoeuvres that an intent model can learn.

Layout and speed. :class:`Hostiles` holds the K hostiles of N worlds *hostile-major*: every
quantity is a ``(K, N)`` float32 array (north, east, and the heading as a unit vector
``(dir_north, dir_east)`` instead of an angle). A step is then a handful of dense float32
operations over contiguous rows with no trigonometry, written into preallocated scratch
arrays (``out=``) because at N = 4096 allocating temporaries costs as much as the arithmetic.
Only the mode logic and the aim points of the few hostiles that are not simply patrolling are
computed sparsely, on flat ``(K * N)`` indices. The world facade turns these arrays into
world-major ``(N, K, ...)`` float64 views for its callers.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.scenario import ScenarioConfig

# Hostile behaviour modes (``Hostiles.mode``, ``World.h_mode``).
PATROL, INTERCEPT, SEARCH = range(3)

HOSTILE_DTYPE = np.float32
"""Ours: hostile state in float32 halves the memory traffic of the dense step; positions of a
10 km area keep about 1 mm resolution, far below the 10 m sensor noise."""

N_LOOP_CORNERS = 4
"""Ours: a patrol loop is a quadrilateral (an inner and an outer leg joined by two radial legs)."""

AIM_DISTANCE_FLOOR_M = 1e-6
"""Ours: the direction to the aim is normalised by ``max(distance, this)``, so a hostile exactly
on its aim point gets a zero direction (and turns at its full rate) instead of a NaN."""

_N_SCRATCH = 12  # (K, N) float32 work arrays used by Hostiles.advance; see its unpacking line


def lead_pursuit_aim(
    friendly_m: np.ndarray,
    friendly_vel_m_s: np.ndarray,
    distance_m: np.ndarray,
    hostile_speed_m_s: float,
    lead_max_s: float,
) -> np.ndarray:
    """Pursuit with lead: where a pursuer aims to intercept a target that holds its velocity.

    ``aim_m = friendly_m + friendly_vel_m_s * lead_s`` with
    ``lead_s = minimum(distance_m * (1.0 / hostile_speed_m_s), lead_max_s)``: the friendly's
    position ``distance / hostile_speed`` seconds ahead (the time the pursuer needs to fly the
    current distance), capped at ``lead_max_s``.

    Shapes: ``friendly_m`` and ``friendly_vel_m_s`` are ``(..., 2)`` [north, east] (metres,
    m/s), ``distance_m`` is ``(...)`` (pursuer-to-friendly distance, metres); the leading
    dimensions broadcast against each other and the result is ``(..., 2)``. Nothing is copied
    or converted: the dtype follows numpy's promotion of the inputs, so float32 arrays with
    Python-float speeds give a float32 aim (the world's kernel) and float64 arrays a float64
    one (the planners). The lead multiplies by the reciprocal of the speed rather than
    dividing: this is the world's exact arithmetic; ``distance / speed`` can differ from it in
    the last bit. ``hostile_speed_m_s`` must be positive; with ``lead_max_s = 0`` this is pure
    pursuit.
    """
    lead_s = np.minimum(distance_m * (1.0 / hostile_speed_m_s), lead_max_s)
    return friendly_m + friendly_vel_m_s * lead_s[..., None]


def dead_reckoned_aim(
    seen_m: np.ndarray, seen_vel_m_s: np.ndarray, lost_s: np.ndarray, horizon_max_s: float
) -> np.ndarray:
    """Where a lost target is searched for: the last sighting moved on ``min(lost_s, horizon_max_s)``
    seconds with the velocity seen then. ``(..., 2)``, ``(..., 2)``, ``(...)`` -> ``(..., 2)``;
    dtype as in :func:`lead_pursuit_aim`."""
    return seen_m + seen_vel_m_s * np.minimum(lost_s, horizon_max_s)[..., None]


class Hostiles:
    """The K hostiles of each of N worlds: state ``(K, N)`` hostile-major, float32 (see module docstring).

    State arrays (public; write them to set up a situation, e.g. in tests):

    - ``north_m``, ``east_m``: positions; ``dir_north``, ``dir_east``: unit heading vector
      (heading = ``arctan2(dir_east, dir_north)``, from north, clockwise).
    - ``mode`` (int8): PATROL, INTERCEPT or SEARCH; ``lost_s``: seconds since contact was lost
      (SEARCH only, else 0); ``last_seen`` ``(4, K, N)``: friendly north, east, vn, ve at the last
      sighting.
    - ``waypoints`` ``(K, N, N_LOOP_CORNERS, 2)``: the patrol loop; ``waypoint_index``: current
      corner; ``waypoint_north_m``/``waypoint_east_m``: that corner (a cache of
      ``waypoints[waypoint_index]``, kept in step by :meth:`spawn` and :meth:`advance`).

    ``dir_north`` and ``dir_east`` are double-buffered: :meth:`advance` writes the new heading
    into scratch arrays and swaps them in, so read these two through the object rather than
    keeping references across steps. Every other array is written in place.
    """

    def __init__(self, config: ScenarioConfig, n: int) -> None:
        k, f32 = config.n_hostiles, HOSTILE_DTYPE
        self.config = config
        self.n, self.k = n, k
        self.north_m = np.zeros((k, n), f32)
        self.east_m = np.zeros((k, n), f32)
        self.dir_north = np.ones((k, n), f32)
        self.dir_east = np.zeros((k, n), f32)
        self.mode = np.zeros((k, n), np.int8)
        self.lost_s = np.zeros((k, n), f32)
        self.last_seen = np.zeros((4, k, n), f32)
        self.waypoints = np.zeros((k, n, N_LOOP_CORNERS, 2), f32)
        self.waypoint_index = np.zeros((k, n), np.int64)
        self.waypoint_north_m = np.zeros((k, n), f32)
        self.waypoint_east_m = np.zeros((k, n), f32)
        self._scratch = [np.empty((k, n), f32) for _ in range(_N_SCRATCH)]
        self._mask_a = np.empty((k, n), bool)
        self._mask_b = np.empty((k, n), bool)

    # ------------------------------------------------------------------------------------
    # setting state
    # ------------------------------------------------------------------------------------
    def spawn(
        self,
        idx: np.ndarray,
        waypoints_m: np.ndarray,
        waypoint_index: np.ndarray,
        pos_m: np.ndarray,
        direction: np.ndarray,
    ) -> None:
        """Start new episodes in the worlds ``idx`` (``(M,)`` indices), world-major inputs:
        loops ``(M, K, N_LOOP_CORNERS, 2)``, current corner ``(M, K)``, positions ``(M, K, 2)``
        and unit heading vectors ``(M, K, 2)``. Every hostile starts in PATROL."""
        next_wp = waypoints_m[np.arange(idx.size)[:, None], np.arange(self.k), waypoint_index]
        self.waypoints[:, idx] = waypoints_m.transpose(1, 0, 2, 3)
        self.waypoint_index[:, idx] = waypoint_index.T
        self.waypoint_north_m[:, idx] = next_wp[..., 0].T
        self.waypoint_east_m[:, idx] = next_wp[..., 1].T
        self.north_m[:, idx] = pos_m[..., 0].T
        self.east_m[:, idx] = pos_m[..., 1].T
        self.dir_north[:, idx] = direction[..., 0].T
        self.dir_east[:, idx] = direction[..., 1].T
        self.mode[:, idx] = PATROL
        self.lost_s[:, idx] = 0.0
        self.last_seen[:, :, idx] = 0.0

    def place(self, pos_m: np.ndarray, heading_rad: np.ndarray) -> None:
        """Put every hostile at ``pos_m`` ``(N, K, 2)`` with ``heading_rad`` ``(N, K)``, in PATROL
        towards its current corner (scripted scenarios and tests)."""
        self.north_m[:] = pos_m[..., 0].T
        self.east_m[:] = pos_m[..., 1].T
        self.dir_north[:] = np.cos(heading_rad).T
        self.dir_east[:] = np.sin(heading_rad).T
        self.mode[:] = PATROL
        self.lost_s[:] = 0.0

    # ------------------------------------------------------------------------------------
    # reading state
    # ------------------------------------------------------------------------------------
    def squared_distance(
        self, pos_m: np.ndarray, idx: np.ndarray | None = None, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Squared distances ``(K, N)`` float32 from every hostile to the friendly at ``pos_m``
        ``(N, 2)``, into ``out`` if given; with ``idx``, a new ``(K, M)`` array for the worlds
        ``idx`` only."""
        f32 = HOSTILE_DTYPE
        if idx is not None:
            rn = self.north_m[:, idx] - pos_m[idx, 0].astype(f32)
            re = self.east_m[:, idx] - pos_m[idx, 1].astype(f32)
            return rn * rn + re * re
        rn, re = self._scratch[:2]  # free between steps
        np.subtract(self.north_m, pos_m[:, 0].astype(f32), out=rn)
        np.subtract(self.east_m, pos_m[:, 1].astype(f32), out=re)
        np.multiply(rn, rn, out=rn)
        np.multiply(re, re, out=re)
        return np.add(rn, re, out=out)

    # ------------------------------------------------------------------------------------
    # one step
    # ------------------------------------------------------------------------------------
    def advance(self, pos_m: np.ndarray, speed_m_s: np.ndarray, heading_rad: np.ndarray, dt_s: float) -> None:
        """Move every hostile ``dt_s`` seconds against the friendly state (``(N, 2)``, ``(N,)``,
        ``(N,)``, float64) *after* the friendly's own move: modes, aim points, steering, motion,
        patrol-corner switching, in that order."""
        self._aim_and_switch_modes(pos_m, speed_m_s, heading_rad, dt_s)
        self._steer_and_move(dt_s)
        self._advance_waypoints()

    def _aim_and_switch_modes(
        self, pos_m: np.ndarray, speed_m_s: np.ndarray, heading_rad: np.ndarray, h: float
    ) -> None:
        """Fill the to-aim scratch arrays (aim minus position); update ``mode``, ``lost_s``, ``last_seen``.

        Dense: the friendly-hostile distance of every hostile and the vector to the patrol aim
        (the current corner). Sparse: the hostiles that see the friendly or are not patrolling.
        """
        c, f32 = self.config, HOSTILE_DTYPE
        rn, re, d2, to_n, to_e, t1 = self._scratch[:6]
        fn, fe = pos_m[:, 0].astype(f32), pos_m[:, 1].astype(f32)  # (N,), broadcast over (K, N)
        np.subtract(fn, self.north_m, out=rn)  # friendly relative to each hostile
        np.subtract(fe, self.east_m, out=re)
        np.multiply(rn, rn, out=d2)
        d2 += np.multiply(re, re, out=t1)
        sees = np.less(d2, f32(c.detect_radius_m**2), out=self._mask_a)
        np.subtract(self.waypoint_north_m, self.north_m, out=to_n)  # patrolling: aim at the corner
        np.subtract(self.waypoint_east_m, self.east_m, out=to_e)

        active = np.flatnonzero(sees | (self.mode != PATROL))  # flat (K, N) indices: cheaper than nonzero
        if not active.size:
            return
        seen = sees.ravel()[active]
        # Modes: seeing -> intercept; lost contact -> search; searched give_up_s -> patrol.
        lost_s = np.where(seen, f32(0.0), self.lost_s.ravel()[active] + f32(h))
        search = ~seen & (lost_s <= c.give_up_s)
        self.lost_s.ravel()[active] = lost_s * search
        self.mode.ravel()[active] = INTERCEPT * seen + SEARCH * search
        # Aims: lead pursuit of the friendly, or the dead-reckoned last sighting. Component-major
        # (4, M) / (2, M) rows: the sparse copies then move contiguous rows (the aim functions get
        # transposed views, which they broadcast like any other array).
        wi = active % self.n  # world of each active hostile
        speed, heading = speed_m_s[wi], heading_rad[wi]
        friendly = np.empty((4, active.size), f32)  # north, east, vn, ve of the friendly in its world
        friendly[0], friendly[1] = fn[wi], fe[wi]
        friendly[2], friendly[3] = speed * np.cos(heading), speed * np.sin(heading)
        last_seen = self.last_seen.reshape(4, -1)
        last_seen[:, active[seen]] = friendly[:, seen]
        lead = lead_pursuit_aim(
            friendly[:2].T, friendly[2:].T, np.sqrt(d2.ravel()[active]), c.hostile_speed_m_s, c.intercept_lead_max_s
        ).T
        last = last_seen[:, active]
        searched = dead_reckoned_aim(last[:2].T, last[2:].T, lost_s, c.intercept_lead_max_s).T
        chase = seen | search
        aim = np.where(seen, lead, searched)[:, chase]
        chasing = active[chase]
        to_n.ravel()[chasing] = aim[0] - self.north_m.ravel()[chasing]
        to_e.ravel()[chasing] = aim[1] - self.east_m.ravel()[chasing]

    def _steer_and_move(self, h: float) -> None:
        """Turn each unit heading vector towards its aim by at most ``w_max * h``, then fly ``v * h``.

        Branch-free over all (K, N): the heading rotated by the full turn ``s = +-sin(w_max h)``
        (towards the aim's side) is blended with the exact direction to the aim where that is
        already within the turn (``within``: cosine of the angle to the aim >= cos(w_max h)).
        """
        c, f32 = self.config, HOSTILE_DTYPE
        _, _, _, tn, te, t1, t2, inv, un, ue, new_n, new_e = self._scratch
        np.multiply(tn, tn, out=inv)
        inv += np.multiply(te, te, out=t1)
        np.sqrt(inv, out=inv)
        np.maximum(inv, f32(AIM_DISTANCE_FLOOR_M), out=inv)
        np.divide(f32(1.0), inv, out=inv)
        np.multiply(tn, inv, out=un)  # unit vector to the aim
        np.multiply(te, inv, out=ue)
        dn, de = self.dir_north, self.dir_east
        max_turn = c.hostile_w_max_rad_s * h
        cos_m, sin_m = f32(np.cos(max_turn)), f32(np.sin(max_turn))
        np.multiply(dn, un, out=t1)
        t1 += np.multiply(de, ue, out=t2)
        within = np.greater_equal(t1, cos_m, out=self._mask_b)
        np.multiply(dn, ue, out=t1)
        t1 -= np.multiply(de, un, out=t2)
        s = np.copysign(sin_m, t1, out=t1)  # > 0: turn clockwise (towards east)
        # rotated = d rotated by s; new = rotated + within * (u - rotated): no branch on the mask
        np.multiply(dn, cos_m, out=new_n)
        new_n -= np.multiply(de, s, out=t2)
        np.multiply(de, cos_m, out=new_e)
        new_e += np.multiply(dn, s, out=t2)
        np.subtract(un, new_n, out=un)
        new_n += np.multiply(un, within, out=un)
        np.subtract(ue, new_e, out=ue)
        new_e += np.multiply(ue, within, out=ue)
        # The new heading vectors become the state; the old arrays become scratch.
        self.dir_north, self._scratch[10] = new_n, dn
        self.dir_east, self._scratch[11] = new_e, de
        step_m = f32(c.hostile_speed_m_s * h)
        self.north_m += np.multiply(new_n, step_m, out=t1)
        self.east_m += np.multiply(new_e, step_m, out=t2)

    def _advance_waypoints(self) -> None:
        """Patrolling hostiles inside ``waypoint_radius_m`` of their corner switch to the next one."""
        c, f32 = self.config, HOSTILE_DTYPE
        t1, t2 = self._scratch[5:7]
        np.subtract(self.waypoint_north_m, self.north_m, out=t1)
        np.subtract(self.waypoint_east_m, self.east_m, out=t2)
        np.multiply(t1, t1, out=t1)
        t1 += np.multiply(t2, t2, out=t2)
        near = np.less(t1, f32(c.waypoint_radius_m**2), out=self._mask_a)
        reached = np.flatnonzero(near & (self.mode == PATROL))
        if reached.size:
            ki, wi = np.divmod(reached, self.n)
            self.waypoint_index[ki, wi] = (self.waypoint_index[ki, wi] + 1) % N_LOOP_CORNERS
            nxt = self.waypoints[ki, wi, self.waypoint_index[ki, wi]]
            self.waypoint_north_m[ki, wi] = nxt[:, 0]
            self.waypoint_east_m[ki, wi] = nxt[:, 1]
