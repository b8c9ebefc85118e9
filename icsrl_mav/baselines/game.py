"""Game-theory baseline: a zero-sum matrix game per decision, solved for a mixed Nash equilibrium.

At each decision and in each world, the friendly (row player) chooses one of a set of
manoeuvres: "turn to the bearing of the target plus an offset and hold speed v", held
over a look-ahead of ``lookahead_steps`` decisions. The observed hostiles (column player,
acting jointly) choose one response: ``hold`` (keep their measured velocity), ``pursue``
(pure pursuit of the friendly), or ``cut_off`` (aim at the friendly's position led by the
time they need to get there, the same rule the simulated hostiles use once they detect).
Both sides are rolled out over the look-ahead with their turn-rate limits; the friendly's
payoff is ``-F = -(alpha1 C1 + alpha2 C2)``, the cost the PSO planner minimises (path length
plus distance still to go, and the paper's threat cost), so the two baselines optimise the
same objective with different models of the opponent.

The game is zero-sum, so a mixed equilibrium strategy of the friendly is its maximin
strategy, found by the linear programme of :func:`solve_zero_sum` (``scipy.optimize.linprog``,
HiGHS). Games with a pure saddle point (every world without a visible hostile) skip the LP.
The policy then samples a manoeuvre from the equilibrium strategy (seeded), or takes its
most probable one, and flies its first step.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from icsrl_mav.baselines.lookahead import CostWeights, PlannerView, outside_cost, planner_view
from icsrl_mav.errors import ConfigError, InputError, SolverError
from icsrl_mav.observation import Decision, DecisionInput
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import TWO_PI, lead_pursuit_aim, wrap_angle
from icsrl_mav.world import clip_command as clip_friendly

RESPONSES = ("hold", "pursue", "cut_off")
"""The hostiles' pure strategies (columns of the game), in column order."""


