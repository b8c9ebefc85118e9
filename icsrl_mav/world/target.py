"""The dynamic target (paper, Sec. 5.1): it relocates at random inside the defended zone.

Relocations are a Poisson process with mean interval ``relocate_mean_interval_s`` (0 disables
them: the static and contested scenarios). On a relocation the target is drawn uniformly in
the disc of ``relocate_radius_m`` around the defended-zone centre drawn at spawn, so its 1 km
success zone stays inside the hostiles' inner patrol legs.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world.kinematics import TWO_PI


def draw_relocations(
    config: ScenarioConfig, rng: np.random.Generator, centre_m: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """Which of the worlds (centres ``(N, 2)``) relocate their target during ``dt_s``, and where to.

    Returns ``(moved, new_target_m)``: a ``(N,)`` mask and the ``(M, 2)`` new targets of the
    ``M`` moved worlds; None when no world moves (or relocation is off, which draws nothing).
    """
    c = config
    if c.relocate_mean_interval_s <= 0:
        return None
    moved = rng.random(centre_m.shape[0]) < -np.expm1(-dt_s / c.relocate_mean_interval_s)
    if not moved.any():
        return None
    m = int(moved.sum())
    r = c.relocate_radius_m * np.sqrt(rng.random(m))  # sqrt: uniform over the disc's area
    ang = rng.uniform(0, TWO_PI, m)
    return moved, centre_m[moved] + np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
