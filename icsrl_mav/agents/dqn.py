"""Dueling Double DQN on the native vector env, in the order CleanRL's ``dqn.py`` reads.

1. seeds and torch threads, the vector env, the online and target networks, the replay buffer;
2. each vector step: epsilon-greedy actions per row, one env step, store the transitions (the
   episode's ``final_obs`` where a row autoreset; truncation is not terminal);
3. every ``train_frequency`` vector steps: ``gradient_steps`` Huber-loss updates towards the
   double-DQN target ``r + gamma (1 - done) Q_target(s', argmax_a Q_online(s', a))``, with
   gradient-norm clipping; the target net follows every ``target_update_interval`` updates;
4. every ``eval_interval`` env steps: a greedy evaluation on the same seeded episodes and one
   line of the training log; with ``keep_best`` the best evaluated network is the one returned.

Deterministic for a seed on one torch thread: same seed, same weights and loss curve.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from icsrl_mav.agents.config import DQNConfig
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.policy import greedy_actions
from icsrl_mav.agents.replay import ReplayBatch, ReplayBuffer
from icsrl_mav.agents.store import save_q_network
from icsrl_mav.agents.trainlog import postfix, run_logs
from icsrl_mav.env import InfiltrationVectorEnv, MixedVectorEnv
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import ScenarioConfig, ScenarioMix, get_training_scenario
from icsrl_mav.world import OUTCOMES, SUCCESS, RewardWeights

RECENT_EPISODES = 100
"""Training-episode window of the logged mean return and success rate."""


def double_dqn_targets(
    online: DuelingQNetwork,
    target: DuelingQNetwork,
    rewards: torch.Tensor,
    next_obs: torch.Tensor,
    dones: torch.Tensor,
    gamma: float,
    double: bool = True,
) -> torch.Tensor:
    """TD targets ``(B,)``: ``r + gamma (1 - done) Q_target(s', a')`` with ``a'`` the online net's
    argmax (double DQN; van Hasselt et al. 2016), or the target net's own max if not ``double``."""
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
    td_target = double_dqn_targets(
        online, target, batch.rewards, batch.next_obs, batch.dones, config.gamma, config.double
    )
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
    scenario = get_training_scenario(scenario) if isinstance(scenario, str) else scenario
    weights = weights or RewardWeights()
    start = time.perf_counter()

    # 1. Seeds, threads, env, networks, replay.
    torch.set_num_threads(config.torch_threads)
    torch.manual_seed(config.seed)
    explore_seed, replay_seed = np.random.SeedSequence(config.seed).spawn(2)
    rng = np.random.default_rng(explore_seed)
    device = torch.device(config.device)

    env: InfiltrationVectorEnv | MixedVectorEnv
    if isinstance(scenario, ScenarioMix):
        env = MixedVectorEnv(config.num_envs, scenario, weights)
    else:
        env = InfiltrationVectorEnv(config.num_envs, scenario, weights)
    obs, _ = env.reset(seed=config.seed)
    layout = env.layout
    obs_size = int(env.single_observation_space.shape[0])
    n_actions = int(env.single_action_space.n)

    record = TrainRecord()
    q_network = DuelingQNetwork(obs_size, n_actions, config.hidden_sizes).to(device)
    target_network = DuelingQNetwork(obs_size, n_actions, config.hidden_sizes).to(device)
    if init_from is not None:
        from icsrl_mav.agents.ensemble import warm_start

        record.init_from = warm_start(init_from, scenario, {".": q_network}, {".": layout})
    target_network.load_state_dict(q_network.state_dict())
    # foreach: one fused kernel per step over all parameters (about 1.3x faster updates of small
    # networks on CPU, where torch otherwise loops over the tensors one by one).
    optimizer = torch.optim.Adam(q_network.parameters(), lr=config.lr, foreach=True)
    rb = ReplayBuffer(config.buffer_size, obs_size, seed=replay_seed, device=config.device)

    recent_return: deque[float] = deque(maxlen=RECENT_EPISODES)
    recent_success: deque[bool] = deque(maxlen=RECENT_EPISODES)
    losses: list[float] = []
    q_means: list[float] = []
    best, log = run_logs(
        config, "train-dqn", jsonl=log_path, csv_path=csv_path, tensorboard=tensorboard_dir, progress=progress
    )

    def log_entry() -> dict[str, Any]:
        entry = {
            "env_steps": record.env_steps,
            "episodes": record.episodes,
            "updates": record.updates,
            "epsilon": round(config.epsilon(record.env_steps), 4),
            "train_return_mean": float(np.mean(recent_return)) if recent_return else None,
            "train_sr": float(np.mean(recent_success)) if recent_success else None,
            "loss": float(np.mean(losses)) if losses else None,
            "q_mean": float(np.mean(q_means)) if q_means else None,
        }
        if config.eval_episodes:
            ev = evaluate_greedy(q_network, scenario, weights, config.eval_episodes, config.eval_seed, layout)
            entry |= {
                "eval_sr": ev["sr"],
                "eval_aec": ev["exposure_events_mean"],
                "eval_return_mean": ev["return_mean"],
            }
            for name, each in ev.get("per_scenario", {}).items():  # a mix: each member's too
                entry |= {f"eval_sr_{name}": each["sr"], f"eval_aec_{name}": each["exposure_events_mean"]}
            entry["eval"] = ev
        entry["wall_s"] = round(time.perf_counter() - start, 2)
        losses.clear()
        q_means.clear()
        return entry

    with log:
        next_log = config.eval_interval
        iteration = 0
        while record.env_steps < config.total_env_steps and not (
            config.total_episodes and record.episodes >= config.total_episodes
        ):
            # 2. Epsilon-greedy per row, one env step, store the true transitions.
            epsilon = config.epsilon(record.env_steps)
            explore = rng.random(config.num_envs) < epsilon
            random_actions = rng.integers(0, n_actions, size=config.num_envs)
            actions = np.where(explore, random_actions, greedy_actions(q_network, obs))
            # Truncation (the time limit) is not terminal: only `terminated` becomes `done`, unless
            # the config makes the time limit a penalised end (`timeout_penalty`).
            next_obs, rewards, terminated, truncated, infos = env.step(actions)
            if config.timeout_penalty:
                rewards = rewards + config.timeout_penalty * truncated
                terminated = terminated | truncated
            rb.add_vector_step(obs, actions, rewards * config.reward_scale, next_obs, terminated, infos)
            obs = next_obs
            iteration += 1
            record.env_steps += config.num_envs
            if "_episode" in infos:
                ended = np.flatnonzero(infos["_episode"])
                recent_return.extend(infos["episode"]["return"][ended].tolist())
                recent_success.extend((infos["episode"]["outcome"][ended] == SUCCESS).tolist())
                record.episodes += ended.size

            # 3. Double-DQN updates, gradient clipping, target updates.
            if record.env_steps >= config.learning_starts and iteration % config.train_frequency == 0:
                set_learning_rate([optimizer], config.learning_rate(record.env_steps))
                for _ in range(config.gradient_steps):
                    batch = rb.sample(config.batch_size)
                    loss, q_taken = td_loss(q_network, target_network, batch, config)
                    optimizer.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(q_network.parameters(), config.max_grad_norm)
                    optimizer.step()
                    record.updates += 1
                    losses.append(loss.item())
                    q_means.append(q_taken.mean().item())
                    if record.updates % config.target_update_interval == 0:
                        update_target(q_network, target_network, config.tau)

            # 4. Periodic greedy evaluation and log line.
            if record.env_steps >= next_log:
                next_log += config.eval_interval
                entry = log_entry()
                record.history.append(entry)
                best.offer(entry, [q_network])
                log.write(entry)
                if on_log is not None:
                    on_log(entry)
            log.advance(
                config.num_envs,
                lambda: postfix(recent_success, record.history[-1] if record.history else {}, epsilon),  # noqa: B023
            )

    q_network.eval()
    if config.eval_episodes:
        last = record.history[-1] if record.history else None
        if last is None or last["env_steps"] != record.env_steps:
            last = {"env_steps": record.env_steps}
            ev = evaluate_greedy(q_network, scenario, weights, config.eval_episodes, config.eval_seed, layout)
            last |= {"eval_sr": ev["sr"], "eval_aec": ev["exposure_events_mean"], "eval": ev}
            best.offer(last, [q_network])
        record.selected = best.restore([q_network], last)
        record.final_eval = (best.entry or last)["eval"]
    record.wall_s = time.perf_counter() - start
    checkpoint = None
    if checkpoint_dir is not None:
        save_q_network(
            checkpoint_dir,
            q_network,
            scenario=scenario,
            layout=layout,
            config=config,
            weights=weights,
            command=command,
            metrics=record.metrics(),
            extra={"history": [{k: v for k, v in h.items() if k != "eval"} for h in record.history], **(extra or {})},
        )
        checkpoint = Path(checkpoint_dir)
    return TrainResult(network=q_network, record=record, checkpoint=checkpoint)
