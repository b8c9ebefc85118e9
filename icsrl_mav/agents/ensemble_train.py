"""Training the expert ensemble (``ca``, ``ics``): one collection loop, one shared replay, E learners.

1. seeds and threads; ``num_envs`` worlds driven directly (the world, not the gymnasium env,
   so that the *final* state of an ending episode is still there to encode as S_aug); one
   online and one target :class:`DuelingQNetwork` per expert; one replay buffer holding both
   observations (plain S and, for ``ics``, S_aug), one reward column per expert (each expert's
   :class:`RewardWeights` applied to the step's raw :class:`RewardTerms`), and the expert that
   won each transition;
2. each vector step: the ensemble acts (the max-advantage switch, epsilon-greedy per row), the
   worlds step, the transitions are stored; ending rows are reset, with their intent tracks;
3. every ``train_frequency`` vector steps, per expert ``gradient_steps`` double-DQN updates on
   its own reward column, with the batch drawn by the *scheme*:

   - ``winner`` (the paper's): only from the transitions that expert won (``k*``; on an
     exploratory step, the expert whose advantage of the taken action was largest);
   - ``shared`` (the alternative): uniformly from the whole replay, off-policy, so every expert
     learns every transition under its own reward.

4. every ``eval_interval`` env steps: a greedy evaluation of the ensemble on the same seeded
   episodes (``run_episodes``, through :class:`EnsemblePolicy`, i.e. exactly the method) and one
   log line (JSON lines, CSV and TensorBoard); with ``keep_best`` the experts of the best
   evaluation are the ones saved.

S_aug inside the loop: an :class:`IntentStage` over the ``num_envs`` rows sees every step's
measured hostiles, as the method does in evaluation. A row that restarts is reset in the stage;
its first observation (t = 0) takes constant-velocity predictions of the measured hostiles (what
a fresh stage gives at its first call), and the stage sees the row again from t = 1 on.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from icsrl_mav.agents.config import DQNConfig
from icsrl_mav.agents.dqn import set_learning_rate, td_loss, update_target
from icsrl_mav.agents.ensemble import (
    INTENT_LEADS,
    EnsemblePolicy,
    Expert,
    expert_outputs,
    load_intent_stage_factory,
    switch,
    warm_start,
    write_manifest,
)
from icsrl_mav.agents.experts import get_expert
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.replay import ReplayBatch
from icsrl_mav.agents.store import save_q_network
from icsrl_mav.agents.trainlog import postfix, run_logs
from icsrl_mav.env import OBS_BOUND
from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import DecisionInput, ObservationLayout, action_grid
from icsrl_mav.scenario import ScenarioConfig, ScenarioMix, get_training_scenario
from icsrl_mav.tracking import cv_extrapolate
from icsrl_mav.world import OUT_OF_AREA, SHOT_DOWN, SUCCESS, TIMEOUT, RewardWeights, World
from icsrl_mav.world.mixed import MixedStage, MixedWorld

SCHEMES = ("winner", "shared")
"""How experts pick their training transitions (see the module docstring)."""
DEFAULT_SCHEMES = {"ics": "winner", "ca": "shared"}
"""The scheme ``icsrl train`` uses per method unless told: the one that trained it best on the same
budget (``docs/training.md``, "Comparison": ``winner`` for ``ics``, ``shared`` for ``ca``)."""
RECENT_EPISODES = 100
POOL_REFRESH_UPDATES = 200
"""``winner`` scheme: updates between rebuilds of each expert's index pool (stale entries that the
ring has since overwritten with another expert's transition are filtered at sampling)."""


def cv_augmented(x: DecisionInput, lead_s: np.ndarray) -> DecisionInput:
    """``x`` with constant-velocity predictions of its valid hostiles at ``lead_s`` (zero elsewhere)."""
    import dataclasses

    state = np.concatenate([x.hostile_pos_m, x.hostile_vel_m_s], axis=-1)
    predicted = np.where(x.hostile_valid[..., None, None], cv_extrapolate(state, lead_s), 0.0)
    return dataclasses.replace(x, predicted_m=predicted, lead_s=np.asarray(lead_s, dtype=float).copy())


