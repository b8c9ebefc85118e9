"""Agents: the dueling identity, double-DQN targets, replay at episode boundaries, config, experts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from icsrl_mav.agents.config import PRESETS, DQNConfig, get_preset
from icsrl_mav.agents.dqn import double_dqn_targets, update_target
from icsrl_mav.agents.experts import EXPERTS
from icsrl_mav.agents.network import DuelingOutput, DuelingQNetwork
from icsrl_mav.agents.policy import epsilon_greedy
from icsrl_mav.agents.replay import PLAIN, LabelSampler, ReplayBuffer, UniformSampler, next_observations
from icsrl_mav.env import InfiltrationVectorEnv
from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import RewardWeights

# --- network ---------------------------------------------------------------------------------


def test_dueling_q_is_value_plus_advantage_minus_its_mean() -> None:
    torch.manual_seed(0)
    net = DuelingQNetwork(obs_size=42, n_actions=15, hidden_sizes=(32, 16))
    out = net(torch.randn(8, 42))
    assert out.q.shape == (8, 15) and out.value.shape == (8, 1) and out.advantage.shape == (8, 15)
    expected = out.value + out.advantage - out.advantage.mean(dim=1, keepdim=True)
    torch.testing.assert_close(out.q, expected, rtol=0, atol=0)
    # The identifiable advantage has zero mean over actions and ranks actions as Q does.
    torch.testing.assert_close(out.centered_advantage.mean(dim=1), torch.zeros(8), rtol=0, atol=1e-6)
    assert torch.equal(out.centered_advantage.argmax(dim=1), out.q.argmax(dim=1))


def test_dueling_q_ignores_a_constant_added_to_the_advantage_head() -> None:
    torch.manual_seed(0)
    net = DuelingQNetwork(10, 4, (8,))
    x = torch.randn(5, 10)
    before = net(x).q
    with torch.no_grad():
        net.advantage_head.bias += 3.0
    torch.testing.assert_close(net(x).q, before)


def test_network_rejects_empty_sizes_and_round_trips_its_config() -> None:
    with pytest.raises(ConfigError):
        DuelingQNetwork(0, 15)
    with pytest.raises(ConfigError):
        DuelingQNetwork(42, 15, ())
    net = DuelingQNetwork(42, 15, (64, 32))
    assert DuelingQNetwork.from_config(net.config_dict()).config_dict() == net.config_dict()


# --- double-DQN target -------------------------------------------------------------------------


class TableQ(torch.nn.Module):
    """Q(s, .) = table[s] for one-hot states s: a hand-made network for target checks."""

    def __init__(self, table: list[list[float]]) -> None:
        super().__init__()
        self.table = torch.tensor(table)

    def forward(self, obs: torch.Tensor) -> DuelingOutput:
        q = obs @ self.table
        return DuelingOutput(q=q, value=q.mean(dim=1, keepdim=True), advantage=q)


def test_double_dqn_target_evaluates_the_online_argmax_with_the_target_net() -> None:
    online = TableQ([[1.0, 5.0, 2.0], [0.0, 0.0, 9.0]])  # argmax: state 0 -> 1, state 1 -> 2
    target = TableQ([[10.0, 3.0, 7.0], [4.0, 8.0, -2.0]])
    next_obs = torch.eye(2)[[0, 1, 0]]
    rewards = torch.tensor([1.0, -1.0, 0.5])
    dones = torch.tensor([0.0, 0.0, 1.0])
    got = double_dqn_targets(online, target, rewards, next_obs, dones, gamma=0.9)  # type: ignore[arg-type]
    # Row 0: 1 + 0.9 * Q_target(s0, a=1) = 1 + 2.7; row 1: -1 + 0.9 * Q_target(s1, a=2) = -1 - 1.8;
    # row 2 terminated: its reward alone.
    torch.testing.assert_close(got, torch.tensor([3.7, -2.8, 0.5]))
    plain = double_dqn_targets(online, target, rewards, next_obs, dones, gamma=0.9, double=False)  # type: ignore[arg-type]
    torch.testing.assert_close(plain, torch.tensor([1.0 + 9.0, -1.0 + 7.2, 0.5]))


def test_target_update_copies_or_interpolates() -> None:
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    w_a, w_b = a.weight.detach().clone(), b.weight.detach().clone()
    update_target(a, b, tau=0.25)
    torch.testing.assert_close(b.weight, w_b + 0.25 * (w_a - w_b))
    update_target(a, b, tau=1.0)
    assert torch.equal(b.weight, a.weight)


# --- replay ------------------------------------------------------------------------------------


def _fill_until_episode_end(env: InfiltrationVectorEnv, rb: ReplayBuffer, steps: int = 50) -> dict:
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.integers(0, 15, env.num_envs)
        next_obs, rewards, terminated, truncated, infos = env.step(actions)
        rb.add(obs, actions, rewards, next_observations(next_obs, infos), terminated)
        if "_final_obs" in infos:
            return {"obs": next_obs, "terminated": terminated, "truncated": truncated, "infos": infos}
        obs = next_obs
    raise AssertionError(f"no episode ended within {steps} steps")


def test_a_truncated_transition_points_at_the_final_obs_and_bootstraps() -> None:
    config = get_scenario("static").replace(time_limit_s=5.0)
    env = InfiltrationVectorEnv(3, config)
    rb = ReplayBuffer(100, env.single_observation_space.shape[0], seed=0)
    end = _fill_until_episode_end(env, rb)
    assert end["truncated"].all() and not end["terminated"].any()
    assert len(rb) == 5 * 3
    last = slice(len(rb) - 3, len(rb))
    elapsed = ObservationLayout.for_scenario(config).index("elapsed")
    next_obs = rb.next_obs[PLAIN]
    np.testing.assert_array_equal(next_obs[last], end["infos"]["final_obs"])
    np.testing.assert_allclose(next_obs[last, elapsed], 1.0)  # the episode's last state ...
    np.testing.assert_allclose(end["obs"][:, elapsed], 0.0)  # ... not the next episode's first
    np.testing.assert_array_equal(rb.dones[last], 0.0)  # timeout: not terminal
    assert not np.array_equal(next_obs[last], end["obs"])


def test_a_terminated_transition_is_done_and_ends_at_the_final_obs() -> None:
    config = get_scenario("static").replace(success_radius_m=20_000.0)  # success on the first step
    env = InfiltrationVectorEnv(2, config)
    rb = ReplayBuffer(100, env.single_observation_space.shape[0], seed=0)
    end = _fill_until_episode_end(env, rb)
    assert end["terminated"].all() and not end["truncated"].any()
    np.testing.assert_array_equal(rb.dones[:2], 1.0)
    np.testing.assert_array_equal(rb.next_obs[PLAIN][:2], end["infos"]["final_obs"])
    assert not np.array_equal(rb.next_obs[PLAIN][:2], end["obs"])


def test_next_observations_substitutes_only_the_ended_rows() -> None:
    next_obs = np.zeros((3, 2), dtype=np.float32)
    infos = {"final_obs": np.full((3, 2), 7.0, dtype=np.float32), "_final_obs": np.array([False, True, False])}
    out = next_observations(next_obs, infos)
    np.testing.assert_array_equal(out, [[0, 0], [7, 7], [0, 0]])
    assert not next_obs.any()  # the env's array is left alone
    assert next_observations(next_obs, {}) is next_obs


def test_replay_ring_overwrites_the_oldest_and_samples_reproducibly() -> None:
    rb = ReplayBuffer(5, 1, seed=1)
    for step in range(3):
        rows = np.array([[2 * step], [2 * step + 1]], dtype=np.float32)
        rb.add(rows, np.array([step, step]), np.ones(2), rows + 1, np.zeros(2))
    assert len(rb) == 5
    assert sorted(rb.obs[PLAIN][:, 0].tolist()) == [1, 2, 3, 4, 5]  # transition 0 was overwritten
    a, b = ReplayBuffer(5, 1, seed=9), ReplayBuffer(5, 1, seed=9)
    for buf in (a, b):
        buf.add(rb.obs, rb.actions, rb.rewards, rb.next_obs, rb.dones)
    assert torch.equal(a.sample(16).obs, b.sample(16).obs)
    with pytest.raises(ConfigError):
        ReplayBuffer(5, 1).sample(1)
    with pytest.raises(ConfigError, match="exceed the capacity"):
        ReplayBuffer(1, 1).add(np.zeros((2, 1)), np.zeros(2), np.zeros(2), np.zeros((2, 1)), np.zeros(2))


def _ensemble_replay(capacity: int = 8) -> ReplayBuffer:
    """Two views, two reward columns, labels 0/1: row i holds obs i, reward (i, -i), label i % 2."""
    rb = ReplayBuffer(capacity, {PLAIN: 1, "aug": 2}, seed=4, reward_columns=2)
    rows = np.arange(6, dtype=np.float32)
    obs = {PLAIN: rows[:, None], "aug": np.stack([rows, 10 * rows], axis=1)}
    rb.add(obs, rows.astype(np.int64), np.stack([rows, -rows], axis=1), obs, np.zeros(6), rows.astype(np.int64) % 2)
    return rb


def test_one_replay_holds_several_views_and_reward_columns() -> None:
    rb = _ensemble_replay()
    idx = np.array([5, 2])
    aug = rb.batch(idx, "aug", column=1)
    np.testing.assert_array_equal(aug.obs.numpy(), [[5, 50], [2, 20]])
    np.testing.assert_array_equal(aug.rewards.numpy(), [-5, -2])
    plain = rb.batch(idx)  # the plain view, the first column
    np.testing.assert_array_equal(plain.obs.numpy(), [[5], [2]])
    np.testing.assert_array_equal(plain.rewards.numpy(), [5, 2])
    assert plain.rewards.dtype == torch.float32 and plain.actions.dtype == torch.int64


def test_the_label_sampler_draws_only_its_labels_and_drops_overwritten_rows() -> None:
    rb = _ensemble_replay()
    sampler = LabelSampler(rb, batch_size=64, n_labels=3, refresh_updates=10)
    for k in (0, 1):
        assert set(rb.labels[sampler.indices(k, updates=0)].tolist()) == {k}
    assert sampler.indices(2, updates=0).size == 0  # nothing labelled 2 yet
    # The ring overwrites rows 6, 7, 0, 1 with label 1; the pools (built at update 0) are stale
    # until update 10: label 0's draws drop the overwritten row 0.
    four = {PLAIN: np.ones((4, 1)), "aug": np.ones((4, 2))}
    rb.add(four, np.ones(4), np.ones((4, 2)), four, np.zeros(4), np.ones(4, np.int64))
    stale = sampler.indices(0, updates=5)
    assert 0 < stale.size < 64 and 0 not in stale.tolist() and set(rb.labels[stale].tolist()) == {0}
    assert set(sampler.indices(0, updates=10).tolist()) == {2, 4}  # rebuilt
    uniform = UniformSampler(rb, batch_size=32).indices(0, updates=0)
    assert uniform.size == 32 and uniform.max() < len(rb)
    with pytest.raises(ConfigError, match="one array given for the views"):
        rb.add(np.ones((4, 1)), np.ones(4), np.ones((4, 2)), np.ones((4, 1)), np.zeros(4))


# --- config and experts -----------------------------------------------------------------------


def test_every_config_field_has_a_docstring() -> None:
    import ast
    import inspect

    import icsrl_mav.agents.config as module

    tree = ast.parse(inspect.getsource(module))
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "DQNConfig")
    documented = {
        stmt.target.id
        for stmt, nxt in zip(cls.body, cls.body[1:], strict=False)
        if isinstance(stmt, ast.AnnAssign)
        and isinstance(stmt.target, ast.Name)
        and isinstance(nxt, ast.Expr)
        and isinstance(nxt.value, ast.Constant)
    }
    assert {f.name for f in dataclasses.fields(DQNConfig)} == documented


def test_presets_paper_values_and_validation() -> None:
    assert PRESETS["fast"] == DQNConfig()
    paper = get_preset("paper")
    assert (paper.buffer_size, paper.total_episodes, paper.lr, paper.gamma, paper.batch_size) == (
        500_000,
        40_000,
        1e-5,
        0.99,
        512,
    )
    assert DQNConfig.from_dict(paper.to_dict()) == paper
    with pytest.raises(ConfigError, match="unknown DQN preset"):
        get_preset("huge")
    with pytest.raises(ConfigError, match="tau"):
        DQNConfig(tau=0.0)
    with pytest.raises(ConfigError, match="no field"):
        DQNConfig().replace(learning_rate=1.0)
    c = DQNConfig(epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=100)
    assert (c.epsilon(0), c.epsilon(50), c.epsilon(100), c.epsilon(10_000)) == pytest.approx((1.0, 0.55, 0.1, 0.1))


def test_expert_profiles_follow_the_paper_roles() -> None:
    nav, main, eva = EXPERTS["nav"], EXPERTS["main"], EXPERTS["eva"]
    assert list(EXPERTS) == ["nav", "main", "eva"]
    assert main.weights == RewardWeights() and main.uses_intent
    assert not nav.uses_intent and not eva.uses_intent
    assert nav.weights.c_enemy == 0.0 and nav.weights.lambda_dis > main.weights.lambda_dis
    assert eva.weights.c_enemy < main.weights.c_enemy < 0 and eva.weights.c_fail <= main.weights.c_fail


def test_the_loop_rules_stop_learn_and_explore_as_configured() -> None:
    config = get_preset("ci").replace(total_env_steps=100, total_episodes=3, learning_starts=8, train_frequency=2)
    assert [config.finished(s, e) for s, e in ((99, 2), (100, 0), (12, 3))] == [False, True, True]
    assert not config.replace(total_episodes=0).finished(99, 10**6)
    assert [config.updates_due(s, v) for s, v in ((4, 2), (8, 3), (8, 4))] == [False, False, True]
    greedy = np.full(1000, 7)
    actions, explore = epsilon_greedy(np.random.default_rng(0), 0.25, greedy, 15)
    assert abs(explore.mean() - 0.25) < 0.05 and (actions[~explore] == 7).all()
    assert set(actions[explore].tolist()) > {0, 14}  # uniform over the 15 actions
    assert (epsilon_greedy(np.random.default_rng(0), 0.0, greedy, 15)[0] == 7).all()
