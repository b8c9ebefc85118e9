"""The one replay buffer of both trainers: a preallocated ring of transitions, and its samplers.

A transition holds one observation and its successor per *view* (the single network's
``plain`` S; the ensemble's ``plain`` S and, for ``ics``, ``aug`` S_aug), the action, one reward
per *column* (one; the ensemble: one per expert, each under its own reward weights), ``done``
and a *label* (the ensemble: the expert that won the transition).

The vector env autoresets on the same step (``AutoresetMode.SAME_STEP``): where a row's episode
ended, the observation it returns is already the next episode's first. The transition that
ended the episode must point at the episode's last observation instead, which the env hands
over in ``infos["final_obs"]`` (rows flagged by ``infos["_final_obs"]``);
:func:`next_observations` makes that substitution, so no stored transition crosses an episode
boundary.

Only ``terminated`` is stored as ``done``: a truncated episode (the time limit) did not reach
a terminal state, so its target still bootstraps from ``next_obs`` (the gymnasium contract).

Samplers pick the rows of a learner's batch: :class:`UniformSampler` (every learner from the
whole replay) and :class:`LabelSampler` (learner ``k`` from the transitions labelled ``k``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from icsrl_mav.errors import ConfigError

PLAIN = "plain"
"""The view of the plain observation S: the only one of a single network's replay."""
POOL_REFRESH_UPDATES = 200
""":class:`LabelSampler`: updates between rebuilds of each label's index pool (stale entries that the
ring has since overwritten with another label's transition are filtered at sampling)."""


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

    ``obs_size``: the size of the one ``plain`` view, or ``{view: size}``. ``reward_columns``: rewards
    per transition. Sampling draws from a generator seeded at construction.
    """

    def __init__(
        self,
        capacity: int,
        obs_size: int | Mapping[str, int],
        seed: np.random.SeedSequence | int | None = None,
        device: str = "cpu",
        *,
        reward_columns: int = 1,
    ) -> None:
        sizes = dict(obs_size) if isinstance(obs_size, Mapping) else {PLAIN: int(obs_size)}
        if capacity < 1 or reward_columns < 1 or not sizes or min(sizes.values()) < 1:
            raise ConfigError(
                f"ReplayBuffer: capacity, reward_columns and every obs_size must be >= 1, "
                f"got {capacity}, {reward_columns}, {sizes}"
            )
        self.capacity = int(capacity)
        self.obs = {view: np.zeros((capacity, size), dtype=np.float32) for view, size in sizes.items()}
        """``{view: (capacity, size)}`` observations."""
        self.next_obs = {view: np.zeros((capacity, size), dtype=np.float32) for view, size in sizes.items()}
        """``{view: (capacity, size)}`` true successors."""
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros((capacity, reward_columns), dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.labels = np.zeros(capacity, dtype=np.int64)
        self.rng = np.random.default_rng(seed)
        self.device = torch.device(device)
        self._pos = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        obs: np.ndarray | Mapping[str, np.ndarray],
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray | Mapping[str, np.ndarray],
        terminated: np.ndarray,
        labels: np.ndarray | int = 0,
    ) -> None:
        """Store ``N`` transitions (one per row). ``obs`` / ``next_obs``: the ``plain`` view's
        ``(N, size)``, or ``{view: (N, size)}``; ``next_obs`` must already be the true successors (see
        :func:`next_observations`). ``rewards``: ``(N,)`` or ``(N, reward_columns)``;
        ``terminated`` excludes truncation; ``labels``: ``(N,)``."""
        n = len(actions)
        if n > self.capacity:
            raise ConfigError(f"ReplayBuffer.add: {n} transitions exceed the capacity {self.capacity}")
        rows = (self._pos + np.arange(n)) % self.capacity
        obs_views, next_views = self._views(obs), self._views(next_obs)
        for view in self.obs:
            self.obs[view][rows] = obs_views[view]
            self.next_obs[view][rows] = next_views[view]
        self.actions[rows] = actions
        self.rewards[rows] = np.reshape(rewards, (n, -1))
        self.dones[rows] = terminated
        self.labels[rows] = labels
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

    def uniform_indices(self, batch_size: int) -> np.ndarray:
        """``batch_size`` rows drawn uniformly from the stored ones (with replacement)."""
        if self._size == 0:
            raise ConfigError("ReplayBuffer.sample: the buffer is empty")
        return self.rng.integers(0, self._size, size=batch_size)

    def batch(self, idx: np.ndarray, view: str = PLAIN, column: int = 0) -> ReplayBatch:
        """The transitions at rows ``idx`` as tensors: observations of ``view``, rewards of ``column``."""

        def put(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a).to(self.device)

        return ReplayBatch(
            obs=put(self.obs[view][idx]),
            actions=put(self.actions[idx]),
            rewards=put(self.rewards[idx, column]),
            next_obs=put(self.next_obs[view][idx]),
            dones=put(self.dones[idx]),
        )

    def sample(self, batch_size: int, view: str = PLAIN, column: int = 0) -> ReplayBatch:
        """``batch_size`` transitions drawn uniformly (with replacement)."""
        return self.batch(self.uniform_indices(batch_size), view, column)

    def _views(self, obs: np.ndarray | Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        if isinstance(obs, Mapping):
            return obs
        if len(self.obs) != 1:
            raise ConfigError(f"ReplayBuffer.add: one array given for the views {list(self.obs)}")
        return {PLAIN: obs}


class Sampler(Protocol):
    """Picks the replay rows of learner ``k``'s next batch (possibly fewer than asked, or none)."""

    def indices(self, k: int, updates: int) -> np.ndarray: ...


class UniformSampler:
    """Every learner draws ``batch_size`` rows uniformly from the whole replay (off-policy)."""

    def __init__(self, replay: ReplayBuffer, batch_size: int) -> None:
        self.replay, self.batch_size = replay, batch_size

    def indices(self, k: int, updates: int) -> np.ndarray:
        return self.replay.uniform_indices(self.batch_size)


class LabelSampler:
    """Learner ``k`` draws only from the transitions labelled ``k``.

    Each label's pool of rows is rebuilt every ``refresh_updates`` updates (or while empty); the
    rows that the ring has overwritten since with another label's transition are dropped from the
    draw, so a batch may hold fewer than ``batch_size`` rows, or none while the pool is empty.
    """

    def __init__(
        self, replay: ReplayBuffer, batch_size: int, n_labels: int, refresh_updates: int = POOL_REFRESH_UPDATES
    ) -> None:
        self.replay, self.batch_size, self.refresh_updates = replay, batch_size, refresh_updates
        self._pools = [np.zeros(0, np.int64) for _ in range(n_labels)]

    def indices(self, k: int, updates: int) -> np.ndarray:
        rb = self.replay
        if updates % self.refresh_updates == 0 or self._pools[k].size == 0:
            self._pools[k] = np.flatnonzero(rb.labels[: len(rb)] == k)
        pool = self._pools[k]
        if pool.size == 0:
            return pool
        idx = pool[rb.rng.integers(0, pool.size, size=self.batch_size)]
        return idx[rb.labels[idx] == k]
