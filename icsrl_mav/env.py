"""Gymnasium environments over :mod:`icsrl_mav.world`.

Registered ids, one per scenario in ``icsrl_mav.scenario.SCENARIOS`` (importing this module
registers them; ``gymnasium.make("icsrl_mav.env:icsrl/Infiltration-static-v0")`` imports it for
you, so ``import icsrl_mav`` itself stays free of gymnasium):

- ``icsrl/Infiltration-static-v0``: target fixed.
- ``icsrl/Infiltration-dynamic-v0``: target relocates at random during the episode.
- ``icsrl/Infiltration-contested-v0``: static, friendly sensor range cut to 1.5 km.

The observation is ``ObservationLayout.encode(World.decision_input())`` clipped to
``+-OBS_BOUND``: the same encoding a learned method applies to its ``DecisionInput`` in
evaluation and live flight.

``gymnasium.make(id)`` gives :class:`InfiltrationEnv` (one world);
``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` gives the
native :class:`InfiltrationVectorEnv` (N worlds in one numpy state), and
``vectorization_mode="sync"`` gymnasium's ``SyncVectorEnv`` of the single env.

Autoreset: the native vector env uses ``AutoresetMode.SAME_STEP``. When a sub-env's episode
ends, the returned observation of that row is already the first observation of the next
episode; the last observation is in ``infos["final_obs"]`` and the episode summary in
``infos["episode"]`` (rows flagged by ``infos["_final_obs"]`` / ``infos["_episode"]``).
Every step's ``infos["reward_terms"]`` is the world's raw :class:`~icsrl_mav.world.RewardTerms`
(arrays over all rows), so a trainer can score other :class:`RewardWeights` on the same step.
This is what off-policy training wants: ``(obs, action, reward, final_obs, terminated)``
is a valid transition with no dummy step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.observation import ACCEL_LEVELS, TURN_LEVELS, ObservationLayout, action_grid
from icsrl_mav.scenario import SCENARIOS, ScenarioConfig, ScenarioMix, get_scenario
from icsrl_mav.world import (
    OUT_OF_AREA,
    OUTCOMES,
    RUNNING,
    SHOT_DOWN,
    SUCCESS,
    TIMEOUT,
    RewardTerms,
    RewardWeights,
    World,
)
from icsrl_mav.world.mixed import RowSplit

__all__ = [
    "ACCEL_LEVELS",
    "OBS_BOUND",
    "TURN_LEVELS",
    "InfiltrationEnv",
    "InfiltrationVectorEnv",
    "MixedVectorEnv",
    "action_grid",
]

OBS_BOUND = 5.0
"""Observations are clipped to [-OBS_BOUND, OBS_BOUND]; normalised features stay well inside."""


def clip_observation(obs: np.ndarray) -> np.ndarray:
    """The env's observation from an encoded one (what a learned method must feed its network)."""
    return np.clip(obs, -OBS_BOUND, OBS_BOUND)


def _config(scenario: str | ScenarioConfig) -> ScenarioConfig:
    return get_scenario(scenario) if isinstance(scenario, str) else scenario


