"""Training the expert ensemble (``ca``, ``ics``): one collection loop, one shared replay, E learners.

:class:`EnsembleTrainer` composes the parts: :class:`EnsembleWorlds` (the worlds, their views and
rewards), the :class:`~icsrl_mav.agents.replay.ReplayBuffer` with the scheme's sampler, one
:class:`~icsrl_mav.agents.dqn.QLearner` per expert; its :meth:`~EnsembleTrainer.run` is the loop
below. :func:`train_ensemble` runs it.

1. seeds and threads; ``num_envs`` worlds driven directly (the world, not the gymnasium env,
   so that the *final* state of an ending episode is still there to encode as S_aug); one
   online and one target :class:`DuelingQNetwork` per expert; one replay buffer holding both
   views (plain S and, for ``ics``, S_aug), one reward column per expert (each expert's
   :class:`RewardWeights` applied to the step's raw :class:`RewardTerms`), and the expert that
   won each transition as its label;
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

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from icsrl_mav.agents.config import DQNConfig
from icsrl_mav.agents.dqn import QLearner, TrainRecord, set_learning_rate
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
from icsrl_mav.agents.experts import ExpertProfile, get_expert
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.policy import clip_observations, epsilon_greedy
from icsrl_mav.agents.replay import PLAIN, LabelSampler, ReplayBuffer, Sampler, UniformSampler, make_replay, store_step
from icsrl_mav.agents.store import save_q_network
from icsrl_mav.agents.trainlog import BestSnapshot, EpisodeWindow, TrainLog, postfix, run_logs
from icsrl_mav.errors import ConfigError
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.intent.stage import IntentStage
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
AUG = "aug"
"""The replay's view of S_aug (the plain S is :data:`~icsrl_mav.agents.replay.PLAIN`)."""


def cv_augmented(x: DecisionInput, lead_s: np.ndarray) -> DecisionInput:
    """``x`` with constant-velocity predictions of its valid hostiles at ``lead_s`` (zero elsewhere)."""
    state = np.concatenate([x.hostile_pos_m, x.hostile_vel_m_s], axis=-1)
    predicted = np.where(x.hostile_valid[..., None, None], cv_extrapolate(state, lead_s), 0.0)
    return dataclasses.replace(x, predicted_m=predicted, lead_s=np.asarray(lead_s, dtype=float).copy())


def make_sampler(scheme: str, replay: ReplayBuffer, batch_size: int, n_experts: int) -> Sampler:
    """The batch rows of each expert under ``scheme``: ``winner`` its own transitions, ``shared`` all."""
    if scheme == "winner":
        return LabelSampler(replay, batch_size, n_experts)
    if scheme == "shared":
        return UniformSampler(replay, batch_size)
    raise ConfigError(f"unknown training scheme {scheme!r}; choose one of {SCHEMES}")


@dataclass
class EnsembleTrainResult:
    experts: list[Expert]
    history: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    checkpoint: Path | None = None


@dataclass(frozen=True)
class WorldStep:
    """One vector step of the training worlds, as the replay stores it and the log counts it."""

    rewards: np.ndarray
    """``(N, E)`` each expert's reward, times ``reward_scale`` (with the timeout penalty)."""
    total: np.ndarray
    """``(N,)`` the paper's total reward (unscaled, no penalty): the logged training return."""
    dones: np.ndarray
    """``(N,)`` float32: 1 where the transition is terminal (the time limit too with a penalty)."""
    ended: np.ndarray
    """``(N,)`` bool: the row's episode ended (on any outcome, the time limit included)."""
    success: np.ndarray
    """``(N,)`` bool: the row's episode ended in success."""
    next_obs: dict[str, np.ndarray]
    """``{view: (N, size)}`` the true successors (an ended episode's last observation)."""


