"""What the model-based baselines (PSO, game theory) share: decode an observation, roll out.

Both planners see only the observation batch (``world.ObservationLayout``), so everything
they know is decoded here into metres, m/s and radians in the scenario's local frame
(``[north_m, east_m]``, headings from north, clockwise). Their look-ahead models are
deliberately simple and documented: the friendly follows the paper's Eq. 5-6 with the
scenario's limits; hostiles are predicted by the caller (constant velocity for PSO,
pursuit/cut-off/hold responses for the game).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import ObservationLayout


@dataclass(frozen=True)
class DecodedObservation:
    """One observation batch in physical units; arrays are ``(N, ...)`` per world."""

    pos_m: np.ndarray
    """Own position ``(N, 2)`` [north_m, east_m]."""
    speed_m_s: np.ndarray
    """Own speed ``(N,)``."""
    heading_rad: np.ndarray
    """Own heading ``(N,)`` from north, clockwise."""
    target_m: np.ndarray
    """Target centre ``(N, 2)``, absolute."""
    hostile_pos_m: np.ndarray
    """Measured hostile positions ``(N, K, 2)``, absolute; zero-filled where not visible."""
    hostile_vel_m_s: np.ndarray
    """Measured hostile velocities ``(N, K, 2)`` [vn, ve]; zero where not visible."""
    visible: np.ndarray
    """``(N, K)`` bool: the slot holds a hostile inside sensor range."""

    @property
    def bearing_to_target_rad(self) -> np.ndarray:
        to_t = self.target_m - self.pos_m
        return np.arctan2(to_t[:, 1], to_t[:, 0])


def decode_observation(obs: np.ndarray, config: ScenarioConfig) -> DecodedObservation:
    """Undo the normalisation of ``World.observe`` (see ``ObservationLayout``)."""
    c = config
    layout = ObservationLayout(c.n_hostiles)
    obs = np.asarray(obs, dtype=float)
    pos = obs[:, 0:2] * c.area_m
    block = layout.hostile_block(obs)
    visible = block[..., 0] > 0.5
    rel = block[..., 1:3] * c.sensor_range_m
    vel = block[..., 3:5] * c.hostile_speed_m_s
    return DecodedObservation(
        pos_m=pos,
        speed_m_s=obs[:, 2] * c.v_max_m_s,
        heading_rad=np.arctan2(obs[:, 4], obs[:, 3]),
        target_m=pos + obs[:, 5:7] * c.area_m,
        hostile_pos_m=np.where(visible[..., None], pos[:, None, :] + rel, 0.0),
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
