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
from icsrl_mav.scenario import ScenarioConfig

TWO_PI = 2.0 * np.pi

# Episode outcome codes (``World.outcome``); index into OUTCOMES for names.
RUNNING, SUCCESS, SHOT_DOWN, OUT_OF_AREA, TIMEOUT = range(5)
OUTCOMES = ("running", "success", "shot_down", "out_of_area", "timeout")

# Hostile behaviour modes.
PATROL, INTERCEPT, SEARCH = range(3)

# Per-hostile observation slot: [visible, rel_north, rel_east, vel_north, vel_east, range].
HOSTILE_FEATURES = ("visible", "rel_north", "rel_east", "vel_north", "vel_east", "range")
OWN_FEATURES = (
    "own_north",  # north_m / area_m
    "own_east",  # east_m / area_m
    "speed",  # speed / v_max
    "cos_heading",
    "sin_heading",
    "target_rel_north",  # (target - own) north / area_m
    "target_rel_east",  # (target - own) east / area_m
    "target_range",  # distance to target / area_m
    "cos_target_bearing",  # cos(bearing to target - heading)
    "sin_target_bearing",  # sin(bearing to target - heading)
    "attack_time",  # accumulated time under attack / t_safe
    "elapsed",  # elapsed time / time_limit
)


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi, pi)."""
    return (angle_rad + np.pi) % TWO_PI - np.pi


@dataclass(frozen=True)
class ObservationLayout:
    """Where each feature sits in the flat observation vector.

    Own features come first (``OWN_FEATURES``), then ``n_hostiles`` slots of
    ``HOSTILE_FEATURES``. Slots hold the hostiles inside sensor range, nearest first;
    unused slots are all zero (``visible = 0``). Hostile positions are relative to the
    friendly and divided by the sensor range, velocities divided by the hostile speed,
    range divided by the sensor range. All features are measured (with sensor noise).
    """

    n_hostiles: int

    @property
    def n_own(self) -> int:
        return len(OWN_FEATURES)

    @property
    def size(self) -> int:
        return self.n_own + self.n_hostiles * len(HOSTILE_FEATURES)

    def names(self) -> list[str]:
        """One name per index, e.g. ``hostile2.rel_east``."""
        slots = [f"hostile{j}.{f}" for j in range(self.n_hostiles) for f in HOSTILE_FEATURES]
        return list(OWN_FEATURES) + slots

    def index(self, name: str) -> int:
        return self.names().index(name)

    def hostile_block(self, obs: np.ndarray) -> np.ndarray:
        """View ``obs[..., own:]`` as ``(..., n_hostiles, len(HOSTILE_FEATURES))``."""
        return obs[..., self.n_own :].reshape(*obs.shape[:-1], self.n_hostiles, len(HOSTILE_FEATURES))

    def to_dict(self) -> dict[str, object]:
        return {"n_hostiles": self.n_hostiles, "names": self.names()}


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
    """

    def __init__(self, config: ScenarioConfig, n: int = 1, seed: int | None = None) -> None:
        if n < 1:
            raise ConfigError(f"World: n must be >= 1, got {n}")
        self.config = config
        self.n = n
        self.k = config.n_hostiles
        self.layout = ObservationLayout(config.n_hostiles)
        self.rng = np.random.default_rng(seed)
        n, k = self.n, self.k
        self.pos = np.zeros((n, 2))
        self.speed = np.zeros(n)
        self.heading = np.zeros(n)
        self.target = np.zeros((n, 2))
        self.centre = np.zeros((n, 2))
        self.h_pos = np.zeros((n, k, 2))
        self.h_heading = np.zeros((n, k))
        self.h_mode = np.zeros((n, k), dtype=np.int8)
        self.h_waypoints = np.zeros((n, k, 4, 2))
        self.h_wp_idx = np.zeros((n, k), dtype=np.int64)
        self.h_seen_pos = np.zeros((n, k, 2))
        self.h_seen_vel = np.zeros((n, k, 2))
        self.h_lost_s = np.zeros((n, k))
        self.t_s = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.prev_dist = np.zeros(n)
        self.prev_exposed = np.zeros(n, dtype=bool)
        self.attack_time_s = np.zeros(n)
        self.exposure_time_s = np.zeros(n)
        self.exposure_events = np.zeros(n, dtype=np.int64)
        self.path_length_m = np.zeros(n)
        self.outcome = np.zeros(n, dtype=np.int8)
        self.meas_pos = np.zeros((n, k, 2))
        self.meas_vel = np.zeros((n, k, 2))
        self.visible = np.zeros((n, k), dtype=bool)
        self._all = np.ones(n, dtype=bool)
        self.reset()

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
        wps = np.clip(wps, 200.0, c.area_m - 200.0)
        wp_idx = rng.integers(0, 4, (m, k))
        prev_wp = np.take_along_axis(wps, ((wp_idx - 1) % 4)[..., None, None], axis=2)[:, :, 0]
        next_wp = np.take_along_axis(wps, wp_idx[..., None, None], axis=2)[:, :, 0]
        frac = rng.random((m, k, 1))
        h_pos = prev_wp + frac * (next_wp - prev_wp)
        leg = next_wp - h_pos
        self.h_waypoints[idx] = wps
        self.h_wp_idx[idx] = wp_idx
        self.h_pos[idx] = h_pos
        self.h_heading[idx] = np.arctan2(leg[..., 1], leg[..., 0])
        self.h_mode[idx] = PATROL
        self.h_seen_pos[idx] = 0.0
        self.h_seen_vel[idx] = 0.0
        self.h_lost_s[idx] = 0.0

        self.t_s[idx] = 0.0
        self.steps[idx] = 0
        self.prev_dist[idx] = np.linalg.norm(self.target[idx] - start, axis=1)
        self.prev_exposed[idx] = False
        self.attack_time_s[idx] = 0.0
        self.exposure_time_s[idx] = 0.0
        self.exposure_events[idx] = 0
        self.path_length_m[idx] = 0.0
        self.outcome[idx] = RUNNING
        self._measure(idx)

    # ------------------------------------------------------------------------------------
    # stepping
    # ------------------------------------------------------------------------------------
    def clip_command(self, accel_m_s2: np.ndarray, turn_rate_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the acceleration and turn-rate limits (Eq. 6) for the current speeds."""
        c = self.config
        a = np.clip(accel_m_s2, -c.a_max_m_s2, c.a_max_m_s2)
        w_lim = np.minimum(c.w_max_rad_s, c.lat_acc_max_m_s2 / np.maximum(self.speed, 1e-6))
        w = np.clip(turn_rate_rad_s, -w_lim, w_lim)
        return a, w

    def step(self, commands: np.ndarray) -> RewardTerms:
        """Advance every world one decision step under ``commands`` ``(N, 2)`` = (a, w).

        ``a`` is the longitudinal acceleration (m/s^2), ``w`` the turn rate (rad/s, positive
        turns clockwise seen from above, i.e. towards east when heading north). Worlds whose
        episode already ended are stepped too; callers reset them (see ``env.py``).
        """
        commands = np.asarray(commands, dtype=float)
        if commands.shape != (self.n, 2):
            raise ConfigError(f"World.step: commands must have shape ({self.n}, 2), got {commands.shape}")
        if not np.isfinite(commands).all():
            bad = np.flatnonzero(~np.isfinite(commands).all(axis=1))
            raise ConfigError(f"World.step: non-finite command in world(s) {bad[:10].tolist()}")
        a, w = self.clip_command(commands[:, 0], commands[:, 1])
        c = self.config
        h = c.dt_s / c.substeps
        for _ in range(c.substeps):
            self.speed = np.clip(self.speed + a * h, c.v_min_m_s, c.v_max_m_s)
            self.heading = wrap_angle(self.heading + w * h)
            self.pos += (self.speed * h)[:, None] * np.stack([np.cos(self.heading), np.sin(self.heading)], 1)
            self._advance_hostiles(h)
        self.path_length_m += self.speed * c.dt_s
        return self._score()

    def step_external(self, pos: np.ndarray, speed: np.ndarray, heading: np.ndarray, dt_s: float) -> RewardTerms:
        """Advance the worlds ``dt_s`` with the friendly state set from outside.

        For vehicles with their own dynamics (``sim_vehicle``): the friendly is placed at
        ``pos`` with ``speed``/``heading`` (arrays ``(N, 2)``, ``(N,)``, ``(N,)``), then the
        hostiles move, and the step is scored like :meth:`step`.
        """
        if dt_s <= 0:
            raise ConfigError(f"World.step_external: dt_s must be positive, got {dt_s}")
        pos = np.asarray(pos, dtype=float).reshape(self.n, 2)
        moved = np.linalg.norm(pos - self.pos, axis=1)
        self.pos = pos.copy()
        self.speed = np.asarray(speed, dtype=float).reshape(self.n).copy()
        self.heading = wrap_angle(np.asarray(heading, dtype=float).reshape(self.n))
        n_sub = max(1, int(np.ceil(dt_s / (self.config.dt_s / self.config.substeps))))
        for _ in range(n_sub):
            self._advance_hostiles(dt_s / n_sub)
        self.path_length_m += moved
        return self._score(dt_s)

    def _advance_hostiles(self, h: float) -> None:
        c = self.config
        rel = self.pos[:, None, :] - self.h_pos  # (N, K, 2) friendly relative to hostile
        dist = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
        sees = dist < c.detect_radius_m
        vel = (self.speed[:, None] * np.stack([np.cos(self.heading), np.sin(self.heading)], 1))[:, None, :]

        lost = (self.h_mode == INTERCEPT) & ~sees
        self.h_lost_s = np.where(sees, 0.0, np.where(self.h_mode == SEARCH, self.h_lost_s + h, 0.0))
        self.h_mode = np.where(sees, INTERCEPT, np.where(lost, SEARCH, self.h_mode)).astype(np.int8)
        self.h_seen_pos = np.where(sees[..., None], self.pos[:, None, :], self.h_seen_pos)
        self.h_seen_vel = np.where(sees[..., None], vel, self.h_seen_vel)
        self.h_mode = np.where((self.h_mode == SEARCH) & (self.h_lost_s > c.give_up_s), PATROL, self.h_mode).astype(
            np.int8
        )

        lead_s = np.minimum(dist / c.hostile_speed_m_s, c.intercept_lead_max_s)[..., None]
        aim_intercept = self.pos[:, None, :] + vel * lead_s
        aim_search = self.h_seen_pos + self.h_seen_vel * np.minimum(self.h_lost_s, c.intercept_lead_max_s)[..., None]
        aim_patrol = np.take_along_axis(self.h_waypoints, self.h_wp_idx[..., None, None], axis=2)[:, :, 0]
        mode = self.h_mode[..., None]
        aim = np.where(mode == INTERCEPT, aim_intercept, np.where(mode == SEARCH, aim_search, aim_patrol))

        to_aim = aim - self.h_pos
        desired = np.arctan2(to_aim[..., 1], to_aim[..., 0])
        turn = np.clip(wrap_angle(desired - self.h_heading), -c.hostile_w_max_rad_s * h, c.hostile_w_max_rad_s * h)
        self.h_heading = wrap_angle(self.h_heading + turn)
        step = c.hostile_speed_m_s * h
        self.h_pos = self.h_pos + step * np.stack([np.cos(self.h_heading), np.sin(self.h_heading)], -1)

        to_wp = aim_patrol - self.h_pos
        reached = (self.h_mode == PATROL) & (to_wp[..., 0] ** 2 + to_wp[..., 1] ** 2 < c.waypoint_radius_m**2)
        self.h_wp_idx = np.where(reached, (self.h_wp_idx + 1) % 4, self.h_wp_idx)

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

    def _score(self, dt_s: float | None = None) -> RewardTerms:
        c = self.config
        dt_s = c.dt_s if dt_s is None else dt_s
        self.t_s += dt_s
        self.steps += 1
        rel = self.h_pos - self.pos[:, None, :]
        dist_h = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
        d_min = dist_h.min(axis=1)
        exposed = d_min < c.detect_radius_m
        attacked = d_min < c.attack_radius_m
        self.attack_time_s += dt_s * attacked
        self.exposure_time_s += dt_s * exposed
        self.exposure_events += exposed & ~self.prev_exposed
        self.prev_exposed = exposed

        self._relocate_targets(dt_s)
        dist = np.linalg.norm(self.target - self.pos, axis=1)
        progress = self.prev_dist - dist
        self.prev_dist = dist

        out = (self.pos < 0).any(axis=1) | (self.pos > c.area_m).any(axis=1)
        fail = self.attack_time_s > c.t_safe_s
        success = dist < c.success_radius_m
        timeout = self.steps >= c.max_steps
        # Failures take precedence over success on the same step (conservative).
        outcome = np.where(
            out, OUT_OF_AREA, np.where(fail, SHOT_DOWN, np.where(success, SUCCESS, np.where(timeout, TIMEOUT, RUNNING)))
        )
        self.outcome = np.where(self.outcome == RUNNING, outcome, self.outcome).astype(np.int8)
        goal = success & ~out & ~fail
        self._measure(None, rel, dist_h)
        return RewardTerms(
            progress_m=progress,
            goal=goal.astype(float),
            threat=exposed.astype(float),
            out=out.astype(float),
            fail=fail.astype(float),
        )

    # ------------------------------------------------------------------------------------
    # sensing and observations
    # ------------------------------------------------------------------------------------
    def hostile_velocity(self) -> np.ndarray:
        """True hostile velocities ``(N, K, 2)`` [vn, ve] in m/s."""
        return self.config.hostile_speed_m_s * np.stack([np.cos(self.h_heading), np.sin(self.h_heading)], -1)

    def _measure(self, idx: np.ndarray | None, rel: np.ndarray | None = None, dist: np.ndarray | None = None) -> None:
        """Draw noisy measurements of the hostiles; ``visible`` marks those in sensor range."""
        c = self.config
        sel = slice(None) if idx is None else idx
        h_pos = self.h_pos[sel]
        if dist is None:
            rel = h_pos - self.pos[sel][:, None, :]
            dist = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
        m = h_pos.shape[0]
        noise = self.rng.standard_normal((m, self.k, 4), dtype=np.float32)
        self.meas_pos[sel] = h_pos + c.pos_noise_m * noise[..., :2]
        self.meas_vel[sel] = self.hostile_velocity()[sel] + c.vel_noise_m_s * noise[..., 2:]
        self.visible[sel] = dist < c.sensor_range_m

    def observe(self) -> np.ndarray:
        """The flat, normalised observation ``(N, layout.size)`` (see :class:`ObservationLayout`)."""
        c = self.config
        n, k = self.n, self.k
        obs = np.zeros((n, self.layout.size), dtype=np.float32)
        cos_h, sin_h = np.cos(self.heading), np.sin(self.heading)
        to_t = self.target - self.pos
        d_t = np.sqrt(to_t[:, 0] ** 2 + to_t[:, 1] ** 2)
        brg = np.arctan2(to_t[:, 1], to_t[:, 0]) - self.heading
        obs[:, 0:2] = self.pos / c.area_m
        obs[:, 2] = self.speed / c.v_max_m_s
        obs[:, 3] = cos_h
        obs[:, 4] = sin_h
        obs[:, 5:7] = to_t / c.area_m
        obs[:, 7] = d_t / c.area_m
        obs[:, 8] = np.cos(brg)
        obs[:, 9] = np.sin(brg)
        obs[:, 10] = self.attack_time_s / max(c.t_safe_s, 1e-9)
        obs[:, 11] = self.t_s / c.time_limit_s

        rel = self.meas_pos - self.pos[:, None, :]
        rng_m = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
        order = np.argsort(np.where(self.visible, rng_m, np.inf), axis=1, kind="stable")
        vis = np.take_along_axis(self.visible, order, 1)
        feats = np.empty((n, k, 6), dtype=np.float32)
        feats[..., 0] = 1.0
        feats[..., 1:3] = np.take_along_axis(rel, order[..., None], 1) / c.sensor_range_m
        feats[..., 3:5] = np.take_along_axis(self.meas_vel, order[..., None], 1) / c.hostile_speed_m_s
        feats[..., 5] = np.take_along_axis(rng_m, order, 1) / c.sensor_range_m
        feats *= vis[..., None]
        obs[:, self.layout.n_own :] = feats.reshape(n, -1)
        return obs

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
