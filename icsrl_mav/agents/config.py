"""``DQNConfig``: every hyper-parameter of one Dueling Double-DQN training run, and its presets.

Counting conventions: ``*_env_steps`` count environment transitions summed over the vector
env's rows (one vector step is ``num_envs`` env steps); ``train_frequency`` counts vector
steps; ``target_update_interval`` counts gradient updates. One training phase every
``train_frequency`` vector steps runs ``gradient_steps`` updates, so each stored transition is
replayed about ``gradient_steps * batch_size / (train_frequency * num_envs)`` times (the
replay ratio).

Presets (:data:`PRESETS`):

- ``fast`` (the default, ``DQNConfig()``): sized for 2 shared CPU cores and one torch thread.
  On those, one update of a 256x256 network on 256 samples takes about 3 ms and the vector env
  steps at about 30,000 env steps/s, so updates dominate: 16 envs with one update per vector
  step (replay ratio 16) spend about 3/4 of the time learning. 3 M env steps (about 14,000
  episodes) ran at 2,700-3,500 env steps/s, 14-19 minutes depending on the load of the shared
  cores; on ``static`` with the default rewards greedy SR passed 90% after ~1 M env steps
  (``docs/agents.md``). See each field's docstring for why its value.
- ``paper``: the paper's stated settings (replay 5e5, 40,000 episodes, lr 1e-5, gamma 0.99,
  batch 512); what it does not state is taken from ``fast``.
- ``ci``: a few seconds, for tests.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from icsrl_mav.errors import ConfigError


@dataclass(frozen=True)
class DQNConfig:
    """One Dueling Double-DQN run. Defaults are the ``fast`` preset (2 CPU cores)."""

    # --- collection -----------------------------------------------------------------------
    num_envs: int = 16
    """Worlds stepped together in the native vector env. 16: the env costs ~0.5 ms per vector
    step at this width, a sixth of one update, and 16 rows still decorrelate the replay."""
    total_env_steps: int = 3_000_000
    """Stop after this many env steps (all rows). 3 M: about 14,000 episodes, 14-19 min on 1 thread;
    the greedy SR plateaus after ~1 M on ``static``, the rest buys stability and margin."""
    total_episodes: int = 0
    """Also stop once this many training episodes have ended (0: no episode limit)."""

    # --- replay -----------------------------------------------------------------------------
    buffer_size: int = 500_000
    """Replay capacity in transitions (the paper's 5e5): about 2,000 episodes, ~170 MB."""
    learning_starts: int = 20_000
    """Env steps of pure collection before the first update (about 80 random episodes)."""
    batch_size: int = 256
    """Transitions per gradient update. 256: twice the throughput of 512 per sample on one
    thread for the same replay ratio, with low enough gradient noise at lr 2.5e-4."""

    # --- optimisation -------------------------------------------------------------------------
    lr: float = 2.5e-4
    """Adam learning rate (CleanRL's DQN default). The paper's 1e-5 needs its 40,000 episodes."""
    timeout_penalty: float = 0.0
    """Reward (before ``reward_scale``) on the step a world reaches the scenario's time limit,
    which then counts as terminal (ours; 0 = the gymnasium contract: truncation bootstraps).
    Legitimate because the elapsed time is part of the observation, so the limit is part of the
    state (Pardo et al. 2018, "Time Limits in Reinforcement Learning"). Without it circling out
    of reach of a guarded target costs nothing, and timeouts are most of the static failures."""
    lr_end_fraction: float = 1.0
    """Learning rate at the end of the run as a fraction of ``lr``, reached linearly over
    ``total_env_steps`` (ours; 1.0 = constant). Below 1 for a polishing run (``icsrl train
    --init``): late updates then move the networks less, where full-rate runs can collapse."""
    gamma: float = 0.99
    """Discount (paper). Horizon ~100 steps = 2.5 km of flight at cruise; the dense progress
    reward carries the rest of the way to a target ~6 km off."""
    n_step: int = 1
    """Steps per stored transition (ours; 1 = the paper's one-step target). ``n`` > 1: the target
    is ``r_t + ... + gamma^(n-1) r_{t+n-1} + gamma^n Q(s_{t+n})`` (fewer steps where the episode
    ended; Sutton & Barto 7.1, Rainbow's n = 3): rewards reach the values ``n`` times faster, at
    the bias of the behaviour policy's own later actions (no off-policy correction)."""
    reward_scale: float = 0.1
    """Rewards are multiplied by this before they are stored. The paper's constants (+-100 at
    episode end, ~0.25 per step of progress) give |Q| up to ~100; at 0.1 the per-step terms
    (progress ~0.025, exposure -0.1 to -0.5) fall in the Huber loss's quadratic part, while the
    terminal +-10 stay in its linear part until the values near them: there a terminal reward's
    gradient does not grow with its size (docs/training.md, "Levers measured"). Returns in logs
    are always unscaled."""
    huber_delta: float = 1.0
    """Huber (smooth L1) threshold on the TD error, in scaled reward units. 10 (quadratic up to
    the terminal rewards) was measured worse on two training seeds (docs/training.md)."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip (Stable-Baselines3's DQN default)."""
    double: bool = True
    """Double DQN: the online net picks the next action, the target net values it. False gives
    the plain max over the target net (kept for ablations)."""
    train_frequency: int = 1
    """Vector steps between training phases (1: every vector step, i.e. every 16 env steps)."""
    gradient_steps: int = 1
    """Gradient updates per training phase (replay ratio 1 * 256 / 16 = 16)."""
    target_update_interval: int = 1_000
    """Gradient updates between target-network updates (a hard copy every ~16,000 env steps)."""
    tau: float = 1.0
    """Target update ``target <- tau * online + (1 - tau) * target``; 1.0 is a hard copy."""

    # --- exploration --------------------------------------------------------------------------
    epsilon_start: float = 1.0
    """Epsilon-greedy exploration rate at step 0."""
    epsilon_end: float = 0.05
    """Final exploration rate (kept until the end)."""
    epsilon_decay_steps: int = 750_000
    """Env steps of the linear decay from start to end (a quarter of the run)."""

    # --- network ------------------------------------------------------------------------------
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Widths of the MLP trunk before the value and advantage heads."""

    # --- reproducibility and resources ----------------------------------------------------------
    seed: int = 0
    """Seeds torch (initialisation), the exploration and replay generators, and the env."""
    torch_threads: int = 1
    """``torch.set_num_threads`` (the machines are shared; 1 thread is deterministic)."""
    device: str = "cpu"
    """Torch device of the networks (``cpu``; ``cuda`` where one is lent)."""

    # --- monitoring -----------------------------------------------------------------------------
    eval_interval: int = 150_000
    """Env steps between greedy evaluations (20 over the run); also the log interval."""
    eval_episodes: int = 100
    """Greedy episodes per evaluation, all started from ``eval_seed``."""
    eval_seed: int = 1_000_003
    """Seed of the evaluation episodes: the same episodes every time, apart from training seeds."""
    keep_best: bool = True
    """Ship the networks of the best monitoring evaluation (highest SR, then fewest exposures)
    rather than the last ones (ours: runs can collapse late; the record names the pick)."""
    eval_at_start: bool = False
    """Evaluate the starting networks too, before the first step, so that with ``--init`` the
    networks a stage starts from stay a ``keep_best`` candidate and a polishing stage cannot ship
    worse ones than it began with on the monitor (ours; off: the first evaluation at
    ``eval_interval``)."""
    keep_best_exposure_cost: float = 0.0
    """SR given up per exposure per episode when ``keep_best`` ranks the evaluations: it keeps the
    highest ``eval_sr - cost * eval_aec``, then the fewest exposures (ours; 0 = highest SR first;
    0.1: an AEC of 0.1 costs one point of SR)."""

    def __post_init__(self) -> None:
        checks = [
            (self.num_envs >= 1, "num_envs must be >= 1"),
            (self.total_env_steps >= self.num_envs, "total_env_steps must cover one vector step"),
            (self.total_episodes >= 0, "total_episodes must be >= 0"),
            (self.buffer_size >= self.num_envs, "buffer_size must hold one vector step"),
            (self.learning_starts >= 0, "learning_starts must be >= 0"),
            (self.batch_size >= 1, "batch_size must be >= 1"),
            (self.lr > 0, "lr must be > 0"),
            (0.0 < self.lr_end_fraction <= 1.0, "lr_end_fraction must be in (0, 1]"),
            (0.0 <= self.gamma <= 1.0, "gamma must be in [0, 1]"),
            (self.n_step >= 1, "n_step must be >= 1"),
            (self.reward_scale > 0, "reward_scale must be > 0"),
            (self.timeout_penalty <= 0, "timeout_penalty must be <= 0 (a penalty)"),
            (self.huber_delta > 0, "huber_delta must be > 0"),
            (self.max_grad_norm > 0, "max_grad_norm must be > 0"),
            (self.train_frequency >= 1 and self.gradient_steps >= 1, "train_frequency, gradient_steps must be >= 1"),
            (self.target_update_interval >= 1, "target_update_interval must be >= 1"),
            (0.0 < self.tau <= 1.0, "tau must be in (0, 1]"),
            (0.0 <= self.epsilon_end <= self.epsilon_start <= 1.0, "need 0 <= epsilon_end <= epsilon_start <= 1"),
            (self.epsilon_decay_steps >= 1, "epsilon_decay_steps must be >= 1"),
            (len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1, "hidden_sizes must be positive"),
            (self.torch_threads >= 1, "torch_threads must be >= 1"),
            (self.eval_interval >= 1 and self.eval_episodes >= 0, "eval_interval >= 1, eval_episodes >= 0"),
            (self.keep_best_exposure_cost >= 0, "keep_best_exposure_cost must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"DQNConfig: {message}")

    def epsilon(self, env_step: int) -> float:
        """Exploration rate after ``env_step`` env steps (linear decay, then constant)."""
        frac = min(1.0, env_step / self.epsilon_decay_steps)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    def finished(self, env_steps: int, episodes: int) -> bool:
        """Whether a run has reached ``total_env_steps`` or, when set, ``total_episodes``."""
        return env_steps >= self.total_env_steps or bool(self.total_episodes and episodes >= self.total_episodes)

    def updates_due(self, env_steps: int, vector_steps: int) -> bool:
        """Whether learning follows vector step number ``vector_steps`` (counted from 1), after ``env_steps``."""
        return env_steps >= self.learning_starts and vector_steps % self.train_frequency == 0

    def learning_rate(self, env_step: int) -> float:
        """Adam's learning rate after ``env_step`` env steps (linear from ``lr`` to
        ``lr * lr_end_fraction`` over ``total_env_steps``)."""
        frac = min(1.0, env_step / self.total_env_steps)
        return self.lr * (1.0 + frac * (self.lr_end_fraction - 1.0))

    def replace(self, **changes: Any) -> DQNConfig:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(f"DQNConfig has no field(s) {sorted(unknown)}")
        if "hidden_sizes" in changes:
            changes["hidden_sizes"] = tuple(int(h) for h in changes["hidden_sizes"])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "hidden_sizes": list(self.hidden_sizes)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DQNConfig:
        return cls().replace(**data)


PRESETS: dict[str, DQNConfig] = {
    "fast": DQNConfig(),
    "paper": DQNConfig(
        total_env_steps=40_000 * 600,  # an upper bound; the 40,000 episodes end the run first
        total_episodes=40_000,
        buffer_size=500_000,
        lr=1e-5,
        gamma=0.99,
        batch_size=512,
        reward_scale=1.0,  # the paper's constants as they are
        epsilon_decay_steps=2_500_000,  # a quarter of ~40,000 episodes of ~250 steps
        eval_interval=500_000,
    ),
    "ci": DQNConfig(
        num_envs=4,
        total_env_steps=2_000,
        buffer_size=2_000,
        learning_starts=200,
        batch_size=32,
        target_update_interval=50,
        epsilon_decay_steps=1_000,
        hidden_sizes=(32, 32),
        eval_interval=1_000,
        eval_episodes=4,
    ),
}
"""Named configurations; ``fast`` is ``DQNConfig()``."""


def get_preset(name: str) -> DQNConfig:
    """The named preset (``fast``, ``paper`` or ``ci``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown DQN preset {name!r}; choose one of {sorted(PRESETS)}") from None
