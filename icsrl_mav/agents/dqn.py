"""Dueling Double DQN on the native vector env, in the order CleanRL's ``dqn.py`` reads.

1. seeds and torch threads, the vector env, the online and target networks, the replay buffer;
2. each vector step: epsilon-greedy actions per row, one env step, store the transitions (the
   episode's ``final_obs`` where a row autoreset; truncation is not terminal);
3. every ``train_frequency`` vector steps: ``gradient_steps`` Huber-loss updates towards the
   double-DQN target ``r + gamma (1 - done) Q_target(s', argmax_a Q_online(s', a))``, with
   gradient-norm clipping; the target net follows every ``target_update_interval`` updates;
4. every ``eval_interval`` env steps: a greedy evaluation on the same seeded episodes and one
   line of the training log; with ``keep_best`` the best evaluated network is the one returned.

:class:`DQNTrainer` is that loop; :func:`train_dqn` runs it. :class:`QLearner` (one network, its
target and optimiser) and :class:`TrainRecord` serve the ensemble trainer too.

Deterministic for a seed on one torch thread: same seed, same weights and loss curve.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from icsrl_mav.agents.config import DQNConfig
from icsrl_mav.agents.ensemble import warm_start
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.policy import epsilon_greedy, greedy_actions
from icsrl_mav.agents.replay import PLAIN, ReplayBatch, make_replay, next_observations, store_step
from icsrl_mav.agents.store import save_q_network
from icsrl_mav.agents.trainlog import BestSnapshot, EpisodeWindow, TrainLog, postfix, run_logs
from icsrl_mav.env import InfiltrationVectorEnv, MixedVectorEnv
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import ScenarioConfig, ScenarioMix, get_training_scenario
from icsrl_mav.world import OUTCOMES, SUCCESS, RewardWeights


def double_dqn_targets(
    online: DuelingQNetwork,
    target: DuelingQNetwork,
    rewards: torch.Tensor,
    next_obs: torch.Tensor,
    dones: torch.Tensor,
    gamma: float | torch.Tensor,
    double: bool = True,
) -> torch.Tensor:
    """TD targets ``(B,)``: ``r + gamma (1 - done) Q_target(s', a')`` with ``a'`` the online net's
    argmax (double DQN; van Hasselt et al. 2016), or the target net's own max if not ``double``.
    ``gamma``: one discount, or ``(B,)`` per transition (n-step returns: ``gamma^k``)."""
    with torch.no_grad():
        next_q_target = target(next_obs).q
        if double:
            next_actions = online(next_obs).q.argmax(dim=1, keepdim=True)
            next_value = next_q_target.gather(1, next_actions).squeeze(1)
        else:
            next_value = next_q_target.max(dim=1).values
        return rewards + gamma * (1.0 - dones) * next_value


def td_loss(
    online: DuelingQNetwork, target: DuelingQNetwork, batch: ReplayBatch, config: DQNConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """(Huber loss, Q of the taken actions ``(B,)``) of one batch."""
    gamma = config.gamma if batch.discounts is None else batch.discounts
    td_target = double_dqn_targets(online, target, batch.rewards, batch.next_obs, batch.dones, gamma, config.double)
    q_taken = online(batch.obs).q.gather(1, batch.actions.unsqueeze(1)).squeeze(1)
    return F.huber_loss(q_taken, td_target, delta=config.huber_delta), q_taken


def set_learning_rate(optimizers: list[torch.optim.Optimizer], lr: float) -> None:
    """Every parameter group of ``optimizers`` at learning rate ``lr``."""
    for optimizer in optimizers:
        for group in optimizer.param_groups:
            group["lr"] = lr


def update_target(online: torch.nn.Module, target: torch.nn.Module, tau: float) -> None:
    """``target <- tau * online + (1 - tau) * target`` (a hard copy for tau = 1)."""
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters(), strict=True):
            t.copy_(o) if tau >= 1.0 else t.lerp_(o, tau)


class QLearner:
    """One online Q-network, its target copy (synced at construction) and its Adam optimiser."""

    def __init__(self, online: DuelingQNetwork, target: DuelingQNetwork, config: DQNConfig) -> None:
        target.load_state_dict(online.state_dict())
        self.online, self.target, self.config = online, target, config
        # foreach: one fused kernel per step over all parameters (about 1.3x faster updates of small
        # networks on CPU, where torch otherwise loops over the tensors one by one).
        self.optimizer = torch.optim.Adam(online.parameters(), lr=config.lr, foreach=True)

    def update(self, batch: ReplayBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """One Huber-loss step towards the double-DQN targets, gradient norm clipped; (loss, Q taken)."""
        loss, q_taken = td_loss(self.online, self.target, batch, self.config)
        self.optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.online.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        return loss, q_taken

    def sync_target(self) -> None:
        """The target network follows the online one (by ``tau``)."""
        update_target(self.online, self.target, self.config.tau)


def evaluate_greedy(
    network: DuelingQNetwork,
    scenario: ScenarioConfig | ScenarioMix,
    weights: RewardWeights,
    episodes: int,
    seed: int,
    layout: ObservationLayout | None = None,
) -> dict[str, Any]:
    """Greedy play on ``episodes`` seeded episodes (one per row of a vector env reset with ``seed``).

    Returns SR (outcome ``success``), mean return (under ``weights``), mean exposure events and
    episode length, and the count of each outcome. ``layout``: the observation layout (default: the
    scenario's own). A :class:`ScenarioMix` plays ``episodes`` on each member through the shared
    layout; the means are over members (each weighted alike), ``per_scenario`` holds each result.
    """
    if isinstance(scenario, ScenarioMix):
        shared = ObservationLayout.shared(scenario.members)
        each = {m.name: evaluate_greedy(network, m, weights, episodes, seed, shared) for m in scenario.members}
        means = {key: float(np.mean([ev[key] for ev in each.values()])) for key in MEAN_KEYS}
        outcomes = {
            name: sum(ev["outcomes"][name] for ev in each.values()) for name in next(iter(each.values()))["outcomes"]
        }
        return {"episodes": episodes * len(each), "seed": seed, **means, "outcomes": outcomes, "per_scenario": each}
    env = InfiltrationVectorEnv(episodes, scenario, weights, layout)
    obs, _ = env.reset(seed=seed)
    finished = np.zeros(episodes, dtype=bool)
    outcome = np.zeros(episodes, dtype=np.int64)
    ret, exposure, length = np.zeros(episodes), np.zeros(episodes), np.zeros(episodes)
    while not finished.all():
        obs, _, _, _, infos = env.step(greedy_actions(network, obs))
        if "_episode" in infos:
            new = infos["_episode"] & ~finished
            ep = infos["episode"]
            outcome[new], ret[new] = ep["outcome"][new], ep["return"][new]
            exposure[new], length[new] = ep["exposure_events"][new], ep["length"][new]
            finished |= new
    return {
        "episodes": episodes,
        "seed": seed,
        "sr": float(np.mean(outcome == SUCCESS)),
        "return_mean": float(ret.mean()),
        "exposure_events_mean": float(exposure.mean()),
        "length_mean": float(length.mean()),
        "outcomes": {name: int(np.sum(outcome == code)) for code, name in enumerate(OUTCOMES) if code},
    }


MEAN_KEYS = ("sr", "return_mean", "exposure_events_mean", "length_mean")
"""The keys of :func:`evaluate_greedy` that a mix averages over its members."""


@dataclass
class TrainRecord:
    """How a run went: one log entry per ``eval_interval`` plus totals."""

    history: list[dict[str, Any]] = field(default_factory=list)
    env_steps: int = 0
    episodes: int = 0
    updates: int = 0
    wall_s: float = 0.0
    final_eval: dict[str, Any] = field(default_factory=dict)
    selected: dict[str, Any] | None = None
    """Which monitoring evaluation's network was kept (``keep_best``), with the last one's numbers."""
    init_from: dict[str, Any] | None = None
    """The policy the run started from (``init_from``: folder and its command), else None."""
    vector_steps: int = 0
    """Vector steps taken (each ``num_envs`` env steps)."""

    def counters(self, config: DQNConfig) -> dict[str, Any]:
        """The first fields of a log entry: the counters and the exploration rate."""
        return {
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "updates": self.updates,
            "epsilon": round(config.epsilon(self.env_steps), 4),
        }

    def metrics(self) -> dict[str, Any]:
        """The summary stored in a checkpoint's ``metrics``."""
        return {
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "updates": self.updates,
            "wall_s": round(self.wall_s, 1),
            "env_steps_per_s": round(self.env_steps / max(self.wall_s, 1e-9), 1),
            "final_eval": self.final_eval,
            "selected": self.selected,
            "init_from": self.init_from,
        }


@dataclass
class TrainResult:
    network: DuelingQNetwork
    """The kept online network (eval mode): the best monitored one with ``keep_best``, else the last."""
    record: TrainRecord
    checkpoint: Path | None = None


class DQNTrainer:
    """One Dueling Double DQN on ``scenario`` with reward ``weights``; :meth:`run` trains it.

    The arguments are :func:`train_dqn`'s. Construction does step 1 (seeds, threads, env, networks,
    replay); :meth:`run` the loop and the saving.
    """

    def __init__(
        self,
        config: DQNConfig,
        scenario: ScenarioConfig | ScenarioMix | str = "static",
        weights: RewardWeights | None = None,
        *,
        log_path: str | Path | None = None,
        csv_path: str | Path | None = None,
        tensorboard_dir: str | Path | None = None,
        checkpoint_dir: str | Path | None = None,
        command: str = "",
        extra: dict[str, Any] | None = None,
        progress: bool = False,
        on_log: Callable[[dict[str, Any]], None] | None = None,
        init_from: str | Path | None = None,
    ) -> None:
        self.config = config
        self.scenario = get_training_scenario(scenario) if isinstance(scenario, str) else scenario
        self.weights = weights or RewardWeights()
        self.logs = {"jsonl": log_path, "csv_path": csv_path, "tensorboard": tensorboard_dir, "progress": progress}
        self.checkpoint_dir, self.command, self.extra, self.on_log = checkpoint_dir, command, extra, on_log
        self.start = time.perf_counter()

        # 1. Seeds, threads, env, networks, replay.
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(config.seed)
        explore_seed, replay_seed = np.random.SeedSequence(config.seed).spawn(2)
        self.rng = np.random.default_rng(explore_seed)
        self.env: InfiltrationVectorEnv | MixedVectorEnv = (
            MixedVectorEnv(config.num_envs, self.scenario, self.weights)
            if isinstance(self.scenario, ScenarioMix)
            else InfiltrationVectorEnv(config.num_envs, self.scenario, self.weights)
        )
        self.obs, _ = self.env.reset(seed=config.seed)
        self.layout = self.env.layout
        obs_size = int(self.env.single_observation_space.shape[0])
        self.n_actions = int(self.env.single_action_space.n)

        self.record = TrainRecord()
        device = torch.device(config.device)
        online = DuelingQNetwork(obs_size, self.n_actions, config.hidden_sizes).to(device)
        target = DuelingQNetwork(obs_size, self.n_actions, config.hidden_sizes).to(device)
        if init_from is not None:
            self.record.init_from = warm_start(init_from, self.scenario, {".": online}, {".": self.layout})
        self.learner = QLearner(online, target, config)
        self.network = online
        self.replay, self.n_step = make_replay(config, {PLAIN: obs_size}, replay_seed, device=config.device)
        self.window = EpisodeWindow()
        self.losses: list[float] = []
        self.q_means: list[float] = []

    def run(self) -> TrainResult:
        """Steps 2-4 until ``total_env_steps`` (or ``total_episodes``); then the kept network, saved."""
        config, record = self.config, self.record
        best, log = run_logs(config, "train-dqn", **self.logs)
        with log:
            next_log = config.eval_interval
            if config.eval_at_start:  # 1b. The starting networks, a candidate of keep_best too.
                self.log_interval(best, log)
            while not config.finished(record.env_steps, record.episodes):
                # 2. Epsilon-greedy per row, one env step, store the true transitions.
                epsilon = config.epsilon(record.env_steps)
                self.collect(epsilon)
                # 3. Double-DQN updates, gradient clipping, target updates.
                if config.updates_due(record.env_steps, record.vector_steps):
                    self.learn()
                # 4. Periodic greedy evaluation and log line.
                if record.env_steps >= next_log:
                    next_log += config.eval_interval
                    self.log_interval(best, log)
                log.advance(config.num_envs, lambda: self.postfix(epsilon))  # noqa: B023
        self.select(best)
        return TrainResult(network=self.network, record=record, checkpoint=self.save())

    def postfix(self, epsilon: float) -> dict[str, str]:
        """The progress bar's postfix."""
        return postfix(self.window.successes, self.record.history[-1] if self.record.history else {}, epsilon)

    def collect(self, epsilon: float) -> None:
        """One vector step under epsilon-greedy actions, stored in the replay and counted."""
        config = self.config
        actions, _ = epsilon_greedy(self.rng, epsilon, greedy_actions(self.network, self.obs), self.n_actions)
        # Truncation (the time limit) is not terminal: only `terminated` becomes `done`, unless
        # the config makes the time limit a penalised end (`timeout_penalty`).
        next_obs, rewards, terminated, truncated, infos = self.env.step(actions)
        episode_end = terminated | truncated
        if config.timeout_penalty:
            rewards = rewards + config.timeout_penalty * truncated
            terminated = episode_end
        true_next = {PLAIN: next_observations(next_obs, infos)}
        store_step(
            self.replay,
            self.n_step,
            {PLAIN: self.obs},
            actions,
            rewards * config.reward_scale,
            true_next,
            terminated,
            episode_end,
        )
        self.obs = next_obs
        self.record.vector_steps += 1
        self.record.env_steps += config.num_envs
        if "_episode" in infos:
            ended = np.flatnonzero(infos["_episode"])
            self.window.add(infos["episode"]["return"][ended], infos["episode"]["outcome"][ended] == SUCCESS)
            self.record.episodes += ended.size

    def learn(self) -> None:
        """``gradient_steps`` updates on uniform batches; the target follows every ``target_update_interval``."""
        config, record = self.config, self.record
        set_learning_rate([self.learner.optimizer], config.learning_rate(record.env_steps))
        for _ in range(config.gradient_steps):
            loss, q_taken = self.learner.update(self.replay.sample(config.batch_size))
            record.updates += 1
            self.losses.append(loss.item())
            self.q_means.append(q_taken.mean().item())
            if record.updates % config.target_update_interval == 0:
                self.learner.sync_target()

    def log_interval(self, best: BestSnapshot, log: TrainLog) -> None:
        """One log entry: the counters, the interval's loss and Q, a greedy evaluation."""
        config = self.config
        entry = self.record.counters(config) | self.window.fields()
        entry["loss"] = float(np.mean(self.losses)) if self.losses else None
        entry["q_mean"] = float(np.mean(self.q_means)) if self.q_means else None
        if config.eval_episodes:
            ev = self.evaluate()
            entry |= {
                "eval_sr": ev["sr"],
                "eval_aec": ev["exposure_events_mean"],
                "eval_return_mean": ev["return_mean"],
            }
            for name, each in ev.get("per_scenario", {}).items():  # a mix: each member's too
                entry |= {f"eval_sr_{name}": each["sr"], f"eval_aec_{name}": each["exposure_events_mean"]}
            entry["eval"] = ev
        entry["wall_s"] = round(time.perf_counter() - self.start, 2)
        self.losses.clear()
        self.q_means.clear()
        self.record.history.append(entry)
        best.offer(entry, [self.network])
        log.write(entry)
        if self.on_log is not None:
            self.on_log(entry)

    def evaluate(self) -> dict[str, Any]:
        """The greedy network on the monitoring episodes (:func:`evaluate_greedy`)."""
        config = self.config
        return evaluate_greedy(
            self.network, self.scenario, self.weights, config.eval_episodes, config.eval_seed, self.layout
        )

    def select(self, best: BestSnapshot) -> None:
        """Eval mode; the kept network (``keep_best``: the best monitored one) and its evaluation."""
        record = self.record
        self.network.eval()
        if self.config.eval_episodes:
            last = record.history[-1] if record.history else None
            if last is None or last["env_steps"] != record.env_steps:
                ev = self.evaluate()
                last = {"env_steps": record.env_steps, "eval_sr": ev["sr"], "eval_aec": ev["exposure_events_mean"]}
                last["eval"] = ev
                best.offer(last, [self.network])
            record.selected = best.restore([self.network], last)
            record.final_eval = (best.entry or last)["eval"]
        record.wall_s = time.perf_counter() - self.start

    def save(self) -> Path | None:
        """The network and its record in ``checkpoint_dir`` (if given)."""
        if self.checkpoint_dir is None:
            return None
        history = [{k: v for k, v in h.items() if k != "eval"} for h in self.record.history]
        save_q_network(
            self.checkpoint_dir,
            self.network,
            scenario=self.scenario,
            layout=self.layout,
            config=self.config,
            weights=self.weights,
            command=self.command,
            metrics=self.record.metrics(),
            extra={"history": history, **(self.extra or {})},
        )
        return Path(self.checkpoint_dir)


def train_dqn(
    config: DQNConfig,
    scenario: ScenarioConfig | ScenarioMix | str = "static",
    weights: RewardWeights | None = None,
    *,
    log_path: str | Path | None = None,
    csv_path: str | Path | None = None,
    tensorboard_dir: str | Path | None = None,
    checkpoint_dir: str | Path | None = None,
    command: str = "",
    extra: dict[str, Any] | None = None,
    progress: bool = False,
    on_log: Callable[[dict[str, Any]], None] | None = None,
    init_from: str | Path | None = None,
) -> TrainResult:
    """Train one Dueling Double DQN on ``scenario`` with reward ``weights`` (default: the paper's).

    ``log_path`` / ``csv_path`` / ``tensorboard_dir``: the training log (one entry per
    evaluation) as JSON lines, CSV and TensorBoard scalars. ``checkpoint_dir``: where to save the
    network and its record. ``init_from``: a ``ddqn`` policy folder whose network the run starts
    from. ``scenario`` may be a :class:`ScenarioMix` (or its name, ``all``): the worlds are split
    among its members (:class:`~icsrl_mav.env.MixedVectorEnv`), the monitor plays
    ``eval_episodes`` on each and keeps the best mean. ``torch.set_num_threads`` is set process-wide.
    """
    return DQNTrainer(
        config,
        scenario,
        weights,
        log_path=log_path,
        csv_path=csv_path,
        tensorboard_dir=tensorboard_dir,
        checkpoint_dir=checkpoint_dir,
        command=command,
        extra=extra,
        progress=progress,
        on_log=on_log,
        init_from=init_from,
    ).run()
