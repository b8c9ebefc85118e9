"""Receding-horizon particle-swarm planner (the paper's PSO baseline).

Two parts, kept apart so each can be tested on its own:

- :func:`minimize_swarm`: a generic, batched, seeded particle-swarm optimiser over a box.
  It minimises ``cost(x)`` for many independent problems at once (one per world), with
  particles ``(B, P, D)``; it knows nothing about UAVs.
- :class:`PSOPolicy`: at each replanning decision it optimises a short sequence of
  piecewise-constant commands ``(a, w)`` over a horizon with the paper's cost
  ``F = alpha1 C1 + alpha2 C2`` (Problem Description): C1 is the path length of the planned
  segment plus the straight-line distance still to go from its end (so progress counts);
  C2 is the threat cost ``T_k`` of the hostiles it currently observes, predicted at constant
  velocity. Leaving the area is penalised. The first command of the best plan is flown;
  the next replan is warm-started from that plan shifted by one block.

All parameters are in :class:`PSOParams` (documented in ``docs/baselines.md``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from icsrl_mav.baselines.lookahead import CostWeights, PlannerView, outside_cost, planner_view
from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import Decision, DecisionInput
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import step_friendly, wrap_angle


@dataclass(frozen=True)
class SwarmParams:
    """Coefficients of the canonical (inertia-weight) particle swarm.

    Velocity update per particle and dimension, with ``r1, r2 ~ U(0, 1)``:
    ``v <- inertia v + cognitive r1 (personal_best - x) + social r2 (swarm_best - x)``,
    then ``x <- clip(x + v, lower, upper)``. The defaults (0.7298, 1.49618, 1.49618) are
    Clerc and Kennedy's constriction values, which converge without a velocity limit;
    the limit below only tames the first iterations.
    """

    particles: int = 24
    """Particles per problem (per world)."""
    iterations: int = 8
    """Velocity/position updates after the initial evaluation."""
    inertia: float = 0.7298
    """Weight of a particle's previous velocity (omega)."""
    cognitive: float = 1.49618
    """Pull towards the particle's own best position (c1)."""
    social: float = 1.49618
    """Pull towards the swarm's best position (c2)."""
    max_velocity: float = 0.5
    """Velocity limit per dimension, as a fraction of the box width."""

    def __post_init__(self) -> None:
        if self.particles < 2 or self.iterations < 0:
            raise ConfigError(f"SwarmParams: need particles >= 2 and iterations >= 0, got {self}")
        if self.max_velocity <= 0:
            raise ConfigError(f"SwarmParams: max_velocity must be positive, got {self.max_velocity}")


