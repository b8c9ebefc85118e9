"""n-step returns (``DQNConfig.n_step``): the window against a plain reference, the targets, both trainers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icsrl_mav.agents.config import get_preset
from icsrl_mav.agents.dqn import DQNTrainer, double_dqn_targets
from icsrl_mav.agents.ensemble_train import EnsembleTrainer
from icsrl_mav.agents.experts import EXPERTS
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.replay import PLAIN, NStepWindow, ReplayBuffer
from icsrl_mav.errors import ConfigError
from icsrl_mav.scenario import get_scenario

ROWS, COLUMNS, GAMMA = 4, 2, 0.9


def _one_step_stream(steps: int, seed: int) -> list[dict[str, np.ndarray]]:
    """Random one-step transitions of ROWS rows; obs = 1000 * row + step (so each transition is named
    by its observation); random ends, some terminal, some not."""
    rng = np.random.default_rng(seed)
    stream = []
    for i in range(steps):
        ended = rng.random(ROWS) < 0.08
        dones = (ended & (rng.random(ROWS) < 0.5)).astype(np.float32)
        obs = (1000 * np.arange(ROWS) + i).astype(np.float32)[:, None]
        stream.append(
            {
                "obs": obs,
                "actions": rng.integers(0, 9, ROWS),
                "rewards": rng.normal(size=(ROWS, COLUMNS)).astype(np.float32),
                "next_obs": obs + 0.5,
                "dones": dones,
                "ended": ended,
                "labels": rng.integers(0, 3, ROWS),
            }
        )
    return stream


def _reference(stream: list[dict[str, np.ndarray]], n: int) -> dict[tuple[int, float], tuple]:
    """The n-step transitions written out the slow way: per row, per step, look ahead up to n steps
    inside the episode; {(row, obs): (action, label, returns, next_obs, done, discount)}."""
    out = {}
    for row in range(ROWS):
        for i, step in enumerate(stream):
            span = 0
            for j in range(i, min(i + n, len(stream))):
                span += 1
                if stream[j]["ended"][row]:
                    break
            last = stream[i + span - 1]
            if span < n and not last["ended"][row]:
                continue  # still held when the stream stops
            returns = sum(GAMMA**m * stream[i + m]["rewards"][row].astype(np.float64) for m in range(span))
            out[(row, float(step["obs"][row, 0]))] = (
                int(step["actions"][row]),
                int(step["labels"][row]),
                returns,
                float(last["next_obs"][row, 0]),
                float(last["dones"][row]),
                GAMMA**span,
            )
    return out


@pytest.mark.parametrize("n", [1, 3, 5])
def test_the_window_gives_the_n_step_transitions_of_a_slow_reference(n: int) -> None:
    stream = _one_step_stream(300, seed=n)
    window = NStepWindow(n, GAMMA, ROWS, {PLAIN: 1}, COLUMNS)
    got = {}
    for step in stream:
        done = window.push(
            {PLAIN: step["obs"]},
            step["actions"],
            step["rewards"],
            {PLAIN: step["next_obs"]},
            step["dones"],
            step["ended"],
            step["labels"],
        )
        for m in range(len(done.actions)):
            obs = float(done.obs[PLAIN][m, 0])
            key = (int(obs // 1000), obs)
            assert key not in got, f"transition {key} stored twice"
            got[key] = (done, m)
    want = _reference(stream, n)
    assert set(got) == set(want)
    assert sum(stream[0]["ended"].size for _ in stream) - len(want) == int(window.held.sum())
    for key, (action, label, returns, next_obs, dones, discount) in want.items():
        done, m = got[key]
        assert done.actions[m] == action and done.labels[m] == label
        np.testing.assert_allclose(done.rewards[m], returns, rtol=1e-6, atol=1e-6)
        assert done.next_obs[PLAIN][m, 0] == next_obs and done.dones[m] == dones
        assert done.discounts[m] == np.float32(discount)


def test_a_transition_that_ends_the_episode_spans_only_the_steps_left() -> None:
    window = NStepWindow(3, 0.5, 1, {PLAIN: 1}, 1)
    one = {"actions": np.zeros(1, np.int64), "dones": np.zeros(1, np.float32)}
    for t in range(2):
        out = window.push(
            {PLAIN: np.full((1, 1), t)},
            rewards=np.ones(1),
            next_obs={PLAIN: np.full((1, 1), t + 1)},
            ended=[False],
            **one,
        )
        assert len(out.actions) == 0
    out = window.push(
        {PLAIN: np.full((1, 1), 2)},
        one["actions"],
        np.full(1, 8.0),
        {PLAIN: np.full((1, 1), 3)},
        np.ones(1, np.float32),
        [True],
    )
    # from t=0: 1 + 0.5 * 1 + 0.25 * 8; from t=1: 1 + 0.5 * 8; from t=2: 8
    assert out.rewards[:, 0].tolist() == [3.5, 5.0, 8.0]
    assert out.discounts.tolist() == [0.125, 0.25, 0.5]
    assert out.dones.tolist() == [1.0, 1.0, 1.0] and out.next_obs[PLAIN][:, 0].tolist() == [3.0, 3.0, 3.0]
    assert window.held.tolist() == [0]


def test_the_target_bootstraps_with_each_transitions_own_discount() -> None:
    torch.manual_seed(0)
    online, target = DuelingQNetwork(3, 4, (8,)), DuelingQNetwork(3, 4, (8,))
    next_obs = torch.randn(5, 3)
    rewards, dones = torch.randn(5), torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0])
    discounts = torch.tensor([0.9, 0.81, 0.729, 0.0, 1.0])
    got = double_dqn_targets(online, target, rewards, next_obs, dones, discounts)
    for i in range(5):
        one = double_dqn_targets(
            online, target, rewards[i : i + 1], next_obs[i : i + 1], dones[i : i + 1], float(discounts[i])
        )
        torch.testing.assert_close(got[i : i + 1], one)
    assert got[2] == rewards[2] and got[3] == rewards[3]


CI = get_preset("ci").replace(total_env_steps=800, eval_episodes=0)


def test_both_trainers_store_n_step_transitions_and_train() -> None:
    gammas = {np.float32(CI.gamma**k) for k in (1, 2, 3)}
    single = DQNTrainer(CI.replace(n_step=3), get_scenario("static"), EXPERTS["nav"].weights)
    single.run()
    ensemble = EnsembleTrainer(CI.replace(n_step=3), "static", intent=False, method="ca")
    ensemble.run()
    for trainer in (single, ensemble):
        replay = trainer.replay
        assert replay.discounts is not None and set(replay.discounts[: len(replay)].tolist()) <= gammas
        # Every env step but the ones still held in the window is stored once.
        assert len(replay) == trainer.record.env_steps - int(trainer.n_step.held.sum())
        assert trainer.record.updates > 0
    one_step = DQNTrainer(CI, get_scenario("static"), EXPERTS["nav"].weights)
    assert one_step.n_step is None and one_step.replay.discounts is None


def test_n_step_below_one_is_refused() -> None:
    with pytest.raises(ConfigError, match="n_step must be >= 1"):
        CI.replace(n_step=0)


def test_a_discounted_replay_refuses_a_transition_without_its_discount_and_the_other_way() -> None:
    one = (np.zeros((1, 2), np.float32), np.zeros(1, np.int64), np.zeros(1), np.zeros((1, 2), np.float32), np.zeros(1))
    with pytest.raises(ConfigError, match="discounts must be given exactly when"):
        ReplayBuffer(4, 2, discounted=True).add(*one)
    with pytest.raises(ConfigError, match="discounts must be given exactly when"):
        ReplayBuffer(4, 2).add(*one, discounts=np.ones(1))
