"""The :class:`World` facade: N worlds of one scenario, composed from the parts of this package.

A decision step (:meth:`World.step`) runs, for each physics sub-step, the friendly's kinematics
(:mod:`.kinematics`) and then the hostile kernel against the friendly's new state
(:mod:`.hostiles`); then it scores the step once (:mod:`.scoring`, with the dynamic target's
relocation from :mod:`.target` before the distance to the target is taken) and draws the next
measurements (:mod:`.sensing`). :meth:`World.reset` draws new episodes (:mod:`.spawn`) for the
worlds in a mask. The facade owns the friendly and episode state as public ``(N,)`` float64
arrays that callers (the envs, ``sim_vehicle``, the referee, tests) read and may write, and
offers world-major ``(N, K, ...)`` views of the hostile-major float32 state of the parts.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.observation import DecisionInput, ObservationLayout
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world.hostiles import HOSTILE_DTYPE, Hostiles
from icsrl_mav.world.kinematics import row_norm, step_friendly_trig, wrap_angle
from icsrl_mav.world.scoring import (
    RUNNING,
    EpisodeStats,
    RewardTerms,
    accumulate_exposure,
    outside_area,
    reward_terms,
    settle_outcomes,
)
from icsrl_mav.world.sensing import Sensor
from icsrl_mav.world.spawn import draw_spawn
from icsrl_mav.world.target import draw_relocations

SUBSTEP_TOLERANCE = 1e-9
"""Ours: :meth:`World.step_external` uses ``ceil(dt / physics_step - this)`` sub-steps, so a
``dt`` that is a whole number of physics steps is not rounded up by floating-point error."""


class World:
    """``n`` independent worlds of one scenario, stepped together.

    Randomness (spawn, sensor noise, target relocation) comes from one generator seeded
    by ``seed``: the same seed and the same commands give the same trajectories.

    Friendly state is float64 ``(N,)``/``(N, 2)``. Hostile state is kept hostile-major,
    ``(K, N)`` float32 component arrays in :class:`~icsrl_mav.world.hostiles.Hostiles`
    (position, unit heading vector): reductions over hostiles then run along contiguous rows,
    which with float32 and no trigonometry in the loop makes a step several times faster. The
    public views ``h_pos``, ``h_heading``, ``h_mode``, ``hostile_velocity()``, ``meas_pos``,
    ``meas_vel`` and ``visible`` are world-major ``(N, K, ...)`` new arrays.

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
        layout: ObservationLayout | None = None,
    ) -> None:
        if n < 1:
            raise ConfigError(f"World: n must be >= 1, got {n}")
        if layout is not None and layout.n_hostiles != config.n_hostiles:
            raise ConfigError(f"World: layout has {layout.n_hostiles} hostile slots, scenario {config.n_hostiles}")
        self.config = config
        self.n = n
        self.k = config.n_hostiles
        self.layout = layout or ObservationLayout.for_scenario(config)
        """What :meth:`observe` encodes with: the scenario's own layout unless one is given."""
        self.rng = np.random.default_rng(seed)
        self.measure_all = measure_all
        self._hostiles = Hostiles(config, n)
        self._sensor = Sensor(config, n, measure_all=measure_all)
        # The sensor writes its arrays in place, so these stay valid (decision_input reads them).
        self._visible = self._sensor.visible
        self._meas = self._sensor.meas
        self._d2 = np.zeros((self.k, n), HOSTILE_DTYPE)  # squared friendly-hostile distance at the last score
        self.pos = np.zeros((n, 2))
        self.speed = np.zeros(n)
        self.heading = np.zeros(n)
        self.target = np.zeros((n, 2))
        self.centre = np.zeros((n, 2))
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
        self._hostile_id = np.broadcast_to(np.arange(self.k, dtype=np.int64), (n, self.k))  # read-only
        self._observe_buffers = (np.zeros((2, n * self.k, 2)), np.zeros(n * self.k, bool), np.empty(0, np.int64))
        """:meth:`observe`'s hostile positions/velocities, valid mask, and the slots its last call filled."""
        self._trig: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        """(heading, cos, sin) of the last :meth:`step`'s friendly move; see :meth:`_heading_trig`."""
        self.reset()

    # ------------------------------------------------------------------------------------
    # public world-major views (new arrays)
    # ------------------------------------------------------------------------------------
    @property
    def h_pos(self) -> np.ndarray:
        """True hostile positions ``(N, K, 2)`` [north_m, east_m]."""
        h = self._hostiles
        return np.stack([h.north_m.T, h.east_m.T], axis=-1).astype(float)

    @property
    def h_heading(self) -> np.ndarray:
        """True hostile headings ``(N, K)``, radians from north, clockwise."""
        h = self._hostiles
        return np.arctan2(h.dir_east.T, h.dir_north.T).astype(float)

    @property
    def h_mode(self) -> np.ndarray:
        """Hostile behaviour ``(N, K)``: PATROL, INTERCEPT or SEARCH."""
        return self._hostiles.mode.T.copy()

    @property
    def h_waypoints(self) -> np.ndarray:
        """Patrol loop corners ``(N, K, N_LOOP_CORNERS, 2)`` [north_m, east_m], in flying order."""
        return self._hostiles.waypoints.transpose(1, 0, 2, 3).astype(float)

    def hostile_velocity(self) -> np.ndarray:
        """True hostile velocities ``(N, K, 2)`` [vn_m_s, ve_m_s]."""
        h, v = self._hostiles, self.config.hostile_speed_m_s
        return (v * np.stack([h.dir_north.T, h.dir_east.T], axis=-1)).astype(float)

    @property
    def visible(self) -> np.ndarray:
        """``(N, K)``: hostile inside the friendly's sensor range at the last step."""
        return self._visible.T.copy()

    @property
    def meas_pos(self) -> np.ndarray:
        """Measured hostile positions ``(N, K, 2)`` [north_m, east_m]; NaN where not measured."""
        return self._sensor.measured_pair(0)

    @property
    def meas_vel(self) -> np.ndarray:
        """Measured hostile velocities ``(N, K, 2)`` [vn_m_s, ve_m_s]; NaN where not measured."""
        return self._sensor.measured_pair(2)

    # ------------------------------------------------------------------------------------
    # reset / placement
    # ------------------------------------------------------------------------------------
    def reset(self, mask: np.ndarray | None = None) -> None:
        """Spawn new episodes in the worlds where ``mask`` is true (all worlds if None)."""
        idx = np.flatnonzero(self._all if mask is None else mask)
        if idx.size == 0:
            return
        new = draw_spawn(self.config, self.rng, idx.size)
        self.centre[idx] = new.centre_m
        self.target[idx] = new.centre_m
        self.pos[idx] = new.start_m
        self.speed[idx] = self.config.cruise_speed_m_s
        self.heading[idx] = new.start_heading_rad
        self._hostiles.spawn(idx, new.waypoints_m, new.waypoint_index, new.hostile_pos_m, new.hostile_dir)

        self.t_s[idx] = 0.0
        self.steps[idx] = 0
        self.prev_dist[idx] = row_norm(self.target[idx] - new.start_m)
        self.prev_exposed[idx] = False
        self.attack_time_s[idx] = 0.0
        self.exposure_time_s[idx] = 0.0
        self.exposure_events[idx] = 0
        self.path_length_m[idx] = 0.0
        self.outcome[idx] = RUNNING
        self._d2[:, idx] = self._hostiles.squared_distance(self.pos, idx)
        self._sensor.measure(self._d2, self._hostiles, self.rng, idx)

    def set_hostiles(self, pos: np.ndarray, heading_rad: np.ndarray) -> None:
        """Place every hostile (scripted scenarios and tests): ``pos (N, K, 2)``, ``heading (N, K)``.

        Hostiles restart in PATROL towards their current waypoint; measurements are redrawn.
        """
        pos = np.asarray(pos, dtype=float).reshape(self.n, self.k, 2)
        heading = np.asarray(heading_rad, dtype=float).reshape(self.n, self.k)
        self._hostiles.place(pos, heading)
        self._hostiles.squared_distance(self.pos, out=self._d2)
        self._sensor.measure(self._d2, self._hostiles, self.rng)

    # ------------------------------------------------------------------------------------
    # stepping
    # ------------------------------------------------------------------------------------
    def step(self, commands: np.ndarray) -> RewardTerms:
        """Advance every world one decision step under ``commands`` ``(N, 2)`` = (a, w).

        ``a`` is the longitudinal acceleration (m/s^2), ``w`` the turn rate (rad/s, positive
        turns clockwise seen from above, i.e. towards east when heading north). Worlds whose
        episode already ended are stepped too (their outcome stays); callers reset them.
        Raises :class:`InputError` (and changes nothing) for a wrong shape or a non-finite command.
        """
        commands = np.asarray(commands, dtype=float)
        if commands.shape != (self.n, 2):
            raise InputError(f"World.step: commands must have shape ({self.n}, 2), got {commands.shape}")
        if not np.isfinite(commands).all():  # the per-world check only to name the worlds: it is slower
            bad = np.flatnonzero(~np.isfinite(commands).all(axis=1))
            raise InputError(f"World.step: non-finite command in world(s) {bad[:10].tolist()}")
        c = self.config
        h = c.dt_s / c.substeps
        for _ in range(c.substeps):
            self.pos, self.speed, self.heading, cos_h, sin_h = step_friendly_trig(
                c, self.pos, self.speed, self.heading, commands[:, 0], commands[:, 1], h
            )
            self._hostiles.advance(self.pos, self.speed, self.heading, h)
        self._trig = (self.heading.copy(), cos_h, sin_h)
        self.path_length_m += self.speed * c.dt_s
        return self._score(c.dt_s)

    def step_external(self, pos: np.ndarray, speed: np.ndarray, heading: np.ndarray, dt_s: float) -> RewardTerms:
        """Advance the worlds ``dt_s`` with the friendly state set from outside.

        For vehicles with their own dynamics (``sim_vehicle``): the friendly is placed at
        ``pos`` with ``speed``/``heading`` (arrays ``(N, 2)``, ``(N,)``, ``(N,)``), then the
        hostiles move, and the step is scored like :meth:`step`. Raises :class:`InputError` (and
        changes nothing) for a non-positive ``dt_s`` or a non-finite state.
        """
        if not dt_s > 0:
            raise InputError(f"World.step_external: dt_s must be positive, got {dt_s}")
        pos = np.asarray(pos, dtype=float).reshape(self.n, 2)
        speed = np.asarray(speed, dtype=float).reshape(self.n)
        heading = np.asarray(heading, dtype=float).reshape(self.n)
        if not (np.isfinite(pos).all() and np.isfinite(speed).all() and np.isfinite(heading).all()):
            raise InputError("World.step_external: non-finite friendly state")
        moved = np.linalg.norm(pos - self.pos, axis=1)
        self._trig = None
        self.pos = pos.copy()
        self.speed = speed.copy()
        self.heading = wrap_angle(heading)
        n_sub = max(1, int(np.ceil(dt_s / (self.config.dt_s / self.config.substeps) - SUBSTEP_TOLERANCE)))
        for _ in range(n_sub):
            self._hostiles.advance(self.pos, self.speed, self.heading, dt_s / n_sub)
        self.path_length_m += moved
        return self._score(dt_s)

    def _score(self, dt_s: float) -> RewardTerms:
        """Account the step that just happened (time, exposure, target, outcome) and measure."""
        c = self.config
        self.t_s += dt_s
        self.steps += 1
        self._hostiles.squared_distance(self.pos, out=self._d2)
        exposed, started = accumulate_exposure(
            c,
            self._d2.min(axis=0),
            dt_s,
            self.prev_exposed,
            self.attack_time_s,
            self.exposure_time_s,
            self.exposure_events,
        )
        self.prev_exposed = exposed

        relocated = draw_relocations(c, self.rng, self.centre, dt_s)
        if relocated is not None:
            move, new_target = relocated
            self.target[move] = new_target
            self.prev_dist[move] = np.linalg.norm(self.target[move] - self.pos[move], axis=1)
        to_t = self.target - self.pos
        dist = np.sqrt(to_t[:, 0] ** 2 + to_t[:, 1] ** 2)
        progress = self.prev_dist - dist
        self.prev_dist = dist

        out = outside_area(c, self.pos)
        fail = self.attack_time_s > c.t_safe_s
        success = dist < c.success_radius_m
        settle_outcomes(self.outcome, out, fail, success, self.steps, c.max_steps)
        self._sensor.measure(self._d2, self._hostiles, self.rng)
        return reward_terms(progress, exposed, started, out, fail, success)

    # ------------------------------------------------------------------------------------
    # observations and statistics
    # ------------------------------------------------------------------------------------
    @staticmethod
    def obs_size(config: ScenarioConfig) -> int:
        """Length of the flat observation for ``config``."""
        return ObservationLayout.for_scenario(config).size

    def decision_input(self, rows: np.ndarray | None = None) -> DecisionInput:
        """What a method sees in every world (or the worlds ``rows``): own state, target, and the
        measured hostiles inside sensor range, each in its own slot (slot k = hostile k)."""
        return self._decision_input(rows, copy=True)[0]

    def observe(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The flat, normalised observation (:meth:`ObservationLayout.encode` of :meth:`decision_input`).

        ``(N, size)`` for all worlds, or ``(len(rows), size)`` for the given row indices.
        """
        # The same values as decision_input's, but views of the world's arrays where it copies:
        # encode only reads them, and the DecisionInput does not outlive this call.
        # The cos/sin of the heading it computed the velocity with are np.cos/np.sin of the same
        # float64 heading bits the layout would encode (the step's own while the heading is unchanged).
        x, trig = self._decision_input(rows, copy=False)
        return self.layout.encode(x, heading_trig=trig)

    def _decision_input(
        self, rows: np.ndarray | None, *, copy: bool
    ) -> tuple[DecisionInput, tuple[np.ndarray, np.ndarray]]:
        """:meth:`decision_input`, and ``(np.cos, np.sin)`` of its ``heading_rad`` (for encode);
        with ``copy=False`` its arrays may be views of (or, for ``hostile_id``, a read-only
        broadcast shared with) the world's state."""
        sel = slice(None) if rows is None else rows
        k = self.k
        vis = self._visible if rows is None else self._visible[:, rows]  # (K, n) hostile-major
        n = vis.shape[1]
        if copy or rows is not None:
            hostile = np.zeros((2, n * k, 2))  # positions, velocities: (n, K, 2) each, zero where not seen
            valid = np.zeros(n * k, bool)
        else:  # observe(): reuse the buffers, zeroing only the slots the last call filled
            hostile, valid, filled = self._observe_buffers
            hostile[:, filled] = 0.0
            valid[filled] = False
        slot = np.empty(0, np.int64)
        last = self._sensor.last_all if rows is None else None  # this step's measurements, if still current
        if last is not None:
            flat, cols = last[0], last[1].reshape(2, 2, -1)
        else:
            flat = np.flatnonzero(vis)  # flat (K, n) indices: cheaper than np.nonzero of the (n, K) view
            meas = self._meas if rows is None else self._meas[:, :, rows]
            cols = meas.reshape(2, 2, -1)[:, :, flat]  # (2, 2, M): (north, east), (vn, ve)
        if flat.size:
            ki, wi = np.divmod(flat, n)
            slot = wi * k + ki  # flat (n, K) index
            hostile[:, slot] = cols.transpose(0, 2, 1)
            valid[slot] = True
        if not (copy or rows is not None):
            self._observe_buffers = (hostile, valid, slot)
        speed, heading = self.speed[sel], self.heading[sel]
        cos_h, sin_h = self._heading_trig() if rows is None else (np.cos(heading), np.sin(heading))
        vel = np.empty((n, 2))  # speed * (cos, sin) of the heading
        np.multiply(speed, cos_h, out=vel[:, 0])
        np.multiply(speed, sin_h, out=vel[:, 1])
        keep = np.copy if copy else np.asarray
        ids = self._hostile_id if rows is None else np.broadcast_to(self._hostile_id[0], (n, k))  # read-only
        x = DecisionInput(
            t_s=keep(self.t_s[sel]),
            pos_m=keep(self.pos[sel]),
            vel_m_s=vel,
            speed_m_s=keep(speed),
            heading_rad=keep(heading),
            target_m=keep(self.target[sel]),
            attack_time_s=keep(self.attack_time_s[sel]),
            hostile_id=ids.copy() if copy else ids,
            hostile_valid=valid.reshape(n, k),
            hostile_pos_m=hostile[0].reshape(n, k, 2),
            hostile_vel_m_s=hostile[1].reshape(n, k, 2),
        )
        return x, (cos_h, sin_h)

    def _heading_trig(self) -> tuple[np.ndarray, np.ndarray]:
        """``cos`` and ``sin`` of ``heading``: those :meth:`step` computed for the friendly's move
        while ``heading`` holds exactly (bit for bit) the heading they were computed from, else new."""
        heading, trig = self.heading, self._trig
        if (
            trig is not None
            and heading.dtype == np.float64
            and heading.shape == trig[0].shape
            and (heading.view(np.int64) == trig[0].view(np.int64)).all()
        ):
            return trig[1], trig[2]
        return np.cos(heading), np.sin(heading)

    def episode_stats(self, mask: np.ndarray | None = None) -> EpisodeStats:
        """Statistics of the current episodes (copies), for the worlds where ``mask`` is true."""
        sel = slice(None) if mask is None else mask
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
