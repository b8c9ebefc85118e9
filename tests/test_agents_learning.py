"""A real learning check: a tiny Dueling Double DQN run must clearly beat ``random``.

The run is deterministic (seed 1, one torch thread), so the check is stable; its margin is
what shows it is not luck: random succeeds in about 1% of static episodes, the straight line in
about 27%, and this run in about half. The check of the check (``--runslow``) trains the same
configuration on the negated reward and requires it to fail.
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

STATIC = get_scenario("static")
LEARN = get_preset("ci").replace(
    seed=1,
    num_envs=16,
    total_env_steps=120_000,  # about 16 s on one core
    buffer_size=120_000,
    learning_starts=5_000,
    batch_size=64,
    hidden_sizes=(64, 64),
    lr=1e-3,
    target_update_interval=250,
    epsilon_decay_steps=60_000,
    eval_episodes=0,
)
EPISODES, EVAL_SEED = 100, 7  # run_episodes seeds: apart from the training env's seed 1


def _success_rate(config: DQNConfig, weights: RewardWeights) -> float:
    network = train_dqn(config, STATIC, weights).network
    policy = DQNPolicy(network, STATIC)
    return run_episodes(lambda c, s: policy, STATIC, EPISODES, EVAL_SEED).summary()["success_rate"]


def test_a_tiny_dqn_run_clearly_beats_random() -> None:
    random_sr = run_episodes(lambda c, s: make_method("random", c, s), STATIC, EPISODES, EVAL_SEED).summary()[
        "success_rate"
    ]
    learned_sr = _success_rate(LEARN, RewardWeights())
    assert learned_sr >= max(0.25, random_sr + 0.2), (
        f"tiny DQN run reached SR {learned_sr:.2f} on {EPISODES} episodes (seed {EVAL_SEED}); "
        f"limit: at least 0.25 and random ({random_sr:.2f}) + 0.20"
    )


@pytest.mark.slow
def test_the_learning_check_fails_when_the_reward_sign_is_flipped() -> None:
    default = RewardWeights()
    negated = RewardWeights(**{f.name: -getattr(default, f.name) for f in dataclasses.fields(default)})
    sabotaged_sr = _success_rate(LEARN, negated)
    assert sabotaged_sr < 0.1, f"trained on the negated reward, SR is {sabotaged_sr:.2f} (limit: below 0.10)"
