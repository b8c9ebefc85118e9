"""``icsrl train``: a tiny run of each learned method writes a policy folder that ``icsrl evaluate
--policy`` flies, a CSV log and a training record; ``--set`` overrides are typed and checked."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from icsrl_mav.cli import main
from icsrl_mav.commands.train import parse_overrides
from icsrl_mav.errors import ConfigError


def test_overrides_take_the_field_types() -> None:
    got = parse_overrides(["total_env_steps=1e6", "lr=3e-4", "hidden_sizes=64,32", "double=false"])
    assert got == {"total_env_steps": 1_000_000, "lr": 3e-4, "hidden_sizes": (64, 32), "double": False}
    with pytest.raises(ConfigError, match="FIELD=VALUE"):
        parse_overrides(["learning_rate=1"])


@pytest.mark.parametrize("method", ["ddqn", "ca"])
def test_train_writes_policy_logs_and_record_that_evaluate_flies(method: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / method
    args = ["train", "--method", method, "--scenario", "static", "--seed", "3", "--out", str(out), "--preset", "ci"]
    assert main([*args, "--set", "total_env_steps=1000", "--set", "eval_episodes=2", "--no-progress"]) == 0
    record = json.loads((out / "training_record.json").read_text())
    assert record["seed"] == 3 and record["overrides"] == {"total_env_steps": 1000, "eval_episodes": 2}
    assert record["scenario"] == "static" and len(record["scenario_digest"]) >= 8 and record["wall_s"] > 0
    rows = list(csv.DictReader((out / "train_log.csv").open()))
    assert rows and int(rows[-1]["env_steps"]) == 1000 and "eval_sr" in rows[-1]
    capsys.readouterr()
    summary = tmp_path / "eval.json"
    evaluate = ["evaluate", "--method", method, "--policy", str(out), "--episodes", "3", "--no-progress"]
    assert main([*evaluate, "--json", str(summary)]) == 0
    result = json.loads(summary.read_text())
    assert result["episodes"] == 3 and len(result["expert_usage"]) >= 1
