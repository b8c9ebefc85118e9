"""N infiltration worlds stepped at once in numpy: kinematics, hostiles, rewards, metrics.

No sockets, no torch, no Python loop over worlds or hostiles inside a step. Arrays are
shaped ``(N,)`` per world and ``(N, K)`` per hostile. Positions are ``[north_m, east_m]`` in
the scenario's local frame (origin at the area's south-west corner); headings are from
north, clockwise, in radians.

Friendly kinematics follow the paper's Eq. 5-6 (semi-implicit Euler): the command
``u = (a, w)`` changes speed by ``a dt`` and heading by ``w dt``; position then moves with
the new velocity. Limits: ``|a| <= a_max``, ``|w| <= w_max``, ``|v w| <= lat_acc_max``,
``v_min <= |v| <= v_max``.

Hostiles patrol a four-waypoint loop on a ring around the defended zone. A hostile that
has the friendly inside its detection radius intercepts it (pursuit with lead); once
contact is lost it flies to the dead-reckoned last seen position for ``give_up_s`` and then
resumes its patrol. Steering is turn-rate limited, so patrol turns and intercept onsets are
real manoeuvres an intent model can learn.

Reward terms are returned raw (:class:`RewardTerms`) and combined by :class:`RewardWeights`,
so each expert can weight them differently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import DecisionInput, ObservationLayout
from icsrl_mav.scenario import ScenarioConfig

TWO_PI = 2.0 * np.pi

# Episode outcome codes (``World.outcome``); index into OUTCOMES for names.
RUNNING, SUCCESS, SHOT_DOWN, OUT_OF_AREA, TIMEOUT = range(5)
OUTCOMES = ("running", "success", "shot_down", "out_of_area", "timeout")

# Hostile behaviour modes.
PATROL, INTERCEPT, SEARCH = range(3)


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi, pi)."""
    return (angle_rad + np.pi) % TWO_PI - np.pi


