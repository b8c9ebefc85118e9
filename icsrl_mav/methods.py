"""Every decision method the project can evaluate, by name.

A method is built by ``factory(config, seed) -> Policy``. A policy maps a batch of
observations ``(N, obs_size)`` (layout: ``world.ObservationLayout``) to commands ``(N, 2)``
= (a [m/s^2], w [rad/s]), and has ``reset(mask)`` for the rows whose episode restarts.
Factories are imported lazily so that ``icsrl --help`` stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np

from icsrl_mav.errors import ConfigError
from icsrl_mav.scenario import ScenarioConfig


class Policy(Protocol):
    def __call__(self, obs: np.ndarray) -> np.ndarray: ...

    def reset(self, mask: np.ndarray | None = None) -> None: ...


# name -> ("module:attribute", one-line description)
METHODS: dict[str, tuple[str, str]] = {
    "straight": ("icsrl_mav.baselines.simple:StraightLinePolicy", "fly straight at the target, ignore hostiles"),
    "random": ("icsrl_mav.baselines.simple:RandomPolicy", "uniformly random (a, w) inside the limits"),
    "pso": ("icsrl_mav.baselines.pso:PSOPolicy", "receding-horizon particle-swarm planner"),
    "gt": ("icsrl_mav.baselines.game:GameTheoryPolicy", "zero-sum matrix game, mixed Nash equilibrium"),
}


def _resolve(name: str) -> Any:
    if name not in METHODS:
        raise ConfigError(f"unknown method {name!r}; choose one of {sorted(METHODS)}")
    module_name, attr = METHODS[name][0].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"method {name!r} is not available in this build ({exc})") from exc
    return getattr(module, attr)


def make_policy(name: str, config: ScenarioConfig, seed: int | None = None, **kwargs: Any) -> Policy:
    """Build the named method for ``config``."""
    return _resolve(name)(config, seed=seed, **kwargs)


def available_methods() -> list[str]:
    """Names whose implementation can be imported here, in table order."""
    names = []
    for name in METHODS:
        try:
            _resolve(name)
        except (ConfigError, AttributeError):
            continue
        names.append(name)
    return names