def minimize_swarm(
    cost: Callable[[np.ndarray], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    batch: int,
    rng: np.random.Generator,
    params: SwarmParams = SwarmParams(),
    seeds: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise ``batch`` independent problems over the box ``[lower, upper]`` (each ``(D,)``).

    ``cost`` maps particles ``(batch, P, D)`` to costs ``(batch, P)``. ``seeds`` ``(batch, S, D)``
    (S < P) replace the first S random initial particles (warm starts, heuristics). Returns
    the best position ``(batch, D)`` and its cost ``(batch,)``.
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    p, d = params.particles, lower.size
    width = upper - lower
    x = lower + width * rng.random((batch, p, d))
    if seeds is not None:
        s = seeds.shape[1]
        if s >= p:
            raise ConfigError(f"minimize_swarm: {s} seeds need more than {p} particles")
        x[:, :s] = np.clip(seeds, lower, upper)
    v_max = params.max_velocity * width
    v = v_max * (2.0 * rng.random((batch, p, d)) - 1.0) * 0.5
    f = cost(x)
    pbest_x, pbest_f = x.copy(), f.copy()
    rows = np.arange(batch)
    g = np.argmin(f, axis=1)
    gbest_x, gbest_f = x[rows, g].copy(), f[rows, g].copy()
    for _ in range(params.iterations):
        r1 = rng.random((batch, p, d))
        r2 = rng.random((batch, p, d))
        v = params.inertia * v + params.cognitive * r1 * (pbest_x - x) + params.social * r2 * (gbest_x[:, None] - x)
        v = np.clip(v, -v_max, v_max)
        x = np.clip(x + v, lower, upper)
        f = cost(x)
        better = f < pbest_f
        pbest_x = np.where(better[..., None], x, pbest_x)
        pbest_f = np.where(better, f, pbest_f)
        g = np.argmin(pbest_f, axis=1)
        improved = pbest_f[rows, g] < gbest_f
        gbest_x = np.where(improved[:, None], pbest_x[rows, g], gbest_x)
        gbest_f = np.where(improved, pbest_f[rows, g], gbest_f)
    return gbest_x, gbest_f


@dataclass(frozen=True)
class PSOParams:
    """Parameters of the receding-horizon PSO planner (see ``docs/baselines.md``)."""

    swarm: SwarmParams = SwarmParams()
    """Swarm size, iterations and the inertia/cognitive/social coefficients."""
    horizon_blocks: int = 6
    """Planned command blocks; the horizon is ``horizon_blocks * block_steps * dt_s`` seconds."""
    block_steps: int = 4
    """Decision steps each planned (a, w) is held; the planner replans every block."""
    cost: CostWeights = dataclasses.field(default_factory=CostWeights)
    """The trajectory cost F the swarm minimises."""

    def __post_init__(self) -> None:
        if self.horizon_blocks < 1 or self.block_steps < 1:
            raise ConfigError(f"PSOParams: horizon_blocks and block_steps must be >= 1, got {self}")


def plan_cost(
    config: ScenarioConfig,
    params: PSOParams,
    state: PlannerView,
    plans: np.ndarray,
) -> np.ndarray:
    """``F = alpha1 C1 + alpha2 C2`` (+ area penalty) of plans ``(N, P, 2B)`` in [-1, 1].

    A plan holds ``(a / a_max, w / w_max)`` for each of its B blocks. The friendly is rolled
    out with the scenario's kinematic limits; each visible hostile moves at its measured
    constant velocity.
    """
    c, n, p, weights = config, plans.shape[0], plans.shape[1], params.cost
    accel = plans[..., 0::2] * c.a_max_m_s2
    turn = plans[..., 1::2] * c.w_max_rad_s
    pos = np.broadcast_to(state.pos_m[:, None, :], (n, p, 2))
    speed = np.broadcast_to(state.speed_m_s[:, None], (n, p))
    heading = np.broadcast_to(state.heading_rad[:, None], (n, p))
    # Threat only where a hostile is visible, and only over the occupied slots (visible first).
    worlds = np.flatnonzero(state.visible.any(axis=1))
    k = state.occupied
    h_pos = state.hostile_pos_m[worlds, None, :k]  # (W, 1, k, 2)
    h_vel = state.hostile_vel_m_s[worlds, None, :k]
    visible = state.visible[worlds, None, :k]  # (W, 1, k)
    path = np.zeros((n, p))
    threat = np.zeros((worlds.size, p))
    outside = np.zeros((n, p))
    step_i = 0
    for b in range(params.horizon_blocks):
        for _ in range(params.block_steps):
            step_i += 1
            pos, speed, heading = step_friendly(c, pos, speed, heading, accel[..., b], turn[..., b])
            path += speed * c.dt_s
            if worlds.size:
                h_now = h_pos + h_vel * (step_i * c.dt_s)
                threat += weights.threat(pos[worlds], h_now, visible, c.attack_radius_m)
            outside += outside_cost(c, pos, weights.area_margin_m)
    to_go = np.linalg.norm(state.target_m[:, None, :] - pos, axis=-1)
    cost = weights.route(path, to_go, outside)
    cost[worlds] += weights.alpha2 * threat
    return cost


class PSOPolicy:
    """Receding-horizon PSO planner over piecewise-constant (a, w) blocks.

    Every ``block_steps`` decisions each world replans: a swarm of ``particles`` plans
    (seeded with the previous plan shifted by one block, and with a steer-to-target plan)
    is improved for ``iterations`` updates against :func:`plan_cost`; the first block of
    the best plan is then flown for ``block_steps`` decisions. Deterministic for a seed.
    """

    def __init__(self, config: ScenarioConfig, seed: int | None = None, params: PSOParams | None = None) -> None:
        if params is not None and not isinstance(params, PSOParams):
            raise ConfigError(f"PSOPolicy: params must be a PSOParams, got {type(params).__name__}")
        self.config = config
        self.params = params or PSOParams()
        self.rng = np.random.default_rng(seed)
        self._dims = 2 * self.params.horizon_blocks
        # Per-row plan state, sized on the first decision: best plan in [-1, 1] (N, 2B), decisions
        # since the last replanning (N,), and whether the stored plan may warm-start (N,).
        self._plans = np.zeros((0, self._dims))
        self._phase = np.zeros(0, dtype=np.int64)
        self._valid = np.zeros(0, dtype=bool)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the plans of the rows in ``mask`` (all rows if None): they replan at once."""
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self._phase[rows] = 0
        self._valid[rows] = False

    def _ensure_state(self, n: int) -> None:
        if self._plans.shape[0] != n:
            self._plans = np.zeros((n, self._dims))
            self._phase = np.zeros(n, dtype=np.int64)
            self._valid = np.zeros(n, dtype=bool)

    def _steer_seed(self, state: PlannerView) -> np.ndarray:
        """A plan that turns towards the target at full speed (a heuristic initial particle)."""
        c, bp = self.config, self.params
        n = state.pos_m.shape[0]
        plan = np.zeros((n, self._dims))
        pos, speed, heading = state.pos_m, state.speed_m_s, state.heading_rad
        for b in range(bp.horizon_blocks):
            to_t = state.target_m - pos
            err = wrap_angle(np.arctan2(to_t[:, 1], to_t[:, 0]) - heading)
            w = np.clip(err / (bp.block_steps * c.dt_s), -c.w_max_rad_s, c.w_max_rad_s)
            plan[:, 2 * b] = 1.0
            plan[:, 2 * b + 1] = w / c.w_max_rad_s
            for _ in range(bp.block_steps):
                pos, speed, heading = step_friendly(c, pos, speed, heading, np.full(n, c.a_max_m_s2), w)
        return plan

    def decide(self, x: DecisionInput) -> Decision:
        c, bp = self.config, self.params
        self._ensure_state(x.n)
        replan = self._phase == 0
        if replan.any():
            idx = np.flatnonzero(replan)
            state = planner_view(x.take(idx))
            shifted = np.concatenate([self._plans[idx, 2:], self._plans[idx, -2:]], axis=1)
            seeds = [self._steer_seed(state)[:, None]]
            if self._valid[idx].any():
                seeds.append(np.where(self._valid[idx, None], shifted, seeds[0][:, 0])[:, None])
            best, _ = minimize_swarm(
                lambda p: plan_cost(c, bp, state, p),
                -np.ones(self._dims),
                np.ones(self._dims),
                idx.size,
                self.rng,
                bp.swarm,
                seeds=np.concatenate(seeds, axis=1),
            )
            self._plans[idx] = best
            self._valid[idx] = True
        self._phase = (self._phase + 1) % bp.block_steps
        command = np.stack([self._plans[:, 0] * c.a_max_m_s2, self._plans[:, 1] * c.w_max_rad_s], axis=1)
        return Decision(command=command, info={"replanned": replan, "plan": self._plans.copy()})