class EnsembleReplay:
    """Preallocated ring of ensemble transitions: plain and augmented observations, E reward columns."""

    def __init__(self, capacity: int, plain_size: int, aug_size: int, n_experts: int, seed: Any) -> None:
        self.capacity = capacity
        self.obs = {"plain": np.zeros((capacity, plain_size), np.float32)}
        self.next_obs = {"plain": np.zeros((capacity, plain_size), np.float32)}
        if aug_size:
            self.obs["aug"] = np.zeros((capacity, aug_size), np.float32)
            self.next_obs["aug"] = np.zeros((capacity, aug_size), np.float32)
        self.actions = np.zeros(capacity, np.int64)
        self.rewards = np.zeros((capacity, n_experts), np.float32)
        self.dones = np.zeros(capacity, np.float32)
        self.winner = np.zeros(capacity, np.int64)
        self.rng = np.random.default_rng(seed)
        self._pos = 0
        self.size = 0

    def add(
        self, obs: dict, actions: np.ndarray, rewards: np.ndarray, next_obs: dict, dones: np.ndarray, winner: np.ndarray
    ) -> None:
        rows = (self._pos + np.arange(len(actions))) % self.capacity
        for key in self.obs:
            self.obs[key][rows] = obs[key]
            self.next_obs[key][rows] = next_obs[key]
        self.actions[rows], self.rewards[rows], self.dones[rows], self.winner[rows] = actions, rewards, dones, winner
        self._pos = (self._pos + len(actions)) % self.capacity
        self.size = min(self.size + len(actions), self.capacity)

    def batch(self, idx: np.ndarray, key: str, k: int) -> ReplayBatch:
        t = torch.from_numpy
        return ReplayBatch(
            obs=t(self.obs[key][idx]),
            actions=t(self.actions[idx]),
            rewards=t(self.rewards[idx, k]),
            next_obs=t(self.next_obs[key][idx]),
            dones=t(self.dones[idx]),
        )


@dataclass
class EnsembleTrainResult:
    experts: list[Expert]
    history: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    checkpoint: Path | None = None


def _clip(obs: np.ndarray) -> np.ndarray:
    return np.clip(obs, -OBS_BOUND, OBS_BOUND)