def _terminal_flags(outcome: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    terminated = (outcome == SUCCESS) | (outcome == SHOT_DOWN) | (outcome == OUT_OF_AREA)
    truncated = outcome == TIMEOUT
    return terminated, truncated


class _WorldEnv:
    """What both envs share: the world behind them and its clipped observation."""

    _world: World | None

    @property
    def world(self) -> World:
        if self._world is None:
            raise gym.error.ResetNeeded("call reset() before using the world")
        return self._world

    def _observe(self, rows: np.ndarray | None = None) -> np.ndarray:
        obs = self.world.observe(rows)  # a new array: clip_observation's clip, in place
        return np.clip(obs, -OBS_BOUND, OBS_BOUND, out=obs)


class InfiltrationEnv(_WorldEnv, gym.Env[np.ndarray, np.int64]):
    """One UAV infiltration episode (the paper's Sec. 5.1 scenario).

    ## Action space
    ``Discrete(15)``: a 3 x 5 grid of (longitudinal acceleration, turn rate), see
    :func:`action_grid`. Limits (a_max, w_max, lateral acceleration) are applied by the world.

    ## Observation space
    ``Box(-5, 5, (42,), float32)``: 12 own/target features followed by 5 hostile slots of 6
    features, nearest visible hostile first, masked to zero beyond the 2 km sensor range.
    ``ObservationLayout.names()`` names every index; ``docs/scenario.md`` tabulates them.

    ## Rewards
    ``RewardWeights.total``: R_nav + R_threat + R_const (paper Eq. 9-12). ``info["reward_terms"]``
    carries the raw terms.

    ## Episode end
    Terminated on success (within 1 km of the target), when the time under attack exceeds
    T_safe, or on leaving the area; truncated at the scenario's time limit. ``info["outcome"]``
    names which.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(self, scenario: str | ScenarioConfig = "static", weights: RewardWeights | None = None) -> None:
        self.config = _config(scenario)
        self.weights = weights or RewardWeights()
        self.grid = action_grid(self.config)
        self.action_space = spaces.Discrete(len(self.grid))
        self._world: World | None = None
        size = World.obs_size(self.config)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(size,), dtype=np.float32)

    def _obs(self) -> np.ndarray:
        return self._observe()[0]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        world_seed = int(self.np_random.integers(2**63 - 1))
        self._world = World(self.config, 1, seed=world_seed)
        return self._obs(), {"outcome": OUTCOMES[RUNNING]}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(np.int64(action)):
            raise InputError(f"InfiltrationEnv.step: action {action!r} is not in {self.action_space}")
        if self.world.done[0]:
            raise gym.error.ResetNeeded("episode has ended; call reset()")
        terms = self.world.step(self.grid[int(action)][None, :])
        terminated, truncated = _terminal_flags(self.world.outcome)
        info = {
            "outcome": OUTCOMES[int(self.world.outcome[0])],
            "reward_terms": {k: float(v[0]) for k, v in vars(terms).items()},
            "exposure_events": int(self.world.exposure_events[0]),
            "t_s": float(self.world.t_s[0]),
        }
        return self._obs(), float(self.weights.total(terms)[0]), bool(terminated[0]), bool(truncated[0]), info


class InfiltrationVectorEnv(_WorldEnv, VectorEnv):
    """``num_envs`` infiltration episodes in one vectorised :class:`World` (SAME_STEP autoreset)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | ScenarioConfig = "static",
        weights: RewardWeights | None = None,
        layout: ObservationLayout | None = None,
    ) -> None:
        if num_envs < 1:
            raise ConfigError(f"InfiltrationVectorEnv: num_envs must be >= 1, got {num_envs}")
        self.config = _config(scenario)
        self.weights = weights or RewardWeights()
        self.num_envs = num_envs
        self.grid = action_grid(self.config)
        self._grid_columns = np.ascontiguousarray(self.grid.T)
        """``grid.T``: ``_grid_columns[:, actions].T`` is ``grid[actions]`` with contiguous (a, w) columns."""
        self.layout = layout or ObservationLayout.for_scenario(self.config)
        """The observation's layout: the scenario's own unless one is given (a shared one, see
        :class:`MixedVectorEnv`)."""
        size = self.layout.size
        self.single_observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(size,), dtype=np.float32)
        self.single_action_space = spaces.Discrete(len(self.grid))
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._world: World | None = None
        self._returns = np.zeros(num_envs)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        if isinstance(seed, list):
            raise ConfigError("InfiltrationVectorEnv.reset: pass one int seed (worlds share one generator)")
        super().reset(seed=seed)
        world_seed = int(self.np_random.integers(2**63 - 1))
        self._world = World(self.config, self.num_envs, seed=world_seed, layout=self.layout)
        self._returns[:] = 0.0
        return self._observe(), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise InputError(f"InfiltrationVectorEnv.step: need {self.num_envs} integer actions, got {actions!r}")
        if actions.min() < 0 or actions.max() >= len(self.grid):
            raise InputError(f"InfiltrationVectorEnv.step: actions must lie in [0, {len(self.grid)})")
        world = self.world
        terms = world.step(self._grid_columns[:, actions].T)
        rewards = self.weights.total(terms)
        self._returns += rewards
        terminated, truncated = _terminal_flags(world.outcome)
        done = terminated | truncated
        obs = self._observe()
        # The raw terms let one step score several reward weightings (one per expert).
        infos: dict[str, Any] = {"reward_terms": terms}
        if done.any():
            rows = np.flatnonzero(done)
            stats = world.episode_stats()
            infos["final_obs"] = obs.copy()
            infos["_final_obs"] = done.copy()
            infos["episode"] = {
                "return": self._returns.copy(),
                "outcome": stats.outcome,
                "length": world.steps.copy(),
                "exposure_events": stats.exposure_events,
                "exposure_time_s": stats.exposure_time_s,
                "path_length_m": stats.path_length_m,
            }
            infos["_episode"] = done.copy()
            world.reset(done)
            self._returns[done] = 0.0
            obs[rows] = self._observe(rows)
        return obs, rewards, terminated, truncated, infos


