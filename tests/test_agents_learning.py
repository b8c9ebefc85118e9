"""A real learning check: tiny Dueling Double DQN runs must clearly beat ``random``, on any CPU.

One run is deterministic for its seed on one machine, but not across machines: torch's and
NumPy's SIMD kernels differ between CPUs in the last bits, and a small run amplifies that into a
different policy (seed 1 of the older, one-update-per-step configuration reached SR 0.50 on an
AVX-512 machine and 0.00 on an AVX2 one). So three training seeds run, and two of them must
reach ``max(0.25, random + 0.20)`` on the same 100 episodes: random succeeds in about 1% of
static episodes, the straight line in about 27%. This configuration (two updates per vector
step, a decaying learning rate) reached 0.60-0.73 on each of seeds 0-5 on an AVX2 CPU, and
0.60-0.77 on seeds 0-2 with NumPy's AVX2 kernels and torch's AVX kernels switched off (the older
one: 0.00-0.60 and 0.26-0.72). The check of the check (``--runslow``) trains on the negated
reward and requires it to fail.
"""

from __future__ import annotations

import dataclasses

import pytest

from icsrl_mav.agents.config import DQNConfig, get_preset
from icsrl_mav.agents.dqn import train_dqn
from icsrl_mav.agents.policy import DQNPolicy
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.methods import make_method
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import RewardWeights

pytestmark = pytest.mark.cpu_sensitive

STATIC = get_scenario("static")
LEARN = get_preset("ci").replace(
    num_envs=16,
    total_env_steps=120_000,
    buffer_size=120_000,
    learning_starts=5_000,
    batch_size=64,
    hidden_sizes=(64, 64),
    lr=1e-3,
    lr_end_fraction=0.1,
    gradient_steps=2,
    target_update_interval=250,
    epsilon_decay_steps=60_000,
    eval_episodes=0,
)
TRAINING_SEEDS = (0, 1, 2)
EPISODES, EVAL_SEED = 100, 7  # run_episodes seeds: apart from the training envs' seeds


def _success_rate(config: DQNConfig, weights: RewardWeights) -> float:
    network = train_dqn(config, STATIC, weights).network
    policy = DQNPolicy(network, STATIC)
    return run_episodes(lambda c, s: policy, STATIC, EPISODES, EVAL_SEED).summary()["success_rate"]


def test_tiny_dqn_runs_clearly_beat_random() -> None:
    random_sr = run_episodes(lambda c, s: make_method("random", c, s), STATIC, EPISODES, EVAL_SEED).summary()[
        "success_rate"
    ]
    limit = max(0.25, random_sr + 0.2)
    rates = {seed: _success_rate(LEARN.replace(seed=seed), RewardWeights()) for seed in TRAINING_SEEDS}
    passed = [seed for seed, sr in rates.items() if sr >= limit]
    assert len(passed) >= 2, (
        f"tiny DQN runs reached SR {', '.join(f'{sr:.2f} (seed {s})' for s, sr in rates.items())} on {EPISODES} "
        f"episodes (seed {EVAL_SEED}); at least two must reach {limit:.2f} (0.25, and random {random_sr:.2f} + 0.20)"
    )


@pytest.mark.slow
def test_the_learning_check_fails_when_the_reward_sign_is_flipped() -> None:
    default = RewardWeights()
    negated = RewardWeights(**{f.name: -getattr(default, f.name) for f in dataclasses.fields(default)})
    sabotaged_sr = _success_rate(LEARN.replace(seed=TRAINING_SEEDS[0]), negated)
    assert sabotaged_sr < 0.1, f"trained on the negated reward, SR is {sabotaged_sr:.2f} (limit: below 0.10)"