class EnsembleWorlds:
    """The ``num_envs`` training worlds, driven directly and observed in the ``plain`` view and,
    with ``intent``, in the ``aug`` view (S_aug through an intent stage over the rows).

    The world, not the gymnasium env, so that the *final* state of an ending episode is still
    there to encode as S_aug. A :class:`ScenarioMix`: one World and one intent stage per member,
    side by side (:class:`MixedWorld`, :class:`MixedStage`), observed in a shared layout.
    """

    def __init__(
        self,
        scenario: ScenarioConfig | ScenarioMix,
        config: DQNConfig,
        seed: np.random.SeedSequence | int | None,
        weights: Sequence[RewardWeights],
        *,
        intent: bool,
    ) -> None:
        self.config = config
        self.mix = scenario if isinstance(scenario, ScenarioMix) else None
        self.members = list(self.mix.members) if self.mix is not None else [scenario]
        n = config.num_envs
        self.world: World | MixedWorld = (
            World(scenario, n, seed=seed) if self.mix is None else MixedWorld(self.mix, n, seed)
        )
        self.grid = action_grid(self.members[0])
        self.plain = ObservationLayout.shared(self.members)
        self.aug = ObservationLayout.shared(self.members, intent_leads=INTENT_LEADS)
        self.stage_factories = [load_intent_stage_factory(m) for m in self.members] if intent else None
        """One ``n -> IntentStage`` per member (the evaluation builds its own stages from them)."""
        self.stage: IntentStage | MixedStage | None = None
        if self.stage_factories is not None:
            self.stage = (
                self.stage_factories[0](n) if self.mix is None else MixedStage(self.world.split, self.stage_factories)
            )
        self.weights = list(weights)
        self.total_weights = RewardWeights()

    def view_sizes(self) -> dict[str, int]:
        """``{view: observation size}`` of the views observed."""
        return {PLAIN: self.plain.size} | ({AUG: self.aug.size} if self.stage is not None else {})

    def observe(self, x: DecisionInput, fresh: bool = False) -> dict[str, np.ndarray]:
        """``{view: (N, size)}`` of ``x``, clipped; ``fresh`` rows (t = 0) take constant-velocity
        predictions instead of the stage's (what a fresh stage gives at its first call)."""
        obs = {PLAIN: clip_observations(self.plain.encode(x))}
        if self.stage is not None:
            obs[AUG] = clip_observations(
                self.aug.encode(cv_augmented(x, self.stage.lead_s) if fresh else self.stage(x))
            )
        return obs

    def first_observations(self) -> dict[str, np.ndarray]:
        """The observations of the worlds as they are (the first step)."""
        return self.observe(self.world.decision_input())

    def step(self, actions: np.ndarray) -> WorldStep:
        """Step every world by the grid's commands of ``actions`` ``(N,)``; the ended rows stay ended
        (their last state observed) until :meth:`restart`."""
        config = self.config
        terms = self.world.step(self.grid[actions])
        rewards = np.stack([w.total(terms) for w in self.weights], axis=1) * config.reward_scale
        outcome = self.world.outcome
        terminated = (outcome == SUCCESS) | (outcome == SHOT_DOWN) | (outcome == OUT_OF_AREA)
        timed_out = outcome == TIMEOUT
        ended = terminated | timed_out
        if config.timeout_penalty:
            rewards[timed_out] += config.timeout_penalty * config.reward_scale
            terminated = ended
        return WorldStep(
            rewards=rewards,
            total=self.total_weights.total(terms),
            dones=terminated.astype(np.float32),
            ended=ended,
            success=outcome == SUCCESS,
            next_obs=self.observe(self.world.decision_input()),
        )

    def restart(self, step: WorldStep) -> dict[str, np.ndarray]:
        """The observations to act on next: ``step.next_obs`` (overwritten in place, so store it
        first) with each ended row reset to its new episode's first observation."""
        if not step.ended.any():
            return step.next_obs
        rows = np.flatnonzero(step.ended)
        self.world.reset(step.ended)
        if self.stage is not None:
            self.stage.reset(step.ended)
        first = self.observe(self.world.decision_input(rows), fresh=True)
        for view in step.next_obs:
            step.next_obs[view][rows] = first[view]
        return step.next_obs