def solve_zero_sum(payoff: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Mixed Nash equilibrium of the zero-sum game where the row player receives ``payoff``.

    Returns ``(x, y, value)``: the row player's maximin strategy, the column player's minimax
    strategy and the game value. Row LP: maximise v subject to ``x^T A[:, j] >= v`` for every
    column j, ``sum x = 1``, ``x >= 0``; the column LP is the mirror image. Raises
    ``InputError`` for an empty or non-finite matrix, ``SolverError`` if the LP fails.
    """
    a = np.asarray(payoff, dtype=float)
    if a.ndim != 2 or a.size == 0 or not np.isfinite(a).all():
        raise InputError(f"solve_zero_sum: need a finite, non-empty 2-D payoff matrix, got shape {a.shape}")
    x, value = _maximin(a)
    y, neg_value = _maximin(-a.T)
    return x, y, 0.5 * (value - neg_value)


def _maximin(a: np.ndarray) -> tuple[np.ndarray, float]:
    """The row player's maximin strategy and value for payoff ``a`` ``(R, C)``, by LP."""
    r, c = a.shape
    shift = a.min()
    scale = max(a.max() - shift, 1e-12)
    a01 = (a - shift) / scale  # conditioning only: [0, 1] payoffs, same strategies
    objective = np.zeros(r + 1)
    objective[-1] = -1.0  # maximise v
    a_ub = np.hstack([-a01.T, np.ones((c, 1))])  # v - x^T A[:, j] <= 0
    a_eq = np.hstack([np.ones((1, r)), np.zeros((1, 1))])
    res = linprog(
        objective,
        A_ub=a_ub,
        b_ub=np.zeros(c),
        A_eq=a_eq,
        b_eq=[1.0],
        bounds=[(0.0, None)] * r + [(None, None)],
        method="highs",
    )
    if not res.success:  # pragma: no cover - a bounded feasible LP always solves
        raise SolverError(f"solve_zero_sum: linprog failed on a {r}x{c} game: {res.message}")
    x = np.clip(res.x[:r], 0.0, None)
    x /= x.sum()
    return x, float(res.x[-1]) * scale + shift


@dataclass(frozen=True)
class GameParams:
    """Parameters of the matrix-game planner (see ``docs/baselines.md``)."""

    heading_offsets_deg: tuple[float, ...] = (0.0, -30.0, 30.0, -60.0, 60.0, -90.0, 90.0, -135.0, 135.0)
    """Friendly manoeuvres: fly at the bearing of the target plus each offset (deg, + = clockwise)."""
    speeds_m_s: tuple[float, ...] = (25.0, 35.0)
    """Friendly manoeuvres: hold each of these speeds (clipped to [v_min, v_max]); rows = offsets x speeds."""
    lookahead_steps: int = 16
    """Decision steps each manoeuvre and response is rolled out for."""
    cost: CostWeights = dataclasses.field(default_factory=CostWeights)
    """The trajectory cost F; the friendly's payoff is -F."""
    sample: bool = True
    """Sample the manoeuvre from the equilibrium strategy (seeded); False takes its most probable row."""
    saddle_tol: float = 1e-9
    """Relative tolerance for detecting a pure saddle point (which skips the LP)."""

    def __post_init__(self) -> None:
        # Accept any sequence of numbers (e.g. from JSON) and store tuples of floats.
        object.__setattr__(self, "heading_offsets_deg", tuple(float(v) for v in self.heading_offsets_deg))
        object.__setattr__(self, "speeds_m_s", tuple(float(v) for v in self.speeds_m_s))
        if not self.heading_offsets_deg or not self.speeds_m_s:
            raise ConfigError("GameParams: need at least one heading offset and one speed")
        if self.lookahead_steps < 1:
            raise ConfigError(f"GameParams: lookahead_steps must be >= 1, got {self.lookahead_steps}")


def manoeuvres(config: ScenarioConfig, params: GameParams) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the game: heading offsets (rad) and held speeds (m/s), each ``(R,)``, offset-major."""
    n_speeds, n_offsets = len(params.speeds_m_s), len(params.heading_offsets_deg)
    offsets = np.deg2rad(np.repeat(np.asarray(params.heading_offsets_deg, dtype=float), n_speeds))
    speeds = np.clip(np.asarray(params.speeds_m_s, dtype=float), config.v_min_m_s, config.v_max_m_s)
    return offsets, np.tile(speeds, n_offsets)


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap into [-pi, pi] (cheaper than ``world.wrap_angle``; used on large look-ahead arrays)."""
    return angle_rad - TWO_PI * np.round(angle_rad / TWO_PI)


def payoff_matrices(config: ScenarioConfig, params: GameParams, state: PlannerView) -> np.ndarray:
    """The friendly's payoff ``-F`` for every manoeuvre and response: ``(N, R, C)``.

    Rows are ``heading_offsets_deg x speeds_m_s`` (offset-major); columns follow ``RESPONSES``.
    Only visible hostiles move and threaten; without any, every column is the same.
    """
    c, gp = config, params
    n = state.pos_m.shape[0]
    offsets, speeds = manoeuvres(c, gp)
    n_rows, n_cols, steps = offsets.size, len(RESPONSES), gp.lookahead_steps

    # 1. Friendly manoeuvres: steer to the offset bearing, hold the speed; (steps, N, R, 2).
    want_heading = state.bearing_to_target_rad[:, None] + offsets[None, :]
    pos = np.broadcast_to(state.pos_m[:, None, :], (n, n_rows, 2))
    speed = np.broadcast_to(state.speed_m_s[:, None], (n, n_rows))
    heading = np.broadcast_to(state.heading_rad[:, None], (n, n_rows))
    f_pos = np.empty((steps, n, n_rows, 2))
    f_vel = np.empty((steps, n, n_rows, 2))
    path = np.zeros((n, n_rows))
    outside = np.zeros((n, n_rows))
    for t in range(steps):
        a, w = clip_friendly(c, (speeds[None, :] - speed) / c.dt_s, _wrap(want_heading - heading) / c.dt_s, speed)
        speed = np.clip(speed + a * c.dt_s, c.v_min_m_s, c.v_max_m_s)
        heading = heading + w * c.dt_s
        f_vel[t] = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        pos = pos + f_vel[t] * c.dt_s
        f_pos[t] = pos
        path += speed * c.dt_s
        outside += outside_cost(c, pos, gp.cost.area_margin_m)
    to_go = np.linalg.norm(state.target_m[:, None, :] - pos, axis=-1)
    cost_rows = gp.cost.route(path, to_go, outside)  # (N, R)
    payoff = np.broadcast_to(-cost_rows[..., None], (n, n_rows, n_cols)).copy()

    # 2. Hostile responses, only in worlds that see a hostile and only for the occupied slots
    #    (observation slots hold the visible hostiles first).
    worlds = np.flatnonzero(state.visible.any(axis=1))
    if worlds.size == 0:
        return payoff
    k = state.occupied
    visible = state.visible[worlds, None, None, :k]
    shape = (worlds.size, n_rows, n_cols, k)
    h_vel = state.hostile_vel_m_s[worlds, :k]
    h_pos = np.broadcast_to(state.hostile_pos_m[worlds, None, None, :k], (*shape, 2)).copy()
    h_heading = np.broadcast_to(np.arctan2(h_vel[..., 1], h_vel[..., 0])[:, None, None], shape).copy()
    hold_step = np.broadcast_to(h_vel[:, None, None] * c.dt_s, (*shape, 2))
    is_hold = np.array([r == "hold" for r in RESPONSES])[None, None, :, None]
    is_cut = np.array([r == "cut_off" for r in RESPONSES])[None, None, :, None, None]
    h_turn = c.hostile_w_max_rad_s * c.dt_s
    lead_max_s = c.intercept_lead_max_s
    h_step = c.hostile_speed_m_s * c.dt_s
    threat = np.zeros(shape[:3])
    for t in range(steps):
        fp = f_pos[t, worlds][:, :, None, None, :]
        rel = fp - h_pos
        dist = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
        # cut_off: the simulated hostiles' own pursuit with lead; pursue: straight at the friendly.
        lead = lead_pursuit_aim(fp, f_vel[t, worlds][:, :, None, None, :], dist, c.hostile_speed_m_s, lead_max_s)
        aim = np.where(is_cut, lead, fp)
        to_aim = aim - h_pos
        turn = np.clip(_wrap(np.arctan2(to_aim[..., 1], to_aim[..., 0]) - h_heading), -h_turn, h_turn)
        h_heading = np.where(is_hold, h_heading, h_heading + turn)
        steer_step = h_step * np.stack([np.cos(h_heading), np.sin(h_heading)], axis=-1)
        h_pos = h_pos + np.where(is_hold[..., None], hold_step, steer_step)
        threat += gp.cost.threat(f_pos[t, worlds][:, :, None, :], h_pos, visible, c.attack_radius_m)
    payoff[worlds] -= gp.cost.alpha2 * threat
    return payoff


class GameTheoryPolicy:
    """Per-decision zero-sum game between friendly manoeuvres and hostile responses.

    Deterministic for a seed (the seed drives the sampling from the mixed strategies).
    """

    def __init__(self, config: ScenarioConfig, seed: int | None = None, params: GameParams | None = None) -> None:
        if params is not None and not isinstance(params, GameParams):
            raise ConfigError(f"GameTheoryPolicy: params must be a GameParams, got {type(params).__name__}")
        self.config = config
        self.params = params or GameParams()
        self.rng = np.random.default_rng(seed)
        self._offsets_rad, self._speeds = manoeuvres(config, self.params)
        self.lp_solves = 0
        """How many games needed the LP (no pure saddle point); a diagnostic."""

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless between decisions: nothing to reset."""

    def strategies(self, payoff: np.ndarray) -> np.ndarray:
        """The friendly's equilibrium strategy for each game ``(N, R, C)`` -> ``(N, R)``."""
        n, r, _ = payoff.shape
        row_min = payoff.min(axis=2)
        maximin = row_min.max(axis=1)
        minimax = payoff.max(axis=1).min(axis=1)
        tol = self.params.saddle_tol * np.maximum(np.abs(payoff).max(axis=(1, 2)), 1.0)
        pure = minimax - maximin <= tol
        x = np.zeros((n, r))
        x[np.flatnonzero(pure), row_min[pure].argmax(axis=1)] = 1.0
        for i in np.flatnonzero(~pure):
            x[i], _, _ = solve_zero_sum(payoff[i])
            self.lp_solves += 1
        return x

    def decide(self, x: DecisionInput) -> Decision:
        c = self.config
        state = planner_view(x)
        mixed = self.strategies(payoff_matrices(c, self.params, state))
        if self.params.sample:
            u = self.rng.random(mixed.shape[0])
            cdf = np.cumsum(mixed, axis=1)
            row = np.minimum((cdf < u[:, None] * cdf[:, -1:]).sum(axis=1), mixed.shape[1] - 1)
        else:
            row = mixed.argmax(axis=1)
        want_heading = state.bearing_to_target_rad + self._offsets_rad[row]
        w = wrap_angle(want_heading - state.heading_rad) / c.dt_s
        a = (self._speeds[row] - state.speed_m_s) / c.dt_s
        a, w = clip_friendly(c, a, w, state.speed_m_s)
        return Decision(command=np.stack([a, w], axis=1), info={"manoeuvre": row})
