"""The DQN trainer end to end on the ``ci`` preset: determinism, checkpoints, the greedy policy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from icsrl_mav.agents.config import get_preset
from icsrl_mav.agents.dqn import TrainResult, train_dqn
from icsrl_mav.agents.experts import EXPERTS
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.policy import DQNPolicy
from icsrl_mav.agents.store import load_q_network
from icsrl_mav.checkpoint import read_meta
from icsrl_mav.env import OBS_BOUND
from icsrl_mav.errors import CheckpointError
from icsrl_mav.observation import ObservationLayout, action_grid
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import World

CI = get_preset("ci")
STATIC = get_scenario("static")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[TrainResult, Path, Path]:
    root = tmp_path_factory.mktemp("dqn")
    result = train_dqn(
        CI,
        STATIC,
        EXPERTS["nav"].weights,
        log_path=root / "train_log.jsonl",
        checkpoint_dir=root / "ckpt",
        command="pytest tests/test_agents_training.py",
        extra={"expert": "nav"},
    )
    return result, root / "ckpt", root / "train_log.jsonl"


def _losses(result: TrainResult) -> list[float]:
    return [h["loss"] for h in result.record.history]


def test_training_with_the_same_seed_gives_the_same_weights_and_loss_curve(
    trained: tuple[TrainResult, Path, Path],
) -> None:
    first, _, _ = trained
    again = train_dqn(CI, STATIC, EXPERTS["nav"].weights)
    assert first.record.updates == again.record.updates > 0
    assert _losses(first) == _losses(again)
    for (name, a), b in zip(first.network.state_dict().items(), again.network.state_dict().values(), strict=True):
        assert torch.equal(a, b), f"{name} differs between two runs with seed {CI.seed}"
    other = train_dqn(CI.replace(seed=1, eval_episodes=0), STATIC, EXPERTS["nav"].weights)
    assert not torch.equal(other.network.trunk[0].weight, first.network.trunk[0].weight)


def test_training_writes_a_log_line_per_interval(trained: tuple[TrainResult, Path, Path]) -> None:
    result, _, log_path = trained
    lines = [json.loads(line) for line in log_path.read_text().splitlines()]
    assert [line["env_steps"] for line in lines] == [1_000, 2_000]
    for key in ("episodes", "train_return_mean", "train_sr", "eval_sr", "loss", "epsilon", "wall_s"):
        assert key in lines[-1]
    assert result.record.env_steps == CI.total_env_steps
    assert result.record.final_eval["episodes"] == CI.eval_episodes


def test_checkpoint_round_trip_gives_identical_actions(trained: tuple[TrainResult, Path, Path]) -> None:
    result, ckpt, _ = trained
    network, meta = load_q_network(ckpt, layout=ObservationLayout.for_scenario(STATIC), scenario=STATIC)
    for a, b in zip(result.network.state_dict().values(), network.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert meta.seed == CI.seed and meta.command.startswith("pytest")
    assert meta.extra["dqn_config"] == CI.to_dict()
    assert meta.extra["reward_weights"]["c_enemy"] == EXPERTS["nav"].weights.c_enemy
    assert meta.extra["expert"] == "nav"
    assert meta.metrics["final_eval"]["episodes"] == CI.eval_episodes and meta.metrics["wall_s"] > 0
    obs = np.clip(World(STATIC, 16, seed=5).observe(), -OBS_BOUND, OBS_BOUND)
    with torch.no_grad():
        x = torch.from_numpy(obs)
        assert torch.equal(result.network(x).q.argmax(1), network(x).q.argmax(1))


def test_loading_for_another_layout_or_scenario_names_the_differing_fields(
    trained: tuple[TrainResult, Path, Path],
) -> None:
    _, ckpt, _ = trained
    with pytest.raises(CheckpointError, match=r"observation_layout\.sensor_range_m: checkpoint has 2000"):
        DQNPolicy.from_checkpoint(ckpt, get_scenario("contested"))
    with pytest.raises(CheckpointError, match=r"observation_layout\.intent_leads"):
        load_q_network(ckpt, layout=ObservationLayout.for_scenario(STATIC, intent_leads=(5,)))
    # The dynamic scenario reads the same layout: allowed, unless the same scenario is required.
    DQNPolicy.from_checkpoint(ckpt, get_scenario("dynamic"))
    with pytest.raises(CheckpointError, match="scenario_digest"):
        DQNPolicy.from_checkpoint(ckpt, get_scenario("dynamic"), same_scenario=True)
    assert read_meta(ckpt).scenario_digest == STATIC.digest()


def test_greedy_policy_decides_the_argmax_of_the_network_on_the_encoded_input() -> None:
    torch.manual_seed(0)
    network = DuelingQNetwork(World.obs_size(STATIC), 15, (32, 32))
    policy = DQNPolicy(network, STATIC)
    world = World(STATIC, 32, seed=11)
    for _ in range(30):  # some steps in, so hostiles come into view
        x = world.decision_input()
        decision = policy.decide(x)
        obs = np.clip(ObservationLayout.for_scenario(STATIC).encode(x), -OBS_BOUND, OBS_BOUND)
        with torch.no_grad():
            expected = network(torch.from_numpy(obs)).q
        np.testing.assert_array_equal(decision.action, expected.argmax(1).numpy())
        np.testing.assert_array_equal(decision.command, action_grid(STATIC)[decision.action])
        np.testing.assert_allclose(decision.info["q"], expected.numpy())
        world.step(decision.command)
    policy.reset(None)  # stateless, but part of the protocol
