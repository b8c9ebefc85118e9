"""The expert ensemble: the max-advantage switch and its ablation rules on crafted values, the
ensemble as a method (winning expert and advantages reported, S_aug through its own intent
stage), policy folders resolved per scenario, and a short training run of both schemes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icsrl_mav.agents import get_preset
from icsrl_mav.agents.ensemble import (
    INTENT_LEADS,
    EnsemblePolicy,
    Expert,
    load_ensemble,
    resolve_policy,
    switch,
)
from icsrl_mav.agents.ensemble_train import cv_augmented, train_ensemble
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.errors import CheckpointError, ConfigError
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import get_scenario

NAMES = ("nav", "main", "eva")


def crafted() -> tuple[np.ndarray, np.ndarray]:
    """Two rows, three experts, four actions.

    Row 0: ``main`` has the largest advantage (action 2, A = 3) although ``nav`` has the largest
    Q (value 10); mean-Q prefers action 1. Row 1: ``eva`` wins by advantage on action 3."""
    value = np.array([[10.0, 0.0, 1.0], [0.0, 0.0, 5.0]])
    adv = np.array(
        [
            [[1.0, 2.0, -1.5, -1.5], [-1.0, -1.0, 3.0, -1.0], [0.0, 0.5, 0.0, -0.5]],
            [[0.5, -0.5, 0.0, 0.0], [1.0, 0.0, -1.0, 0.0], [-1.0, -1.0, -2.0, 4.0]],
        ]
    )
    return value[:, :, None] + adv, value


def test_max_advantage_picks_the_expert_with_the_largest_centred_advantage() -> None:
    q, value = crafted()
    result = switch(q, value, "max_advantage", NAMES)
    assert result.expert.tolist() == [1, 2]
    assert result.action.tolist() == [2, 3]


def test_ablation_rules_on_crafted_values() -> None:
    q, value = crafted()
    max_q = switch(q, value, "max_q", NAMES)
    assert max_q.expert.tolist() == [0, 2] and max_q.action.tolist() == [1, 3]  # nav's V = 10 dominates row 0
    mean_q = switch(q, value, "mean_q", NAMES)
    # Row 0 mean Q over experts: [3.67, 4.5, 3.83, 2.67] -> action 1, where nav's advantage (2) is largest.
    assert mean_q.action.tolist() == [1, 3] and mean_q.expert.tolist() == [0, 2]
    alone = switch(q, value, "eva", NAMES)
    assert alone.expert.tolist() == [2, 2] and alone.action.tolist() == [1, 3]
    with pytest.raises(ConfigError, match="unknown switch rule"):
        switch(q, value, "median", NAMES)


def test_ties_go_to_the_lower_expert_then_the_lower_action() -> None:
    q = np.zeros((1, 3, 4))
    assert switch(q, np.zeros((1, 3))).expert.tolist() == [0]
    assert switch(q, np.zeros((1, 3))).action.tolist() == [0]


class FixedAdvantage(DuelingQNetwork):
    """A dueling network whose outputs ignore the observation: V = value, A = advantage."""

    def __init__(self, obs_size: int, value: float, advantage: np.ndarray) -> None:
        super().__init__(obs_size, len(advantage), (2,))
        self._v, self._a = value, torch.tensor(advantage, dtype=torch.float32)

    def forward(self, obs: torch.Tensor):  # type: ignore[override]
        from icsrl_mav.agents.network import DuelingOutput

        n = obs.shape[0]
        a = self._a.expand(n, -1)
        v = torch.full((n, 1), self._v)
        return DuelingOutput(q=v + a - a.mean(dim=1, keepdim=True), value=v, advantage=a)


def test_policy_reports_winner_and_advantages_and_flies_the_winning_action() -> None:
    config = get_scenario("static")
    layout = ObservationLayout.for_scenario(config)
    a_nav, a_eva = np.zeros(15), np.zeros(15)
    a_nav[3], a_eva[11] = 1.0, 2.0
    experts = [Expert("nav", FixedAdvantage(layout.size, 50.0, a_nav), layout)]
    experts.append(Expert("eva", FixedAdvantage(layout.size, -50.0, a_eva), layout))
    policy = EnsemblePolicy(experts, config)
    from icsrl_mav.world import World

    x = World(config, 3, seed=1).decision_input()
    d = policy.decide(x)
    assert d.expert.tolist() == [1, 1, 1] and d.action.tolist() == [11, 11, 11]
    assert d.info["advantages"].shape == (3, 2, 15)
    np.testing.assert_allclose(d.info["advantages"][0, 1], a_eva - a_eva.mean(), atol=1e-4)
    np.testing.assert_allclose(d.command, policy.grid[[11, 11, 11]])
    assert EnsemblePolicy(experts, config, rule="max_q").decide(x).expert.tolist() == [0, 0, 0]


def test_cv_augmented_predicts_constant_velocity_of_valid_slots_only() -> None:
    config = get_scenario("static")
    from icsrl_mav.world import World

    x = World(config, 4, seed=3).decision_input()
    aug = cv_augmented(x, np.array([5.0, 10.0]))
    wi, ki = np.nonzero(x.hostile_valid)
    np.testing.assert_allclose(aug.predicted_m[wi, ki, 1], x.hostile_pos_m[wi, ki] + 10.0 * x.hostile_vel_m_s[wi, ki])
    assert not aug.predicted_m[~x.hostile_valid].any()


@pytest.fixture(scope="module")
def tiny_ics(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("ics") / "contested"
    config = get_preset("ci").replace(total_env_steps=1_200, eval_episodes=4, eval_interval=1_200)
    result = train_ensemble(
        config, "contested", scheme="winner", checkpoint_dir=folder, csv_path=folder.parent / "log.csv"
    )
    return folder, result


def test_training_writes_a_loadable_ensemble_with_intent_for_main(tiny_ics) -> None:
    folder, result = tiny_ics
    assert [e.name for e in result.experts] == ["nav", "main", "eva"]
    assert result.experts[1].layout.intent_leads == INTENT_LEADS and not result.experts[0].uses_intent
    line = (folder.parent / "log.csv").read_text().splitlines()
    assert line[0].startswith("env_steps,") and "eval_share_eva" in line[0] and len(line) == 2
    contested = get_scenario("contested")
    # The root folder resolves to the sub-folder whose layout the scenario gives.
    assert resolve_policy(folder.parent, contested) == folder
    with pytest.raises(CheckpointError, match="no policy for scenario 'static'"):
        resolve_policy(folder.parent, get_scenario("static"))
    policy = load_ensemble(folder.parent, contested)
    assert policy.uses_intent and policy.names == ("nav", "main", "eva")
    x = result.experts[0].network(torch.zeros(1, result.experts[0].layout.size))
    assert x.q.shape == (1, 15)
    # Same greedy actions as the in-memory networks (checkpoint round trip).
    from icsrl_mav.world import World

    inputs = World(contested, 8, seed=5).decision_input()
    live = EnsemblePolicy(result.experts, contested).decide(inputs)
    loaded = policy.decide(inputs)
    np.testing.assert_array_equal(live.action, loaded.action)
    np.testing.assert_array_equal(live.expert, loaded.expert)


def test_ensemble_method_runs_episodes_and_reports_expert_usage(tiny_ics) -> None:
    folder, _ = tiny_ics
    contested = get_scenario("contested")
    policy = load_ensemble(folder, contested)
    summary = run_episodes(lambda c, s: policy, contested, 6, 0).summary()
    assert len(summary["expert_usage"]) >= 1 and abs(sum(summary["expert_usage"]) - 1.0) < 1e-3
    assert policy.last_input is not None and policy.last_input.predicted_m.shape == (6, 5, 10, 2)


@pytest.mark.parametrize("scheme", ["winner", "shared"])
def test_ensemble_training_with_the_same_seed_gives_the_same_experts_and_log(scheme: str) -> None:
    config = get_preset("ci").replace(total_env_steps=800, eval_episodes=2, eval_interval=400)
    first, again = (train_ensemble(config, "static", scheme=scheme) for _ in range(2))
    assert first.metrics["updates"] == again.metrics["updates"] > 0

    def steady(history: list[dict]) -> list[dict]:
        return [{k: v for k, v in entry.items() if k != "wall_s"} for entry in history]

    assert len(first.history) == 2 and steady(first.history) == steady(again.history)
    for a, b in zip(first.experts, again.experts, strict=True):
        for (name, x), y in zip(a.network.state_dict().items(), b.network.state_dict().values(), strict=True):
            assert torch.equal(x, y), f"{a.name}.{name} differs between two runs with seed {config.seed}"
    other = train_ensemble(config.replace(seed=1, eval_episodes=0), "static", scheme=scheme)
    assert not torch.equal(other.experts[1].network.trunk[0].weight, first.experts[1].network.trunk[0].weight)


def test_shared_scheme_updates_every_expert_on_every_batch() -> None:
    config = get_preset("ci").replace(total_env_steps=800, eval_episodes=0, learning_starts=200)
    result = train_ensemble(config, "static", ("nav", "eva"), intent=False, scheme="shared")
    assert [e.name for e in result.experts] == ["nav", "eva"]
    assert result.metrics["updates"] == 800 // 4 - 200 // 4 + 1
    with pytest.raises(ConfigError, match="unknown training scheme"):
        train_ensemble(config, "static", scheme="everyone")


def test_intent_metrics_score_predictions_against_later_measurements(tiny_ics) -> None:
    folder, _ = tiny_ics
    contested = get_scenario("contested")
    policy = load_ensemble(folder, contested)
    assert policy.intent_metrics() == {}
    run_episodes(lambda c, s: policy, contested, 8, 1)
    m = policy.intent_metrics()
    assert m["predictions"] > 0 and 0.0 <= m["pa"] <= 1.0 and m["fde_m"] >= 0.0 and m["ade_m"] > 0.0
