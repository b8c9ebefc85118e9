"""The two reference policies every table starts from: fly straight at the target, and random."""

from __future__ import annotations

import numpy as np

from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import ScenarioConfig


class StraightLinePolicy:
    """Turn (rate-limited) towards the target and hold cruise speed; ignores the hostiles."""

    def __init__(self, config: ScenarioConfig, seed: int | None = None) -> None:
        self.config = config
        self.layout = ObservationLayout.for_scenario(config)
        self._cos = self.layout.index("cos_target_bearing")
        self._sin = self.layout.index("sin_target_bearing")
        self._speed = self.layout.index("speed")

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        c = self.config
        bearing_err = np.arctan2(obs[:, self._sin], obs[:, self._cos])
        w = np.clip(bearing_err / c.dt_s, -c.w_max_rad_s, c.w_max_rad_s)
        speed = obs[:, self._speed] * c.v_max_m_s
        a = np.clip((c.cruise_speed_m_s - speed) / c.dt_s, -c.a_max_m_s2, c.a_max_m_s2)
        return np.stack([a, w], axis=1)


class RandomPolicy:
    """Uniformly random (a, w) inside the limits, drawn from its own seeded generator."""

    def __init__(self, config: ScenarioConfig, seed: int | None = None) -> None:
        self.config = config
        self.rng = np.random.default_rng(seed)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        c, n = self.config, obs.shape[0]
        a = self.rng.uniform(-c.a_max_m_s2, c.a_max_m_s2, n)
        w = self.rng.uniform(-c.w_max_rad_s, c.w_max_rad_s, n)
        return np.stack([a, w], axis=1)
