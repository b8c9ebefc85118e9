"""What the model-based baselines (PSO, game theory) share: a packed view of the input, costs.

Both planners read the :class:`~icsrl_mav.observation.DecisionInput` in metres, m/s and radians
in the scenario's local frame (``[north_m, east_m]``, headings from north, clockwise).
:func:`planner_view` packs the valid hostiles into the first slots, nearest first, so a planner
can roll out only the occupied ones. Their look-ahead models are deliberately simple and
documented: the friendly follows the paper's Eq. 5-6 with the scenario's limits; hostiles are
predicted by the caller (constant velocity for PSO, pursuit/cut-off/hold responses for the game).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icsrl_mav.observation import DecisionInput
from icsrl_mav.scenario import ScenarioConfig


@dataclass(frozen=True)
class PlannerView:
    """One input batch as the planners use it; arrays are ``(N, ...)`` per world."""

    pos_m: np.ndarray
    """Own position ``(N, 2)`` [north_m, east_m]."""
    speed_m_s: np.ndarray
    """Own speed ``(N,)``."""
    heading_rad: np.ndarray
    """Own heading ``(N,)`` from north, clockwise."""
    target_m: np.ndarray
    """Target centre ``(N, 2)``, absolute."""
    hostile_pos_m: np.ndarray
    """Hostile positions ``(N, K, 2)``, absolute; valid ones first, nearest first; zero after them."""
    hostile_vel_m_s: np.ndarray
    """Hostile velocities ``(N, K, 2)`` [vn, ve], in the same slot order; zero where not valid."""
    visible: np.ndarray
    """``(N, K)`` bool: the packed slot holds a hostile."""

    @property
    def bearing_to_target_rad(self) -> np.ndarray:
        to_t = self.target_m - self.pos_m
        return np.arctan2(to_t[:, 1], to_t[:, 0])

    @property
    def occupied(self) -> int:
        """Slots in use by the world that sees the most hostiles (0 if none sees any)."""
        return int(self.visible.sum(axis=1).max()) if self.visible.size else 0


def planner_view(x: DecisionInput) -> PlannerView:
    """Pack the valid hostiles of ``x`` into the first slots of each row, nearest first."""
    rel = x.hostile_pos_m - x.pos_m[:, None, :]
    key = np.where(x.hostile_valid, np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2), np.inf)
    order = np.argsort(key, axis=1, kind="stable")
    visible = np.take_along_axis(x.hostile_valid, order, axis=1)
    pos = np.take_along_axis(x.hostile_pos_m, order[..., None], axis=1)
    vel = np.take_along_axis(x.hostile_vel_m_s, order[..., None], axis=1)
    return PlannerView(
        pos_m=x.pos_m,
        speed_m_s=x.speed_m_s,
        heading_rad=x.heading_rad,
        target_m=x.target_m,
        hostile_pos_m=np.where(visible[..., None], pos, 0.0),
        hostile_vel_m_s=np.where(visible[..., None], vel, 0.0),
        visible=visible,
    )


def threat_cost(
    friendly_m: np.ndarray,
    hostile_m: np.ndarray,
    visible: np.ndarray,
    safety_m: float,
    attack_radius_m: float,
    attack_penalty_m: float,
) -> np.ndarray:
    """The paper's threat cost ``T_k`` summed over hostiles, for one step of many rollouts.

    ``friendly_m`` is ``(..., 2)``, ``hostile_m`` ``(..., K, 2)``, ``visible`` broadcastable to
    ``(..., K)``. Each visible hostile closer than ``safety_m`` costs ``safety_m - d`` metres;
    inside the attack radius it costs ``attack_penalty_m`` more (the paper's constant ``L`` for
    entering the dangerous area, applied to the whole attack disc rather than its centre).
    """
    diff = hostile_m - friendly_m[..., None, :]
    d = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
    cost = np.maximum(safety_m - d, 0.0) + attack_penalty_m * (d < attack_radius_m)
    return (cost * visible).sum(axis=-1)


def outside_cost(config: ScenarioConfig, friendly_m: np.ndarray, margin_m: float) -> np.ndarray:
    """Metres by which ``friendly_m`` ``(..., 2)`` lies outside the area shrunk by ``margin_m``."""
    lo = np.maximum(margin_m - friendly_m, 0.0)
    hi = np.maximum(friendly_m - (config.area_m - margin_m), 0.0)
    return (lo + hi).sum(axis=-1)


@dataclass(frozen=True)
class CostWeights:
    """The paper's trajectory cost ``F = alpha1 C1 + alpha2 C2`` plus an area-edge penalty,
    shared by the PSO and game-theory planners (``docs/baselines.md``)."""

    alpha1: float = 1.0
    """Weight of C1 = ``path_weight`` x planned path length + distance still to go (per metre)."""
    path_weight: float = 0.8
    """Weight of the planned path inside C1. 1 is the paper's total path length, which is blind
    to speed on a straight line (flying faster adds as much path as it removes distance); below 1
    each metre of progress also pays, so the planner does not dawdle."""
    alpha2: float = 0.5
    """Weight of C2, the threat cost (per metre inside the safety distance, per step)."""
    safety_m: float = 1_600.0
    """The paper's SF: a visible hostile closer than this costs ``SF - d`` per step."""
    attack_penalty_m: float = 3_000.0
    """The paper's L: extra cost per step and hostile inside its attack radius."""
    area_margin_m: float = 300.0
    """Trajectories are penalised for coming closer than this to the area's edge."""
    out_penalty: float = 20.0
    """Cost per metre (per step) beyond that margin."""

    def route(self, path_m: np.ndarray, to_go_m: np.ndarray, outside_m: np.ndarray) -> np.ndarray:
        """``alpha1 C1`` plus the edge penalty, from path length, distance to go and summed edge excess."""
        return self.alpha1 * (self.path_weight * path_m + to_go_m) + self.out_penalty * outside_m

    def threat(
        self, friendly_m: np.ndarray, hostile_m: np.ndarray, visible: np.ndarray, attack_radius_m: float
    ) -> np.ndarray:
        """One step of C2 (unweighted), see :func:`threat_cost`."""
        return threat_cost(friendly_m, hostile_m, visible, self.safety_m, attack_radius_m, self.attack_penalty_m)
