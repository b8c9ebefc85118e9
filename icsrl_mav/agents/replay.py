"""A preallocated ring buffer of transitions, filled from the native vector env.

The vector env autoresets on the same step (``AutoresetMode.SAME_STEP``): where a row's episode
ended, the observation it returns is already the next episode's first. The transition that
ended the episode must point at the episode's last observation instead, which the env hands
over in ``infos["final_obs"]`` (rows flagged by ``infos["_final_obs"]``);
:func:`next_observations` makes that substitution, so no stored transition crosses an episode
boundary.

Only ``terminated`` is stored as ``done``: a truncated episode (the time limit) did not reach
a terminal state, so its target still bootstraps from ``next_obs`` (the gymnasium contract).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from icsrl_mav.errors import ConfigError


@dataclass(frozen=True)
class ReplayBatch:
    """``B`` sampled transitions as tensors."""

    obs: torch.Tensor
    """``(B, obs_size)`` float32."""
    actions: torch.Tensor
    """``(B,)`` int64."""
    rewards: torch.Tensor
    """``(B,)`` float32."""
    next_obs: torch.Tensor
    """``(B, obs_size)`` float32: the episode's last observation where it ended."""
    dones: torch.Tensor
    """``(B,)`` float32: 1 where the transition terminated (not where it was truncated)."""


def next_observations(next_obs: np.ndarray, infos: Mapping[str, Any]) -> np.ndarray:
    """The true successor of each row: ``next_obs``, or ``infos["final_obs"]`` where an episode ended."""
    if "_final_obs" not in infos:
        return next_obs
    ended = np.asarray(infos["_final_obs"], dtype=bool)
    out = next_obs.copy()
    out[ended] = np.asarray(infos["final_obs"])[ended]
    return out


class ReplayBuffer:
    """``capacity`` transitions in preallocated numpy arrays; the oldest are overwritten first.

    Sampling is uniform over the stored transitions, from a generator seeded at construction.
    """

    def __init__(self, capacity: int, obs_size: int, seed: int | None = None, device: str = "cpu") -> None:
        if capacity < 1 or obs_size < 1:
            raise ConfigError(f"ReplayBuffer: capacity and obs_size must be >= 1, got {capacity}, {obs_size}")
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.rng = np.random.default_rng(seed)
        self.device = torch.device(device)
        self._pos = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Store ``N`` transitions (one per row). ``next_obs`` must already be the true successors
        (see :func:`next_observations`); ``terminated`` excludes truncation."""
        n = len(actions)
        if n > self.capacity:
            raise ConfigError(f"ReplayBuffer.add: {n} transitions exceed the capacity {self.capacity}")
        rows = (self._pos + np.arange(n)) % self.capacity
        self.obs[rows] = obs
        self.actions[rows] = actions
        self.rewards[rows] = rewards
        self.next_obs[rows] = next_obs
        self.dones[rows] = terminated
        self._pos = (self._pos + n) % self.capacity
        self._size = min(self._size + n, self.capacity)

    def add_vector_step(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        infos: Mapping[str, Any],
    ) -> None:
        """Store one step of the vector env as it returned it (substituting ``final_obs``)."""
        self.add(obs, actions, rewards, next_observations(next_obs, infos), terminated)

    def sample(self, batch_size: int) -> ReplayBatch:
        """``batch_size`` transitions drawn uniformly (with replacement)."""
        if self._size == 0:
            raise ConfigError("ReplayBuffer.sample: the buffer is empty")
        idx = self.rng.integers(0, self._size, size=batch_size)

        def put(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a[idx]).to(self.device)

        return ReplayBatch(
            obs=put(self.obs),
            actions=put(self.actions),
            rewards=put(self.rewards),
            next_obs=put(self.next_obs),
            dones=put(self.dones),
        )
