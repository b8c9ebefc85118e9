"""The dueling Q-network (Wang et al. 2016): one MLP trunk, a value head and an advantage head.

``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')`` (paper Eq. for Q_{k*}). The forward pass returns
all three, because the ensemble switch compares advantages across experts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import nn

from icsrl_mav.errors import ConfigError


class DuelingOutput(NamedTuple):
    """Network outputs for a batch of ``B`` observations and ``A`` actions."""

    q: torch.Tensor
    """``(B, A)`` action values."""
    value: torch.Tensor
    """``(B, 1)`` state value V(s)."""
    advantage: torch.Tensor
    """``(B, A)`` raw advantage head A(s, .). Only ``A - mean A`` is identifiable (a constant moves
    freely between the heads); :attr:`centered_advantage` is that quantity."""

    @property
    def centered_advantage(self) -> torch.Tensor:
        """``(B, A)`` advantage with zero mean over actions, ``q - value``: comparable across networks."""
        return self.q - self.value


class DuelingQNetwork(nn.Module):
    """MLP trunk (ReLU) over the flat observation, then value and advantage heads."""

    def __init__(self, obs_size: int, n_actions: int, hidden_sizes: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        if obs_size < 1 or n_actions < 1 or not hidden_sizes or min(hidden_sizes) < 1:
            raise ConfigError(
                f"DuelingQNetwork: need obs_size, n_actions and hidden sizes >= 1, got "
                f"{obs_size}, {n_actions}, {tuple(hidden_sizes)}"
            )
        self.obs_size = int(obs_size)
        self.n_actions = int(n_actions)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        layers: list[nn.Module] = []
        width = self.obs_size
        for h in self.hidden_sizes:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.trunk = nn.Sequential(*layers)
        self.value_head = nn.Linear(width, 1)
        self.advantage_head = nn.Linear(width, self.n_actions)

    def forward(self, obs: torch.Tensor) -> DuelingOutput:
        features = self.trunk(obs)
        value = self.value_head(features)
        advantage = self.advantage_head(features)
        q = value + advantage - advantage.mean(dim=1, keepdim=True)
        return DuelingOutput(q=q, value=value, advantage=advantage)

    def config_dict(self) -> dict[str, Any]:
        """Constructor arguments (the architecture), as stored in a checkpoint's ``model_config``."""
        return {"obs_size": self.obs_size, "n_actions": self.n_actions, "hidden_sizes": list(self.hidden_sizes)}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> DuelingQNetwork:
        return cls(int(config["obs_size"]), int(config["n_actions"]), [int(h) for h in config["hidden_sizes"]])