def train_ensemble(
    config: DQNConfig,
    scenario: ScenarioConfig | ScenarioMix | str = "static",
    experts: Sequence[str] = ("nav", "main", "eva"),
    *,
    intent: bool = True,
    scheme: str = "winner",
    method: str = "ics",
    log_path: str | Path | None = None,
    csv_path: str | Path | None = None,
    tensorboard_dir: str | Path | None = None,
    checkpoint_dir: str | Path | None = None,
    command: str = "",
    progress: bool = False,
    init_from: str | Path | None = None,
) -> EnsembleTrainResult:
    """Train the experts ``experts`` together (``intent``: those whose profile uses it read S_aug).

    ``init_from``: a policy folder of the same method whose networks the run starts from (a
    polishing run, e.g. with a low ``epsilon_start`` and ``lr_end_fraction`` < 1). ``scenario`` may
    be a :class:`ScenarioMix` (or its name, ``all``): the rows are split among its members
    (:class:`~icsrl_mav.world.mixed.MixedWorld`, an intent stage each), observed in their shared
    layout, and the monitor plays ``eval_episodes`` of each member (the log holds the means and
    each member's SR / AEC)."""
    if scheme not in SCHEMES:
        raise ConfigError(f"unknown training scheme {scheme!r}; choose one of {SCHEMES}")
    scenario = get_training_scenario(scenario) if isinstance(scenario, str) else scenario
    mix = scenario if isinstance(scenario, ScenarioMix) else None
    members = list(mix.members) if mix is not None else [scenario]
    profiles = [get_expert(name) for name in experts]
    start = time.perf_counter()

    # 1. Seeds, threads, worlds, networks, replay.
    torch.set_num_threads(config.torch_threads)
    torch.manual_seed(config.seed)
    explore_seed, replay_seed, world_seed = np.random.SeedSequence(config.seed).spawn(3)
    rng = np.random.default_rng(explore_seed)
    n = config.num_envs
    # A mix: one World and one intent stage per member, side by side, observed in a shared layout.
    world: World | MixedWorld = World(scenario, n, seed=world_seed) if mix is None else MixedWorld(mix, n, world_seed)
    grid = action_grid(members[0])
    n_actions = len(grid)
    plain = ObservationLayout.shared(members)
    aug = ObservationLayout.shared(members, intent_leads=INTENT_LEADS)
    reads_aug = [intent and p.uses_intent for p in profiles]
    layouts = [aug if r else plain for r in reads_aug]
    keys = ["aug" if r else "plain" for r in reads_aug]
    stage_factories = [load_intent_stage_factory(m) for m in members] if any(reads_aug) else None
    stage: Any = None
    if stage_factories is not None:
        stage = stage_factories[0](n) if mix is None else MixedStage(world.split, stage_factories)
    lead_s = stage.lead_s if stage is not None else None

    online = [DuelingQNetwork(lay.size, n_actions, config.hidden_sizes) for lay in layouts]
    target = [DuelingQNetwork(lay.size, n_actions, config.hidden_sizes) for lay in layouts]
    names = [p.name for p in profiles]
    initial = (
        warm_start(init_from, scenario, dict(zip(names, online, strict=True)), dict(zip(names, layouts, strict=True)))
        if init_from is not None
        else None
    )
    for o, t in zip(online, target, strict=True):
        t.load_state_dict(o.state_dict())
    optimizers = [torch.optim.Adam(o.parameters(), lr=config.lr, foreach=True) for o in online]
    team = [Expert(p.name, o, lay) for p, o, lay in zip(profiles, online, layouts, strict=True)]
    rb = EnsembleReplay(config.buffer_size, plain.size, aug.size if any(reads_aug) else 0, len(team), replay_seed)
    weights = [p.weights for p in profiles]
    total_weights = RewardWeights()

    def observe(x: DecisionInput, fresh: bool = False) -> dict[str, np.ndarray]:
        obs = {"plain": _clip(plain.encode(x))}
        if stage is not None:
            obs["aug"] = _clip(aug.encode(cv_augmented(x, lead_s) if fresh else stage(x)))
        return obs

    obs = observe(world.decision_input())

    # Logging.
    history: list[dict[str, Any]] = []
    recent_return: deque[float] = deque(maxlen=RECENT_EPISODES)
    recent_success: deque[bool] = deque(maxlen=RECENT_EPISODES)
    returns = np.zeros(n)
    losses: list[list[float]] = [[] for _ in team]
    wins = np.zeros(len(team), np.int64)
    positive_steps = 0
    steps_since_log = 0
    env_steps = episodes = updates = 0
    pools: list[np.ndarray] = [np.zeros(0, np.int64) for _ in team]
    best, log = run_logs(
        config, f"train-{method}", jsonl=log_path, csv_path=csv_path, tensorboard=tensorboard_dir, progress=progress
    )

    def evaluate() -> dict[str, dict[str, Any]]:
        """The greedy ensemble on ``eval_episodes`` of each member scenario, by name."""
        from icsrl_mav.evaluate import run_episodes

        for o in online:
            o.eval()
        out = {}
        for i, member in enumerate(members):
            factory = stage_factories[i] if stage_factories is not None else None
            policy = EnsemblePolicy(team, member, "max_advantage", factory)
            out[member.name] = run_episodes(
                lambda c, s: policy,  # noqa: B023 - called inside this iteration
                member,
                config.eval_episodes,
                config.eval_seed,
            ).summary()
        for o in online:
            o.train()
        return out

    def log_entry() -> dict[str, Any]:
        nonlocal positive_steps, steps_since_log
        entry: dict[str, Any] = {
            "env_steps": env_steps,
            "episodes": episodes,
            "updates": updates,
            "epsilon": round(config.epsilon(env_steps), 4),
            "train_return_mean": float(np.mean(recent_return)) if recent_return else None,
            "train_sr": float(np.mean(recent_success)) if recent_success else None,
            "positive_reward_share": positive_steps / max(steps_since_log, 1),
        }
        for e, ls in zip(team, losses, strict=True):
            entry[f"loss_{e.name}"] = float(np.mean(ls)) if ls else None
            ls.clear()
        share = wins / max(wins.sum(), 1)
        for e, s in zip(team, share, strict=True):
            entry[f"train_share_{e.name}"] = round(float(s), 4)
        wins[:] = 0
        positive_steps = steps_since_log = 0
        if config.eval_episodes:
            each = evaluate()
            # A mix: the means over its members (each weighted alike), and each member's SR / AEC.
            entry |= {
                "eval_sr": float(np.mean([ev["success_rate"] for ev in each.values()])),
                "eval_aec": float(np.mean([ev["aec"] for ev in each.values()])),
            }
            usage = np.mean([list(ev.get("expert_usage", [])) + [0.0] * len(team) for ev in each.values()], axis=0)
            for e, s in zip(team, usage, strict=False):
                entry[f"eval_share_{e.name}"] = round(float(s), 4)
            if mix is not None:
                for name, ev in each.items():
                    entry |= {f"eval_sr_{name}": ev["success_rate"], f"eval_aec_{name}": ev["aec"]}
        entry["wall_s"] = round(time.perf_counter() - start, 2)
        return entry

    def sample(k: int) -> np.ndarray:
        if scheme == "shared":
            return rb.rng.integers(0, rb.size, size=config.batch_size)
        if updates % POOL_REFRESH_UPDATES == 0 or pools[k].size == 0:
            pools[k] = np.flatnonzero(rb.winner[: rb.size] == k)
        if pools[k].size == 0:
            return pools[k]
        idx = pools[k][rb.rng.integers(0, pools[k].size, size=config.batch_size)]
        return idx[rb.winner[idx] == k]

    with log:
        next_log = config.eval_interval
        iteration = 0
        while env_steps < config.total_env_steps and not (config.total_episodes and episodes >= config.total_episodes):
            # 2. The ensemble acts (epsilon-greedy per row); the worlds step; store.
            epsilon = config.epsilon(env_steps)
            q, value = expert_outputs(team, [obs[key] for key in keys])
            greedy = switch(q, value)
            explore = rng.random(n) < epsilon
            actions = np.where(explore, rng.integers(0, n_actions, size=n), greedy.action)
            advantage = q - value[:, :, None]
            winner = np.where(explore, advantage[np.arange(n), :, actions].argmax(axis=1), greedy.expert)
            terms = world.step(grid[actions])
            rewards = np.stack([w.total(terms) for w in weights], axis=1) * config.reward_scale
            total = total_weights.total(terms)
            returns += total
            positive_steps += int((total > 0).sum())
            steps_since_log += n
            outcome = world.outcome
            terminated = (outcome == SUCCESS) | (outcome == SHOT_DOWN) | (outcome == OUT_OF_AREA)
            timed_out = outcome == TIMEOUT
            done = terminated | timed_out
            if config.timeout_penalty:
                rewards[timed_out] += config.timeout_penalty * config.reward_scale
                terminated = done
            next_obs = observe(world.decision_input())
            rb.add(obs, actions, rewards, next_obs, terminated.astype(np.float32), winner)
            np.add.at(wins, winner, 1)
            if done.any():
                rows = np.flatnonzero(done)
                recent_return.extend(returns[rows].tolist())
                recent_success.extend((outcome[rows] == SUCCESS).tolist())
                episodes += rows.size
                returns[rows] = 0.0
                world.reset(done)
                if stage is not None:
                    stage.reset(done)
                first = observe(world.decision_input(rows), fresh=True)
                for key in next_obs:
                    next_obs[key][rows] = first[key]
            obs = next_obs
            iteration += 1
            env_steps += n

            # 3. Each expert: double-DQN updates on its own reward, batch by the scheme.
            if env_steps >= config.learning_starts and iteration % config.train_frequency == 0:
                set_learning_rate(optimizers, config.learning_rate(env_steps))
                for _ in range(config.gradient_steps):
                    for k, expert in enumerate(team):
                        idx = sample(k)
                        if idx.size < 2:
                            continue
                        loss, _ = td_loss(online[k], target[k], rb.batch(idx, keys[k], k), config)
                        optimizers[k].zero_grad()
                        loss.backward()
                        torch.nn.utils.clip_grad_norm_(expert.network.parameters(), config.max_grad_norm)
                        optimizers[k].step()
                        losses[k].append(loss.item())
                    updates += 1
                    if updates % config.target_update_interval == 0:
                        for o, t in zip(online, target, strict=True):
                            update_target(o, t, config.tau)

            # 4. Periodic greedy evaluation and log line.
            if env_steps >= next_log or env_steps >= config.total_env_steps:
                next_log += config.eval_interval
                entry = log_entry()
                history.append(entry)
                best.offer(entry, online)
                log.write(entry)
            log.advance(n, lambda: postfix(recent_success, history[-1] if history else {}, epsilon))  # noqa: B023

    selected = best.restore(online, history[-1] if history else None)
    for o in online:
        o.eval()
    wall_s = time.perf_counter() - start
    kept = best.entry or (history[-1] if history else {})
    metrics = {
        "env_steps": env_steps,
        "episodes": episodes,
        "updates": updates,
        "wall_s": round(wall_s, 1),
        "env_steps_per_s": round(env_steps / max(wall_s, 1e-9), 1),
        "final_eval": {k: v for k, v in kept.items() if k.startswith("eval")},
        "selected": selected,
        "init_from": initial,
    }
    result = EnsembleTrainResult(experts=team, history=history, metrics=metrics)
    if checkpoint_dir is not None:
        folder = Path(checkpoint_dir)
        for expert, profile in zip(team, profiles, strict=True):
            save_q_network(
                folder / expert.name,
                expert.network,
                scenario=scenario,
                layout=expert.layout,
                config=config,
                weights=profile.weights,
                command=command,
                metrics=metrics,
                extra={"method": method, "expert": expert.name, "scheme": scheme},
            )
        write_manifest(
            folder,
            [e.name for e in team],
            rule="max_advantage",
            method=method,
            scheme=scheme,
            scenario=scenario.name,
            scenario_digest=scenario.digest(),
            **({"scenarios": mix.member_names} if mix is not None else {}),
            command=command,
            seed=config.seed,
            metrics=metrics,
            dqn_config=config.to_dict(),
            history=history,
        )
        result.checkpoint = folder
    return result
