"""The two reference methods every table starts from: fly straight at the target, and random."""

from __future__ import annotations

import numpy as np

from icsrl_mav.observation import Decision, DecisionInput
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import wrap_angle


class StraightLinePolicy:
    """Turn (rate-limited) towards the target and hold cruise speed; ignores the hostiles."""

    def __init__(self, config: ScenarioConfig, seed: int | None = None) -> None:
        self.config = config

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""

    def decide(self, x: DecisionInput) -> Decision:
        c = self.config
        to_t = x.target_m - x.pos_m
        bearing_err = wrap_angle(np.arctan2(to_t[:, 1], to_t[:, 0]) - x.heading_rad)
        w = np.clip(bearing_err / c.dt_s, -c.w_max_rad_s, c.w_max_rad_s)
        a = np.clip((c.cruise_speed_m_s - x.speed_m_s) / c.dt_s, -c.a_max_m_s2, c.a_max_m_s2)
        return Decision(command=np.stack([a, w], axis=1))


class RandomPolicy:
    """Uniformly random (a, w) inside the limits, drawn from its own seeded generator."""

    def __init__(self, config: ScenarioConfig, seed: int | None = None) -> None:
        self.config = config
        self.rng = np.random.default_rng(seed)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""

    def decide(self, x: DecisionInput) -> Decision:
        c, n = self.config, x.n
        a = self.rng.uniform(-c.a_max_m_s2, c.a_max_m_s2, n)
        w = self.rng.uniform(-c.w_max_rad_s, c.w_max_rad_s, n)
        return Decision(command=np.stack([a, w], axis=1))
