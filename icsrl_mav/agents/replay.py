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

With ``n_step`` > 1 (:class:`NStepWindow`) a stored transition spans up to ``n`` steps of one
row: ``(s_t, a_t, r_t + gamma r_{t+1} + ... , s_{t+k}, done, gamma^k)``, ``k = n`` or fewer where
the episode ended first; its target bootstraps with the stored ``gamma^k`` instead of ``gamma``.

Samplers pick the rows of a learner's batch: :class:`UniformSampler` (every learner from the
whole replay) and :class:`LabelSampler` (learner ``k`` from the transitions labelled ``k``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from icsrl_mav.agents.config import DQNConfig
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
    discounts: torch.Tensor | None = None
    """``(B,)`` float32 ``gamma^k`` of each n-step transition (None: one-step, the config's gamma)."""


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
    per transition. ``discounted``: each transition also stores its bootstrap discount (n-step
    returns). Sampling draws from a generator seeded at construction.
    """

    def __init__(
        self,
        capacity: int,
        obs_size: int | Mapping[str, int],
        seed: np.random.SeedSequence | int | None = None,
        device: str = "cpu",
        *,
        reward_columns: int = 1,
        discounted: bool = False,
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
        self.discounts = np.zeros(capacity, dtype=np.float32) if discounted else None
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
        discounts: np.ndarray | None = None,
    ) -> None:
        """Store ``N`` transitions (one per row). ``obs`` / ``next_obs``: the ``plain`` view's
        ``(N, size)``, or ``{view: (N, size)}``; ``next_obs`` must already be the true successors (see
        :func:`next_observations`). ``rewards``: ``(N,)`` or ``(N, reward_columns)``;
        ``terminated`` excludes truncation; ``labels``: ``(N,)``; ``discounts`` ``(N,)``: given
        exactly when the buffer was built ``discounted``."""
        n = len(actions)
        if n > self.capacity:
            raise ConfigError(f"ReplayBuffer.add: {n} transitions exceed the capacity {self.capacity}")
        if (discounts is None) != (self.discounts is None):
            raise ConfigError("ReplayBuffer.add: discounts must be given exactly when the buffer is discounted")
        rows = (self._pos + np.arange(n)) % self.capacity
        obs_views, next_views = self._views(obs), self._views(next_obs)
        for view in self.obs:
            self.obs[view][rows] = obs_views[view]
            self.next_obs[view][rows] = next_views[view]
        self.actions[rows] = actions
        self.rewards[rows] = np.reshape(rewards, (n, -1))
        self.dones[rows] = terminated
        self.labels[rows] = labels
        if self.discounts is not None:
            self.discounts[rows] = discounts
        self._pos = (self._pos + n) % self.capacity
        self._size = min(self._size + n, self.capacity)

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
            discounts=None if self.discounts is None else put(self.discounts[idx]),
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


@dataclass(frozen=True)
class NStepTransitions:
    """The transitions an :class:`NStepWindow` completed on one vector step (``M`` rows, any order)."""

    obs: dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    """``(M, columns)`` discounted sums of up to ``n`` rewards."""
    next_obs: dict[str, np.ndarray]
    dones: np.ndarray
    labels: np.ndarray
    discounts: np.ndarray
    """``(M,)`` ``gamma^k``, ``k`` the steps the transition spans."""

    def store(self, replay: ReplayBuffer) -> None:
        """Add them to ``replay`` (built ``discounted``)."""
        if len(self.actions):
            replay.add(self.obs, self.actions, self.rewards, self.next_obs, self.dones, self.labels, self.discounts)


class NStepWindow:
    """Each row's last ``n`` one-step transitions, held back until they make an n-step one.

    :meth:`push` takes one vector step of ``rows`` one-step transitions and returns those it
    completes: on a row with ``n`` held, the oldest becomes ``(s_t, a_t, sum_i gamma^i r_{t+i},
    s_{t+n}, done_{t+n-1}, gamma^n)``; on a row whose episode ended (on any outcome: a truncated
    one bootstraps from its last observation), every held transition is completed with the steps
    left to the end (``gamma^k``, ``k <= n``) and the row starts empty. ``n`` = 1 passes each
    transition through with ``gamma``. The rewards are summed in float64 and stored as float32.
    Transitions still held when training stops are never stored.
    """

    def __init__(self, n: int, gamma: float, rows: int, obs_size: Mapping[str, int], reward_columns: int) -> None:
        if n < 1 or rows < 1:
            raise ConfigError(f"NStepWindow: n and rows must be >= 1, got {n}, {rows}")
        self.n, self.gamma = int(n), float(gamma)
        self.obs = {view: np.zeros((rows, n, size), np.float32) for view, size in obs_size.items()}
        self.actions = np.zeros((rows, n), np.int64)
        self.rewards = np.zeros((rows, n, reward_columns), np.float64)
        self.labels = np.zeros((rows, n), np.int64)
        self.held = np.zeros(rows, np.int64)
        """Transitions held per row (0..n-1 between pushes)."""
        self._powers = self.gamma ** np.arange(n)

    def push(
        self,
        obs: Mapping[str, np.ndarray],
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: Mapping[str, np.ndarray],
        dones: np.ndarray,
        ended: np.ndarray,
        labels: np.ndarray | int = 0,
    ) -> NStepTransitions:
        """One vector step (``next_obs`` the true successors, ``dones`` terminal, ``ended`` any end,
        ``rewards`` ``(rows,)`` or ``(rows, columns)``); the n-step transitions it completes."""
        rows = np.arange(len(self.held))
        slot = self.held
        for view, arr in self.obs.items():
            arr[rows, slot] = obs[view]
        self.actions[rows, slot] = actions
        self.rewards[rows, slot] = np.reshape(rewards, (len(rows), -1))
        self.labels[rows, slot] = labels
        self.held = self.held + 1
        ended = np.asarray(ended, dtype=bool)
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        full = np.flatnonzero((self.held == self.n) & ~ended)
        if full.size:
            returns = np.einsum("rnc,n->rc", self.rewards[full], self._powers)
            parts.append((full, np.zeros(full.size, np.int64), returns, np.full(full.size, self.n)))
        for row in np.flatnonzero(ended):
            k = int(self.held[row])
            returns = np.zeros((k, self.rewards.shape[2]))
            tail = np.zeros(self.rewards.shape[2])
            for i in range(k - 1, -1, -1):
                tail = self.rewards[row, i] + self.gamma * tail
                returns[i] = tail
            parts.append((np.full(k, row), np.arange(k), returns, np.arange(k, 0, -1)))
        out = self._gather(parts, next_obs, np.asarray(dones, np.float32))
        if full.size:
            for arr in (*self.obs.values(), self.actions, self.rewards, self.labels):
                arr[full, :-1] = arr[full, 1:]
            self.held[full] -= 1
        self.held[ended] = 0
        return out

    def _gather(self, parts: list, next_obs: Mapping[str, np.ndarray], dones: np.ndarray) -> NStepTransitions:
        """The transitions ``parts`` name: (rows, held slot, returns, steps spanned) each."""
        if not parts:
            row = slot = span = np.zeros(0, np.int64)
            returns = np.zeros((0, self.rewards.shape[2]))
        else:
            row, slot, returns, span = (np.concatenate(p) for p in zip(*parts, strict=True))
        return NStepTransitions(
            obs={view: arr[row, slot] for view, arr in self.obs.items()},
            actions=self.actions[row, slot],
            rewards=returns.astype(np.float32),
            next_obs={view: np.asarray(arr)[row] for view, arr in next_obs.items()},
            dones=dones[row],
            labels=self.labels[row, slot],
            discounts=(self.gamma ** np.asarray(span, np.float64)).astype(np.float32),
        )


def make_replay(
    config: DQNConfig,
    obs_size: Mapping[str, int],
    seed: np.random.SeedSequence,
    reward_columns: int = 1,
    device: str = "cpu",
) -> tuple[ReplayBuffer, NStepWindow | None]:
    """The replay of a run of ``config`` (batches on ``device``) and, with ``n_step`` > 1, the window
    in front of it (None: one-step transitions go straight in, with no discount column)."""
    n = config.n_step
    replay = ReplayBuffer(config.buffer_size, obs_size, seed, device, reward_columns=reward_columns, discounted=n > 1)
    window = NStepWindow(n, config.gamma, config.num_envs, obs_size, reward_columns) if n > 1 else None
    return replay, window


def store_step(
    replay: ReplayBuffer,
    window: NStepWindow | None,
    obs: Mapping[str, np.ndarray],
    actions: np.ndarray,
    rewards: np.ndarray,
    next_obs: Mapping[str, np.ndarray],
    dones: np.ndarray,
    ended: np.ndarray,
    labels: np.ndarray | int = 0,
) -> None:
    """One vector step into ``replay`` (``next_obs`` the true successors, ``dones`` terminal, ``ended``
    any end): as it is, or the n-step transitions it completes through ``window``."""
    if window is None:
        replay.add(obs, actions, rewards, next_obs, dones, labels)
    else:
        window.push(obs, actions, rewards, next_obs, dones, ended, labels).store(replay)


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