class EnsembleTrainer:
    """The experts ``experts`` trained together; :meth:`run` trains them. The arguments are
    :func:`train_ensemble`'s; construction does step 1 (seeds, threads, worlds, networks, replay)."""

    def __init__(
        self,
        config: DQNConfig,
        scenario: ScenarioConfig | ScenarioMix | str = "static",
        experts: Sequence[str | ExpertProfile] = ("nav", "main", "eva"),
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
    ) -> None:
        if scheme not in SCHEMES:
            raise ConfigError(f"unknown training scheme {scheme!r}; choose one of {SCHEMES}")
        self.config, self.scheme, self.method = config, scheme, method
        self.scenario = get_training_scenario(scenario) if isinstance(scenario, str) else scenario
        self.profiles = [e if isinstance(e, ExpertProfile) else get_expert(e) for e in experts]
        self.logs = {"jsonl": log_path, "csv_path": csv_path, "tensorboard": tensorboard_dir, "progress": progress}
        self.checkpoint_dir, self.command = checkpoint_dir, command
        self.start = time.perf_counter()

        # 1. Seeds, threads, worlds, networks, replay.
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(config.seed)
        explore_seed, replay_seed, world_seed = np.random.SeedSequence(config.seed).spawn(3)
        self.rng = np.random.default_rng(explore_seed)
        reads_aug = [intent and p.uses_intent for p in self.profiles]
        weights = [p.weights for p in self.profiles]
        self.worlds = EnsembleWorlds(self.scenario, config, world_seed, weights, intent=any(reads_aug))
        self.views = [AUG if r else PLAIN for r in reads_aug]
        layouts = [self.worlds.aug if r else self.worlds.plain for r in reads_aug]
        n_actions = len(self.worlds.grid)
        online = [DuelingQNetwork(lay.size, n_actions, config.hidden_sizes) for lay in layouts]
        target = [DuelingQNetwork(lay.size, n_actions, config.hidden_sizes) for lay in layouts]
        names = [p.name for p in self.profiles]
        self.record = TrainRecord()
        if init_from is not None:
            networks, views = dict(zip(names, online, strict=True)), dict(zip(names, layouts, strict=True))
            self.record.init_from = warm_start(init_from, self.scenario, networks, views)
        self.learners = [QLearner(o, t, config) for o, t in zip(online, target, strict=True)]
        self.online = online
        self.team = [Expert(name, o, lay) for name, o, lay in zip(names, online, layouts, strict=True)]
        self.replay, self.n_step = make_replay(config, self.worlds.view_sizes(), replay_seed, len(self.team))
        self.sampler = make_sampler(scheme, self.replay, config.batch_size, len(self.team))

        # What the log counts between its entries.
        self.window = EpisodeWindow()
        self.returns = np.zeros(config.num_envs)
        self.losses: list[list[float]] = [[] for _ in self.team]
        self.wins = np.zeros(len(self.team), np.int64)
        self.positive_steps = self.steps_since_log = 0

    def run(self) -> EnsembleTrainResult:
        """Steps 2-4 until ``total_env_steps`` (or ``total_episodes``); then the kept experts, saved."""
        config, record = self.config, self.record
        obs = self.worlds.first_observations()
        best, log = run_logs(config, f"train-{self.method}", **self.logs)
        with log:
            next_log = config.eval_interval
            if config.eval_at_start:  # 1b. The starting networks, a candidate of keep_best too.
                self.log_interval(best, log)
            while not config.finished(record.env_steps, record.episodes):
                # 2. The ensemble acts (epsilon-greedy per row); the worlds step; store; restart.
                epsilon = config.epsilon(record.env_steps)
                actions, winner = self.act(obs, epsilon)
                step = self.worlds.step(actions)
                store_step(
                    self.replay, self.n_step, obs, actions, step.rewards, step.next_obs, step.dones, step.ended, winner
                )
                self.count(step, winner)
                obs = self.worlds.restart(step)
                # 3. Each expert: double-DQN updates on its own reward, batch by the scheme.
                if config.updates_due(record.env_steps, record.vector_steps):
                    self.learn()
                # 4. Periodic greedy evaluation and log line (and one at the end).
                if record.env_steps >= next_log or record.env_steps >= config.total_env_steps:
                    next_log += config.eval_interval
                    self.log_interval(best, log)
                log.advance(config.num_envs, lambda: self.postfix(epsilon))  # noqa: B023
        self.select(best)
        return self.save()

    def act(self, obs: dict[str, np.ndarray], epsilon: float) -> tuple[np.ndarray, np.ndarray]:
        """``(actions, winner)`` ``(N,)``: the max-advantage switch, epsilon-greedy per row; on an
        exploratory row the winner is the expert whose advantage of the taken action is largest."""
        q, value = expert_outputs(self.team, [obs[view] for view in self.views])
        greedy = switch(q, value)
        actions, explore = epsilon_greedy(self.rng, epsilon, greedy.action, len(self.worlds.grid))
        advantage = q - value[:, :, None]
        n = len(actions)
        return actions, np.where(explore, advantage[np.arange(n), :, actions].argmax(axis=1), greedy.expert)

    def count(self, step: WorldStep, winner: np.ndarray) -> None:
        """The step in the counters, the returns and the log's interval statistics."""
        n = self.config.num_envs
        self.returns += step.total
        self.positive_steps += int((step.total > 0).sum())
        self.steps_since_log += n
        np.add.at(self.wins, winner, 1)
        if step.ended.any():
            rows = np.flatnonzero(step.ended)
            self.window.add(self.returns[rows], step.success[rows])
            self.record.episodes += rows.size
            self.returns[rows] = 0.0
        self.record.vector_steps += 1
        self.record.env_steps += n

    def learn(self) -> None:
        """``gradient_steps`` rounds: each expert one update on its scheme's batch of its own reward
        column (skipped while the batch has fewer than 2 rows); the targets follow every
        ``target_update_interval`` rounds."""
        config, record = self.config, self.record
        set_learning_rate([learner.optimizer for learner in self.learners], config.learning_rate(record.env_steps))
        for _ in range(config.gradient_steps):
            for k, learner in enumerate(self.learners):
                idx = self.sampler.indices(k, record.updates)
                if idx.size < 2:
                    continue
                loss, _ = learner.update(self.replay.batch(idx, self.views[k], k))
                self.losses[k].append(loss.item())
            record.updates += 1
            if record.updates % config.target_update_interval == 0:
                for learner in self.learners:
                    learner.sync_target()

    def log_interval(self, best: BestSnapshot, log: TrainLog) -> None:
        """One log entry: the counters, the interval's losses, positive-reward and win shares, and a
        greedy evaluation (a mix: the means over its members and each member's SR / AEC)."""
        config, team = self.config, self.team
        entry: dict[str, Any] = self.record.counters(config) | self.window.fields()
        entry["positive_reward_share"] = self.positive_steps / max(self.steps_since_log, 1)
        for e, ls in zip(team, self.losses, strict=True):
            entry[f"loss_{e.name}"] = float(np.mean(ls)) if ls else None
            ls.clear()
        share = self.wins / max(self.wins.sum(), 1)
        for e, s in zip(team, share, strict=True):
            entry[f"train_share_{e.name}"] = round(float(s), 4)
        self.wins[:] = 0
        self.positive_steps = self.steps_since_log = 0
        if config.eval_episodes:
            each = self.evaluate()
            entry |= {
                "eval_sr": float(np.mean([ev["success_rate"] for ev in each.values()])),
                "eval_aec": float(np.mean([ev["aec"] for ev in each.values()])),
            }
            usage = np.mean([list(ev.get("expert_usage", [])) + [0.0] * len(team) for ev in each.values()], axis=0)
            for e, s in zip(team, usage, strict=False):
                entry[f"eval_share_{e.name}"] = round(float(s), 4)
            if self.worlds.mix is not None:
                for name, ev in each.items():
                    entry |= {f"eval_sr_{name}": ev["success_rate"], f"eval_aec_{name}": ev["aec"]}
        entry["wall_s"] = round(time.perf_counter() - self.start, 2)
        self.record.history.append(entry)
        best.offer(entry, self.online)
        log.write(entry)

    def evaluate(self) -> dict[str, dict[str, Any]]:
        """The greedy ensemble on ``eval_episodes`` of each member scenario, by name."""
        factories = self.worlds.stage_factories
        for o in self.online:
            o.eval()
        out = {}
        for i, member in enumerate(self.worlds.members):
            policy = EnsemblePolicy(self.team, member, "max_advantage", factories[i] if factories else None)
            out[member.name] = run_episodes(
                lambda c, s: policy,  # noqa: B023 - called inside this iteration
                member,
                self.config.eval_episodes,
                self.config.eval_seed,
            ).summary()
        for o in self.online:
            o.train()
        return out

    def postfix(self, epsilon: float) -> dict[str, str]:
        """The progress bar's postfix."""
        return postfix(self.window.successes, self.record.history[-1] if self.record.history else {}, epsilon)

    def select(self, best: BestSnapshot) -> None:
        """The kept experts (``keep_best``: the best monitored ones) in eval mode, and their record."""
        record = self.record
        record.selected = best.restore(self.online, record.history[-1] if record.history else None)
        for o in self.online:
            o.eval()
        record.wall_s = time.perf_counter() - self.start
        kept = best.entry or (record.history[-1] if record.history else {})
        record.final_eval = {k: v for k, v in kept.items() if k.startswith("eval")}

    def save(self) -> EnsembleTrainResult:
        """The result; the experts and the manifest in ``checkpoint_dir`` (if given)."""
        record, scenario, mix = self.record, self.scenario, self.worlds.mix
        metrics = record.metrics()
        result = EnsembleTrainResult(experts=self.team, history=record.history, metrics=metrics)
        if self.checkpoint_dir is None:
            return result
        folder = Path(self.checkpoint_dir)
        for expert, profile in zip(self.team, self.profiles, strict=True):
            save_q_network(
                folder / expert.name,
                expert.network,
                scenario=scenario,
                layout=expert.layout,
                config=self.config,
                weights=profile.weights,
                command=self.command,
                metrics=metrics,
                extra={"method": self.method, "expert": expert.name, "scheme": self.scheme},
            )
        write_manifest(
            folder,
            [e.name for e in self.team],
            rule="max_advantage",
            method=self.method,
            scheme=self.scheme,
            scenario=scenario.name,
            scenario_digest=scenario.digest(),
            **({"scenarios": mix.member_names} if mix is not None else {}),
            command=self.command,
            seed=self.config.seed,
            metrics=metrics,
            dqn_config=self.config.to_dict(),
            history=record.history,
        )
        result.checkpoint = folder
        return result


def train_ensemble(
    config: DQNConfig,
    scenario: ScenarioConfig | ScenarioMix | str = "static",
    experts: Sequence[str | ExpertProfile] = ("nav", "main", "eva"),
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

    ``experts``: names from :data:`~icsrl_mav.agents.experts.EXPERTS`, or profiles (a name's
    profile with other reward weights: :func:`~icsrl_mav.agents.experts.with_weights`).

    ``init_from``: a policy folder of the same method whose networks the run starts from (a
    polishing run, e.g. with a low ``epsilon_start`` and ``lr_end_fraction`` < 1). ``scenario`` may
    be a :class:`ScenarioMix` (or its name, ``all``): the rows are split among its members
    (:class:`~icsrl_mav.world.mixed.MixedWorld`, an intent stage each), observed in their shared
    layout, and the monitor plays ``eval_episodes`` of each member (the log holds the means and
    each member's SR / AEC)."""
    return EnsembleTrainer(
        config,
        scenario,
        experts,
        intent=intent,
        scheme=scheme,
        method=method,
        log_path=log_path,
        csv_path=csv_path,
        tensorboard_dir=tensorboard_dir,
        checkpoint_dir=checkpoint_dir,
        command=command,
        progress=progress,
        init_from=init_from,
    ).run()