def clip_command(
    config: ScenarioConfig, accel_m_s2: np.ndarray, turn_rate_rad_s: np.ndarray, speed_m_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The limits of Eq. 6: ``|a| <= a_max``, ``|w| <= min(w_max, lat_acc_max / v)``; any batch shape."""
    c = config
    a = np.clip(accel_m_s2, -c.a_max_m_s2, c.a_max_m_s2)
    w_lim = np.minimum(c.w_max_rad_s, c.lat_acc_max_m_s2 / np.maximum(speed_m_s, 1e-6))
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
    c = config
    dt_s = c.dt_s if dt_s is None else dt_s
    a, w = clip_command(c, accel_m_s2, turn_rate_rad_s, speed_m_s)
    speed = np.clip(speed_m_s + a * dt_s, c.v_min_m_s, c.v_max_m_s)
    heading = wrap_angle(heading_rad + w * dt_s)
    step = speed * dt_s
    pos = np.empty(np.broadcast_shapes(np.shape(pos_m), (*np.shape(step), 2)))
    pos[..., 0] = pos_m[..., 0] + step * np.cos(heading)
    pos[..., 1] = pos_m[..., 1] + step * np.sin(heading)
    return pos, speed, heading


@dataclass(frozen=True)
class RewardTerms:
    """Raw per-step reward ingredients, each shaped ``(N,)``.

    ``progress_m`` is ``d_{t-1} - d_t`` (metres closer to the target; after a target
    relocation ``d_{t-1}`` is measured to the new target, so a jump is not rewarded).
    The others are 0/1 indicators: ``goal`` (entered the target radius), ``threat`` (inside
    some hostile's detection radius), ``out`` (left the area), ``fail`` (time under attack
    exceeded T_safe).
    """

    progress_m: np.ndarray
    goal: np.ndarray
    threat: np.ndarray
    out: np.ndarray
    fail: np.ndarray


@dataclass(frozen=True)
class RewardWeights:
    """The paper's reward constants; one instance per expert.

    R_nav = lambda_dis * (d_{t-1} - d_t) + I_goal * c_dest,
    R_threat = c_enemy * I[inside any detection radius],
    R_const = I_out * c_out + I_fail * c_fail,
    R_total = R_nav + R_threat + R_const.
    """

    lambda_dis: float = 0.01
    """Reward per metre of progress towards the target (1/m)."""
    c_dest: float = 100.0
    """Bonus on entering the target radius."""
    c_enemy: float = -1.0
    """Penalty per step spent inside some hostile's detection radius (negative)."""
    c_out: float = -100.0
    """Penalty on leaving the area (negative)."""
    c_fail: float = -100.0
    """Penalty when time under attack exceeds T_safe (negative)."""

    def nav(self, terms: RewardTerms) -> np.ndarray:
        return self.lambda_dis * terms.progress_m + self.c_dest * terms.goal

    def threat(self, terms: RewardTerms) -> np.ndarray:
        return self.c_enemy * terms.threat

    def const(self, terms: RewardTerms) -> np.ndarray:
        return self.c_out * terms.out + self.c_fail * terms.fail

    def total(self, terms: RewardTerms) -> np.ndarray:
        return self.nav(terms) + self.threat(terms) + self.const(terms)


@dataclass(frozen=True)
class EpisodeStats:
    """Per-world episode statistics, each shaped ``(M,)`` for the M worlds asked for."""

    outcome: np.ndarray
    """Outcome code, index into ``OUTCOMES``."""
    time_s: np.ndarray
    exposure_events: np.ndarray
    exposure_time_s: np.ndarray
    attack_time_s: np.ndarray
    path_length_m: np.ndarray


class World:
    """``n`` independent worlds of one scenario, stepped together.

    Randomness (spawn, sensor noise, target relocation) comes from one generator seeded
    by ``seed``: the same seed and the same commands give the same trajectories.

    Friendly state is float64 ``(N,)``/``(N, 2)``. Hostile state is kept hostile-major,
    ``(K, N)`` float32 component arrays (``_hn``, ``_he``, unit heading ``_dn``/``_de``):
    reductions over hostiles then run along contiguous rows, which with float32 and no
    trigonometry in the loop makes a step several times faster. The public views
    ``h_pos``, ``h_heading``, ``h_mode``, ``hostile_velocity()``, ``meas_pos``, ``meas_vel``
    and ``visible`` are world-major ``(N, K, ...)`` new arrays.

    Measurements: each step draws noisy hostile positions/velocities (the scenario's sensor
    noise) for the hostiles inside the friendly's sensor range (``visible``); ``meas_pos``
    and ``meas_vel`` are NaN elsewhere (not measured). ``measure_all=True`` measures every
    hostile (for building intent-model data sets); ``visible`` still marks the sensor range.
    """

    def __init__(
        self,
        config: ScenarioConfig,
        n: int = 1,
        seed: int | np.random.SeedSequence | None = None,
        *,
        measure_all: bool = False,
    ) -> None:
        if n < 1:
            raise ConfigError(f"World: n must be >= 1, got {n}")
        self.config = config
        self.n = n
        self.k = config.n_hostiles
        self.layout = ObservationLayout.for_scenario(config)
        self.rng = np.random.default_rng(seed)
        self.measure_all = measure_all
        n, k, f32 = self.n, self.k, np.float32
        self.pos = np.zeros((n, 2))
        self.speed = np.zeros(n)
        self.heading = np.zeros(n)
        self.target = np.zeros((n, 2))
        self.centre = np.zeros((n, 2))
        self._hn = np.zeros((k, n), f32)  # hostile north_m
        self._he = np.zeros((k, n), f32)  # hostile east_m
        self._dn = np.ones((k, n), f32)  # unit heading vector, north component
        self._de = np.zeros((k, n), f32)  # unit heading vector, east component
        self._mode = np.zeros((k, n), np.int8)
        self._lost_s = np.zeros((k, n), f32)
        self._seen = np.zeros((4, k, n), f32)  # last sighting: north, east, vn, ve
        self._wp = np.zeros((k, n, 4, 2), f32)  # patrol loop corners
        self._wp_idx = np.zeros((k, n), np.int64)
        self._wp_n = np.zeros((k, n), f32)  # current patrol waypoint (cache of _wp[_wp_idx])
        self._wp_e = np.zeros((k, n), f32)
        self._meas = np.zeros((4, k, n), f32)  # measured north, east, vn, ve (valid where _measured)
        self._measured = np.zeros((k, n), bool)
        self._visible = np.zeros((k, n), bool)
        self._d2 = np.zeros((k, n), f32)  # squared friendly-hostile distance at the last score
        self._scratch = [np.empty((k, n), f32) for _ in range(12)]  # see _advance_hostiles
        self._mask_a = np.empty((k, n), bool)
        self._mask_b = np.empty((k, n), bool)
        self.t_s = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.prev_dist = np.zeros(n)
        self.prev_exposed = np.zeros(n, dtype=bool)
        self.attack_time_s = np.zeros(n)
        self.exposure_time_s = np.zeros(n)
        self.exposure_events = np.zeros(n, dtype=np.int64)
        self.path_length_m = np.zeros(n)
        self.outcome = np.zeros(n, dtype=np.int8)
        self._all = np.ones(n, dtype=bool)
        self.reset()

    # ------------------------------------------------------------------------------------
    # public world-major views (new arrays)
    # ------------------------------------------------------------------------------------
    @property
    def h_pos(self) -> np.ndarray:
        """True hostile positions ``(N, K, 2)`` [north_m, east_m]."""
        return np.stack([self._hn.T, self._he.T], axis=-1).astype(float)

    @property
    def h_heading(self) -> np.ndarray:
        """True hostile headings ``(N, K)``, radians from north, clockwise."""
        return np.arctan2(self._de.T, self._dn.T).astype(float)

    @property
    def h_mode(self) -> np.ndarray:
        """Hostile behaviour ``(N, K)``: PATROL, INTERCEPT or SEARCH."""
        return self._mode.T.copy()

    @property
    def h_waypoints(self) -> np.ndarray:
        """Patrol loop corners ``(N, K, 4, 2)`` [north_m, east_m]."""
        return self._wp.transpose(1, 0, 2, 3).astype(float)

    def hostile_velocity(self) -> np.ndarray:
        """True hostile velocities ``(N, K, 2)`` [vn_m_s, ve_m_s]."""
        v = self.config.hostile_speed_m_s
        return (v * np.stack([self._dn.T, self._de.T], axis=-1)).astype(float)

    @property
    def visible(self) -> np.ndarray:
        """``(N, K)``: hostile inside the friendly's sensor range at the last step."""
        return self._visible.T.copy()

    @property
    def meas_pos(self) -> np.ndarray:
        """Measured hostile positions ``(N, K, 2)`` [north_m, east_m]; NaN where not measured."""
        return self._measured_pair(0)

    @property
    def meas_vel(self) -> np.ndarray:
        """Measured hostile velocities ``(N, K, 2)`` [vn_m_s, ve_m_s]; NaN where not measured."""
        return self._measured_pair(2)

    def _measured_pair(self, first: int) -> np.ndarray:
        out = np.stack([self._meas[first].T, self._meas[first + 1].T], axis=-1).astype(float)
        out[~self._measured.T] = np.nan
        return out

    # ------------------------------------------------------------------------------------
    # reset / spawn
    # ------------------------------------------------------------------------------------
    def reset(self, mask: np.ndarray | None = None) -> None:
        """Spawn new episodes in the worlds where ``mask`` is true (all worlds if None)."""
        idx = np.flatnonzero(self._all if mask is None else mask)
        m = idx.size
        if m == 0:
            return
        c, rng, k = self.config, self.rng, self.k
        centre = np.stack([rng.uniform(*c.defended_north_m, m), rng.uniform(*c.defended_east_m, m)], axis=1)
        start = np.stack([rng.uniform(*c.start_north_m, m), rng.uniform(*c.start_east_m, m)], axis=1)
        to_target = centre - start
        bearing = np.arctan2(to_target[:, 1], to_target[:, 0])
        self.centre[idx] = centre
        self.target[idx] = centre
        self.pos[idx] = start
        self.speed[idx] = c.cruise_speed_m_s
        self.heading[idx] = wrap_angle(bearing + rng.uniform(-1, 1, m) * c.start_heading_spread_rad)

        # Patrol loops: K sectors of a ring around the defended zone, random rotation.
        theta = rng.uniform(0, TWO_PI, (m, 1)) + TWO_PI * np.arange(k) / k + rng.uniform(-0.15, 0.15, (m, k))
        radius = rng.uniform(*c.patrol_ring_m, (m, k))
        corner_r = radius[..., None] + c.patrol_depth_m * np.array([-1.0, -1.0, 1.0, 1.0])
        corner_a = theta[..., None] + c.patrol_arc_rad * np.array([-1.0, 1.0, 1.0, -1.0])
        reverse = rng.random((m, k)) < 0.5
        corner_a = np.where(reverse[..., None], corner_a[..., ::-1], corner_a)
        corner_r = np.where(reverse[..., None], corner_r[..., ::-1], corner_r)
        wps = centre[:, None, None, :] + corner_r[..., None] * np.stack([np.cos(corner_a), np.sin(corner_a)], -1)
        wps = np.clip(wps, 200.0, c.area_m - 200.0)  # (m, K, 4, 2)
        wp_idx = rng.integers(0, 4, (m, k))
        prev_wp = np.take_along_axis(wps, ((wp_idx - 1) % 4)[..., None, None], axis=2)[:, :, 0]
        next_wp = np.take_along_axis(wps, wp_idx[..., None, None], axis=2)[:, :, 0]
        h_pos = prev_wp + rng.random((m, k, 1)) * (next_wp - prev_wp)
        leg = next_wp - h_pos
        leg /= np.maximum(np.linalg.norm(leg, axis=-1, keepdims=True), 1e-9)
        self._wp[:, idx] = wps.transpose(1, 0, 2, 3)
        self._wp_idx[:, idx] = wp_idx.T
        self._wp_n[:, idx] = next_wp[..., 0].T
        self._wp_e[:, idx] = next_wp[..., 1].T
        self._hn[:, idx] = h_pos[..., 0].T
        self._he[:, idx] = h_pos[..., 1].T
        self._dn[:, idx] = leg[..., 0].T
        self._de[:, idx] = leg[..., 1].T
        self._mode[:, idx] = PATROL
        self._lost_s[:, idx] = 0.0
        self._seen[:, :, idx] = 0.0

        self.t_s[idx] = 0.0
        self.steps[idx] = 0
        self.prev_dist[idx] = np.linalg.norm(self.target[idx] - start, axis=1)
        self.prev_exposed[idx] = False
        self.attack_time_s[idx] = 0.0
        self.exposure_time_s[idx] = 0.0
        self.exposure_events[idx] = 0
        self.path_length_m[idx] = 0.0
        self.outcome[idx] = RUNNING
        self._update_d2(idx)
        self._measure(idx)

    def set_hostiles(self, pos: np.ndarray, heading_rad: np.ndarray) -> None:
        """Place every hostile (scripted scenarios and tests): ``pos (N, K, 2)``, ``heading (N, K)``.

        Hostiles restart in PATROL towards their current waypoint; measurements are redrawn.
        """
        pos = np.asarray(pos, dtype=float).reshape(self.n, self.k, 2)
        heading = np.asarray(heading_rad, dtype=float).reshape(self.n, self.k)
        self._hn[:] = pos[..., 0].T
        self._he[:] = pos[..., 1].T
        self._dn[:] = np.cos(heading).T
        self._de[:] = np.sin(heading).T
        self._mode[:] = PATROL
        self._lost_s[:] = 0.0
        self._update_d2()
        self._measure(None)

    # ------------------------------------------------------------------------------------
    # stepping
    # ------------------------------------------------------------------------------------
    def step(self, commands: np.ndarray) -> RewardTerms:
        """Advance every world one decision step under ``commands`` ``(N, 2)`` = (a, w).

        ``a`` is the longitudinal acceleration (m/s^2), ``w`` the turn rate (rad/s, positive
        turns clockwise seen from above, i.e. towards east when heading north). Worlds whose
        episode already ended are stepped too (their outcome stays); callers reset them.
        """
        commands = np.asarray(commands, dtype=float)
        if commands.shape != (self.n, 2):
            raise ConfigError(f"World.step: commands must have shape ({self.n}, 2), got {commands.shape}")
        finite = np.isfinite(commands).all(axis=1)
        if not finite.all():
            raise ConfigError(f"World.step: non-finite command in world(s) {np.flatnonzero(~finite)[:10].tolist()}")
        c = self.config
        h = c.dt_s / c.substeps
        for _ in range(c.substeps):
            self.pos, self.speed, self.heading = step_friendly(
                c, self.pos, self.speed, self.heading, commands[:, 0], commands[:, 1], h
            )
            self._advance_hostiles(h)
        self.path_length_m += self.speed * c.dt_s
        return self._score(c.dt_s)

    def step_external(self, pos: np.ndarray, speed: np.ndarray, heading: np.ndarray, dt_s: float) -> RewardTerms:
        """Advance the worlds ``dt_s`` with the friendly state set from outside.

        For vehicles with their own dynamics (``sim_vehicle``): the friendly is placed at
        ``pos`` with ``speed``/``heading`` (arrays ``(N, 2)``, ``(N,)``, ``(N,)``), then the
        hostiles move, and the step is scored like :meth:`step`.
        """
        if not dt_s > 0:
            raise ConfigError(f"World.step_external: dt_s must be positive, got {dt_s}")
        pos = np.asarray(pos, dtype=float).reshape(self.n, 2)
        speed = np.asarray(speed, dtype=float).reshape(self.n)
        heading = np.asarray(heading, dtype=float).reshape(self.n)
        if not (np.isfinite(pos).all() and np.isfinite(speed).all() and np.isfinite(heading).all()):
            raise ConfigError("World.step_external: non-finite friendly state")
        moved = np.linalg.norm(pos - self.pos, axis=1)
        self.pos = pos.copy()
        self.speed = speed.copy()
        self.heading = wrap_angle(heading)
        n_sub = max(1, int(np.ceil(dt_s / (self.config.dt_s / self.config.substeps) - 1e-9)))
        for _ in range(n_sub):
            self._advance_hostiles(dt_s / n_sub)
        self.path_length_m += moved
        return self._score(dt_s)

    def _advance_hostiles(self, h: float) -> None:
        """Mode switching, aim point, turn-rate-limited steering and motion, for ``h`` seconds.

        Steering and motion are dense over all (K, N) hostiles, written into preallocated
        scratch arrays (``out=``) because temporaries cost as much as the arithmetic here;
        mode logic and aim points are computed only for the few hostiles that are not simply
        patrolling (sparse flat indices).
        """
        c, f32 = self.config, np.float32
        rn, re, d2, an, ae, t1, t2, inv, un, ue, new_n, new_e = self._scratch
        fn, fe = self.pos[:, 0].astype(f32), self.pos[:, 1].astype(f32)  # (N,), broadcast over (K, N)
        np.subtract(fn, self._hn, out=rn)  # friendly relative to each hostile
        np.subtract(fe, self._he, out=re)
        np.multiply(rn, rn, out=d2)
        d2 += np.multiply(re, re, out=t1)
        sees = np.less(d2, f32(c.detect_radius_m**2), out=self._mask_a)
        np.copyto(an, self._wp_n)  # aim points: patrolling hostiles aim at their waypoint
        np.copyto(ae, self._wp_e)

        active = np.flatnonzero(sees | (self._mode != PATROL))  # flat (K, N) indices: cheaper than nonzero
        if active.size:
            ki, wi = np.divmod(active, self.n)
            seen = sees.ravel()[active]
            # Modes: seeing -> intercept; lost contact -> search; searched give_up_s -> patrol.
            lost_s = np.where(seen, f32(0.0), self._lost_s.ravel()[active] + f32(h))
            search = ~seen & (lost_s <= c.give_up_s)
            self._lost_s.ravel()[active] = lost_s * search
            self._mode.ravel()[active] = INTERCEPT * seen + SEARCH * search
            # Lead pursuit of the friendly, or fly to the dead-reckoned last sighting.
            f_vn = (self.speed[wi] * np.cos(self.heading[wi])).astype(f32)
            f_ve = (self.speed[wi] * np.sin(self.heading[wi])).astype(f32)
            ws = wi[seen]
            self._seen.reshape(4, -1)[:, active[seen]] = np.stack([fn[ws], fe[ws], f_vn[seen], f_ve[seen]])
            lead_s = np.minimum(
                np.sqrt(d2.ravel()[active]) * f32(1.0 / c.hostile_speed_m_s), f32(c.intercept_lead_max_s)
            )
            dr_s = np.minimum(lost_s, f32(c.intercept_lead_max_s))
            last = self._seen.reshape(4, -1)[:, active]
            chase = seen | search
            flat_n, flat_e = an.ravel(), ae.ravel()
            flat_n[active] = np.where(
                chase, np.where(seen, fn[wi] + f_vn * lead_s, last[0] + last[2] * dr_s), flat_n[active]
            )
            flat_e[active] = np.where(
                chase, np.where(seen, fe[wi] + f_ve * lead_s, last[1] + last[3] * dr_s), flat_e[active]
            )

        # Steering: turn the unit heading vector towards the aim, by at most w_max * h.
        tn, te = np.subtract(an, self._hn, out=an), np.subtract(ae, self._he, out=ae)
        np.multiply(tn, tn, out=inv)
        inv += np.multiply(te, te, out=t1)
        np.sqrt(inv, out=inv)
        np.maximum(inv, f32(1e-6), out=inv)
        np.divide(f32(1.0), inv, out=inv)
        np.multiply(tn, inv, out=un)
        np.multiply(te, inv, out=ue)
        dn, de = self._dn, self._de
        max_turn = c.hostile_w_max_rad_s * h
        cos_m, sin_m = f32(np.cos(max_turn)), f32(np.sin(max_turn))
        np.multiply(dn, un, out=t1)
        t1 += np.multiply(de, ue, out=t2)
        within = np.greater_equal(t1, cos_m, out=self._mask_b)
        np.multiply(dn, ue, out=t1)
        t1 -= np.multiply(de, un, out=t2)
        s = np.copysign(sin_m, t1, out=t1)  # > 0: turn clockwise (towards east); branch-free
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
        self._dn, self._scratch[10] = new_n, dn
        self._de, self._scratch[11] = new_e, de
        step_m = f32(c.hostile_speed_m_s * h)
        self._hn += np.multiply(new_n, step_m, out=t1)
        self._he += np.multiply(new_e, step_m, out=t2)

        np.subtract(self._wp_n, self._hn, out=t1)
        np.subtract(self._wp_e, self._he, out=t2)
        np.multiply(t1, t1, out=t1)
        t1 += np.multiply(t2, t2, out=t2)
        near = np.less(t1, f32(c.waypoint_radius_m**2), out=self._mask_a)
        reached = np.flatnonzero(near & (self._mode == PATROL))
        if reached.size:
            ki, wi = np.divmod(reached, self.n)
            self._wp_idx[ki, wi] = (self._wp_idx[ki, wi] + 1) % 4
            nxt = self._wp[ki, wi, self._wp_idx[ki, wi]]
            self._wp_n[ki, wi] = nxt[:, 0]
            self._wp_e[ki, wi] = nxt[:, 1]

    def _relocate_targets(self, dt_s: float) -> None:
        c = self.config
        if c.relocate_mean_interval_s <= 0:
            return
        move = self.rng.random(self.n) < -np.expm1(-dt_s / c.relocate_mean_interval_s)
        if not move.any():
            return
        m = int(move.sum())
        r = c.relocate_radius_m * np.sqrt(self.rng.random(m))
        ang = self.rng.uniform(0, TWO_PI, m)
        self.target[move] = self.centre[move] + np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
        self.prev_dist[move] = np.linalg.norm(self.target[move] - self.pos[move], axis=1)

    def _update_d2(self, idx: np.ndarray | None = None) -> None:
        """Squared friendly-hostile distances, for all worlds or the worlds ``idx``."""
        if idx is None:
            rn = self._hn - self.pos[:, 0].astype(np.float32)
            re = self._he - self.pos[:, 1].astype(np.float32)
            self._d2 = rn * rn + re * re
        else:
            rn = self._hn[:, idx] - self.pos[idx, 0].astype(np.float32)
            re = self._he[:, idx] - self.pos[idx, 1].astype(np.float32)
            self._d2[:, idx] = rn * rn + re * re

    def _score(self, dt_s: float) -> RewardTerms:
        c = self.config
        self.t_s += dt_s
        self.steps += 1
        self._update_d2()
        d2_min = self._d2.min(axis=0)
        exposed = d2_min < c.detect_radius_m**2
        attacked = d2_min < c.attack_radius_m**2
        self.attack_time_s += dt_s * attacked
        self.exposure_time_s += dt_s * exposed
        self.exposure_events += exposed & ~self.prev_exposed
        self.prev_exposed = exposed

        self._relocate_targets(dt_s)
        to_t = self.target - self.pos
        dist = np.sqrt(to_t[:, 0] ** 2 + to_t[:, 1] ** 2)
        progress = self.prev_dist - dist
        self.prev_dist = dist

        pn, pe = self.pos[:, 0], self.pos[:, 1]
        out = (pn < 0) | (pe < 0) | (pn > c.area_m) | (pe > c.area_m)
        fail = self.attack_time_s > c.t_safe_s
        success = dist < c.success_radius_m
        # Failures take precedence over success on the same step (conservative).
        outcome = np.select(
            [out, fail, success, self.steps >= c.max_steps], [OUT_OF_AREA, SHOT_DOWN, SUCCESS, TIMEOUT], RUNNING
        )
        self.outcome = np.where(self.outcome == RUNNING, outcome, self.outcome).astype(np.int8)
        self._measure(None)
        return RewardTerms(
            progress_m=progress,
            goal=(success & ~out & ~fail).astype(float),
            threat=exposed.astype(float),
            out=out.astype(float),
            fail=fail.astype(float),
        )

    # ------------------------------------------------------------------------------------
    # sensing and observations
    # ------------------------------------------------------------------------------------
    def _measure(self, idx: np.ndarray | None) -> None:
        """Draw noisy measurements from ``_d2`` for the worlds ``idx`` (all if None).

        Works on flat ``(K * N)`` indices of the measured hostiles, which are few.
        """
        c, n = self.config, self.n
        r2 = np.float32(c.sensor_range_m**2)
        if idx is None:
            self._visible = self._d2 < r2
            self._measured = np.ones_like(self._visible) if self.measure_all else self._visible.copy()
            flat = np.flatnonzero(self._measured)
        else:
            sub = self._d2[:, idx] < r2
            self._visible[:, idx] = sub
            taken = np.ones_like(sub) if self.measure_all else sub
            self._measured[:, idx] = taken
            kk, jj = np.nonzero(taken)
            flat = kk * n + idx[jj]
        if not flat.size:
            return
        noise = self.rng.standard_normal((4, flat.size), dtype=np.float32)
        v = np.float32(c.hostile_speed_m_s)
        sp, sv = np.float32(c.pos_noise_m), np.float32(c.vel_noise_m_s)
        meas = self._meas.reshape(4, -1)
        meas[0, flat] = self._hn.ravel()[flat] + sp * noise[0]
        meas[1, flat] = self._he.ravel()[flat] + sp * noise[1]
        meas[2, flat] = v * self._dn.ravel()[flat] + sv * noise[2]
        meas[3, flat] = v * self._de.ravel()[flat] + sv * noise[3]

    @staticmethod
    def obs_size(config: ScenarioConfig) -> int:
        """Length of the flat observation for ``config``."""
        return ObservationLayout.for_scenario(config).size

    def decision_input(self, rows: np.ndarray | None = None) -> DecisionInput:
        """What a method sees in every world (or the worlds ``rows``): own state, target, and the
        measured hostiles inside sensor range, each in its own slot (slot k = hostile k)."""
        sel = slice(None) if rows is None else rows
        k = self.k
        visible = self._visible[:, sel].T
        n = visible.shape[0]
        h_pos = np.zeros((n, k, 2))
        h_vel = np.zeros((n, k, 2))
        wi, ki = np.nonzero(visible)
        if wi.size:
            cols = self._meas[:, :, sel][:, ki, wi]  # (4, M): north, east, vn, ve
            h_pos[wi, ki] = cols[:2].T
            h_vel[wi, ki] = cols[2:].T
        speed, heading = self.speed[sel], self.heading[sel]
        return DecisionInput(
            t_s=self.t_s[sel].copy(),
            pos_m=self.pos[sel].copy(),
            vel_m_s=speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1),
            speed_m_s=speed.copy(),
            heading_rad=heading.copy(),
            target_m=self.target[sel].copy(),
            attack_time_s=self.attack_time_s[sel].copy(),
            hostile_id=np.broadcast_to(np.arange(k, dtype=np.int64), (n, k)).copy(),
            hostile_valid=visible.copy(),
            hostile_pos_m=h_pos,
            hostile_vel_m_s=h_vel,
        )

    def observe(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The flat, normalised observation (:meth:`ObservationLayout.encode` of :meth:`decision_input`).

        ``(N, size)`` for all worlds, or ``(len(rows), size)`` for the given row indices.
        """
        return self.layout.encode(self.decision_input(rows))

    def episode_stats(self, mask: np.ndarray | None = None) -> EpisodeStats:
        """Statistics of the current episodes (copies), for the worlds where ``mask`` is true."""
        sel = self._all if mask is None else mask
        return EpisodeStats(
            outcome=self.outcome[sel].copy(),
            time_s=self.t_s[sel].copy(),
            exposure_events=self.exposure_events[sel].copy(),
            exposure_time_s=self.exposure_time_s[sel].copy(),
            attack_time_s=self.attack_time_s[sel].copy(),
            path_length_m=self.path_length_m[sel].copy(),
        )

    @property
    def done(self) -> np.ndarray:
        """True where the episode has ended (any outcome but running)."""
        return self.outcome != RUNNING
