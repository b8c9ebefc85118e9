"""The best-snapshot rule and the training log (JSON lines, CSV, TensorBoard) both trainers share."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from icsrl_mav.agents.config import get_preset
from icsrl_mav.agents.dqn import evaluate_greedy, train_dqn
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.trainlog import BestSnapshot, TrainLog, tensorboard_available
from icsrl_mav.errors import ConfigError
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import RewardWeights


def _net(fill: float) -> DuelingQNetwork:
    net = DuelingQNetwork(4, 3, (8,))
    with torch.no_grad():
        for p in net.parameters():
            p.fill_(fill)
    return net


def test_best_snapshot_restores_the_networks_of_the_highest_sr_then_fewest_exposures() -> None:
    net = _net(0.0)
    best = BestSnapshot()
    for step, (sr, aec) in enumerate([(0.2, 1.0), (0.6, 2.0), (0.6, 1.5), (0.4, 0.1)], start=1):
        with torch.no_grad():
            for p in net.parameters():
                p.fill_(float(step))
        best.offer({"env_steps": step * 100, "eval_sr": sr, "eval_aec": aec}, [net])
    last = {"env_steps": 400, "eval_sr": 0.4, "eval_aec": 0.1}
    picked = best.restore([net], last)
    assert picked is not None and picked["env_steps"] == 300 and picked["eval_sr"] == 0.6
    assert picked["last"] == last
    assert all(torch.all(p == 3.0) for p in net.parameters()), "the network of the 300-step evaluation is back"


def test_best_snapshot_with_an_exposure_cost_trades_sr_for_fewer_exposures() -> None:
    # (SR, AEC) of four evaluations, as a stage 2 with n-step returns logged them: SR creeps up as
    # the exposures double. At cost 0.1 an AEC of 0.1 is worth one point of SR.
    evaluations = [(0.925, 0.105), (0.97, 0.155), (0.975, 0.29), (0.98, 0.31)]
    picks = {}
    for cost in (0.0, 0.01, 0.1, 1.0):
        net = _net(0.0)
        best = BestSnapshot(exposure_cost=cost)
        for step, (sr, aec) in enumerate(evaluations, start=1):
            with torch.no_grad():
                for p in net.parameters():
                    p.fill_(float(step))
            best.offer({"env_steps": step * 100, "eval_sr": sr, "eval_aec": aec}, [net])
        picked = best.restore([net], None)
        assert picked is not None
        assert all(torch.all(p == picked["env_steps"] / 100) for p in net.parameters())
        picks[cost] = (picked["env_steps"], picked["rule"])
    assert picks[0.0] == (400, "best monitoring eval_sr, then lowest eval_aec")
    assert picks[0.01] == (400, "best monitoring eval_sr - 0.01 * eval_aec, then lowest eval_aec")
    assert picks[0.1][0] == 200  # 0.97 - 0.0155 = 0.9545 beats 0.98 - 0.031 = 0.949
    assert picks[1.0][0] == 100  # 0.925 - 0.105 = 0.82 beats 0.97 - 0.155 = 0.815


def test_keep_best_exposure_cost_is_a_config_field_that_refuses_a_negative_cost() -> None:
    config = get_preset("ci").replace(keep_best_exposure_cost=0.1)
    assert config.keep_best_exposure_cost == 0.1
    with pytest.raises(ConfigError, match="keep_best_exposure_cost must be >= 0"):
        get_preset("ci").replace(keep_best_exposure_cost=-0.1)


def test_best_snapshot_disabled_keeps_the_last_networks() -> None:
    net = _net(7.0)
    best = BestSnapshot(enabled=False)
    assert not best.offer({"env_steps": 1, "eval_sr": 1.0}, [net])
    assert best.restore([net], None) is None
    assert all(torch.all(p == 7.0) for p in net.parameters())


@pytest.mark.parametrize("exposure_cost", [0.0, 0.5])
def test_keep_best_ships_the_network_that_scored_best_on_the_monitoring_episodes(exposure_cost: float) -> None:
    config = get_preset("ci").replace(
        total_env_steps=3_000, eval_interval=500, eval_episodes=6, keep_best_exposure_cost=exposure_cost
    )
    scenario = get_scenario("static")
    result = train_dqn(config, scenario, RewardWeights())
    history = result.record.history
    top = max(history, key=lambda h: (h["eval_sr"] - exposure_cost * h["eval_aec"], -h["eval_aec"]))
    selected = result.record.selected
    assert selected is not None and selected["env_steps"] == top["env_steps"]
    assert selected["last"]["env_steps"] == history[-1]["env_steps"]
    # The returned network really is that one: it scores the selected numbers again on the same episodes.
    again = evaluate_greedy(result.network, scenario, RewardWeights(), config.eval_episodes, config.eval_seed)
    assert (again["sr"], again["exposure_events_mean"]) == (top["eval_sr"], top["eval_aec"])
    assert result.record.final_eval == top["eval"]


def test_train_log_writes_json_lines_csv_and_tensorboard(tmp_path: Path) -> None:
    tb = tmp_path / "tb" if tensorboard_available() else None
    entries = [
        {"env_steps": 100, "loss": 0.5, "eval_sr": 0.1, "eval": {"sr": 0.1}},
        {"env_steps": 200, "loss": None, "eval_sr": 0.3, "eval": {"sr": 0.3}},
    ]
    with TrainLog(jsonl=tmp_path / "log.jsonl", csv_path=tmp_path / "log.csv", tensorboard=tb) as log:
        for entry in entries:
            log.write(entry)
    assert [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()] == entries
    rows = list(csv.DictReader((tmp_path / "log.csv").open()))
    assert [r["env_steps"] for r in rows] == ["100", "200"] and "eval" not in rows[0]
    if tb is None:
        pytest.skip("tensorboard is not installed (pip install 'icsrl-mav[train]'); JSON lines and CSV checked")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tb))
    events.Reload()
    got = [(e.step, e.value) for e in events.Scalars("eval_sr")]
    assert got == [(100, pytest.approx(0.1)), (200, pytest.approx(0.3))]
    assert [e.step for e in events.Scalars("loss")] == [100], "a missing value is not written"