class MixedVectorEnv(VectorEnv):
    """``num_envs`` worlds split evenly among the scenarios of a :class:`ScenarioMix` (SAME_STEP autoreset).

    Rows ``[0, n_0)`` fly the first member, the next ``n_1`` the second, and so on (``n_i`` differ by
    at most one). Every member is observed through one shared layout
    (:meth:`ObservationLayout.shared`: the scale of hostile positions is the largest sensor range
    among them), so one network reads them all. Steps, rewards, flags and ``infos`` are those of
    :class:`InfiltrationVectorEnv`, concatenated; ``infos["episode"]["scenario"]`` holds each
    row's member index. Members must share the action grid.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(self, num_envs: int, mix: ScenarioMix, weights: RewardWeights | None = None) -> None:
        members = mix.members
        self.mix = mix
        self.layout = ObservationLayout.shared(members)
        grids = [action_grid(c) for c in members]
        for config, grid in zip(members, grids, strict=True):
            if not np.array_equal(grid, grids[0]):
                raise ConfigError(f"MixedVectorEnv: {config.name!r} has another action grid than {members[0].name!r}")
        self.num_envs = num_envs
        self.split = RowSplit(num_envs, len(members))
        self.envs = [
            InfiltrationVectorEnv(n, config, weights, self.layout)
            for n, config in zip(self.split.counts, members, strict=True)
        ]
        self.scenario_index = self.split.member
        """``(num_envs,)``: the member each row flies."""
        self.grid = grids[0]
        self.single_observation_space = self.envs[0].single_observation_space
        self.single_action_space = self.envs[0].single_action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        if isinstance(seed, list):
            raise ConfigError("MixedVectorEnv.reset: pass one int seed")
        seeds: list[int | None] = [None] * len(self.envs)
        if seed is not None:
            seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(len(self.envs))]
        return np.concatenate([e.reset(seed=s)[0] for e, s in zip(self.envs, seeds, strict=True)]), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise InputError(f"MixedVectorEnv.step: need {self.num_envs} actions, got shape {actions.shape}")
        parts = [e.step(actions[sl]) for e, sl in zip(self.envs, self.split.slices(), strict=True)]
        obs, rewards, terminated, truncated = (np.concatenate([p[i] for p in parts]) for i in range(4))
        infos_each = [p[4] for p in parts]
        infos: dict[str, Any] = {"reward_terms": RewardTerms.concat([i["reward_terms"] for i in infos_each])}
        ended = [i for i in infos_each if "_episode" in i]
        if ended:
            done = terminated | truncated
            infos["final_obs"] = np.concatenate(
                [i.get("final_obs", p[0]) for i, p in zip(infos_each, parts, strict=True)]
            )
            infos["_final_obs"] = done.copy()
            # Members without an ending this step contribute zero rows (masked out by `_episode`).
            template = ended[0]["episode"]
            infos["episode"] = {
                k: np.concatenate(
                    [
                        i["episode"][k] if "_episode" in i else np.zeros(e.num_envs, np.asarray(v).dtype)
                        for i, e in zip(infos_each, self.envs, strict=True)
                    ]
                )
                for k, v in template.items()
            }
            infos["episode"]["scenario"] = self.scenario_index.copy()
            infos["_episode"] = done.copy()
        return obs, rewards, terminated, truncated, infos


def register_envs() -> None:
    """Register one id per scenario with gymnasium (idempotent; runs when this module is imported)."""
    for name in SCENARIOS:
        env_id = f"icsrl/Infiltration-{name}-v0"
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="icsrl_mav.env:InfiltrationEnv",
            vector_entry_point="icsrl_mav.env:InfiltrationVectorEnv",
            kwargs={"scenario": name},
        )


register_envs()
