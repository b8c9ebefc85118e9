"""``icsrl train``: a tiny run of each learned method writes a policy folder that ``icsrl evaluate
--policy`` flies, a CSV log and a training record; ``--set`` overrides are typed and checked."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from icsrl_mav.agents.curves import read_log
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
    assert record["scheme"] == {"ddqn": None, "ca": "shared"}[method]  # each method's better scheme by default
    rows = list(csv.DictReader((out / "train_log.csv").open()))
    assert rows and int(rows[-1]["env_steps"]) == 1000 and "eval_sr" in rows[-1]
    capsys.readouterr()
    summary = tmp_path / "eval.json"
    evaluate = ["evaluate", "--method", method, "--policy", str(out), "--episodes", "3", "--no-progress"]
    assert main([*evaluate, "--json", str(summary)]) == 0
    result = json.loads(summary.read_text())
    assert result["episodes"] == 3 and len(result["expert_usage"]) >= 1


def test_learning_rate_decays_linearly_to_its_end_fraction() -> None:
    from icsrl_mav.agents.config import DQNConfig

    config = DQNConfig(lr=1e-3, lr_end_fraction=0.1, total_env_steps=1000)
    assert [config.learning_rate(s) for s in (0, 500, 1000, 5000)] == pytest.approx([1e-3, 5.5e-4, 1e-4, 1e-4])
    assert DQNConfig(lr=1e-3).learning_rate(10**9) == 1e-3  # constant by default
    with pytest.raises(ConfigError, match="lr_end_fraction"):
        DQNConfig(lr_end_fraction=0.0)


def _tensors(folder: Path) -> dict:
    from safetensors.numpy import load_file

    (path,) = folder.glob("*.safetensors")
    return load_file(path)


@pytest.mark.parametrize("method", ["ddqn", "ics"])
def test_init_starts_from_the_stored_networks_and_records_where_from(method: str, tmp_path: Path, capsys) -> None:
    base = ["train", "--method", method, "--scenario", "static", "--preset", "ci", "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a"), "--seed", "1", "--set", "total_env_steps=400"]) == 0
    # No update happens in the second run (learning never starts): its networks are the first run's.
    frozen = ["--set", "total_env_steps=400", "--set", "learning_starts=100000", "--seed", "2"]
    assert main([*base, "--out", str(tmp_path / "b"), "--init", str(tmp_path / "a"), *frozen]) == 0
    assert main([*base, "--out", str(tmp_path / "c"), *frozen]) == 0  # same run without --init
    for sub in ["."] if method == "ddqn" else ["nav", "main", "eva"]:
        a, b, c = (_tensors(tmp_path / run / sub) for run in "abc")
        assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
        assert any((a[k] != c[k]).any() for k in a)  # a fresh start is not the stored one
    record = json.loads((tmp_path / "b" / "training_record.json").read_text())
    first = json.loads((tmp_path / "a" / "training_record.json").read_text())
    assert record["init_from"] == {"folder": str(tmp_path / "a"), "command": first["command"]}
    # The chain: the source run as stage 1, this run as stage 2, and the totals.
    assert [st["seed"] for st in record["stages"]] == [1, 2]
    assert record["stages"][0]["command"] == first["command"]
    assert record["stages"][1]["init_from"] == record["init_from"]
    assert record["total_env_steps"] == 800
    assert record["total_wall_s"] == pytest.approx(first["wall_s"] + record["wall_s"], abs=0.11)
    fresh = json.loads((tmp_path / "c" / "training_record.json").read_text())
    assert fresh["init_from"] is None and "stages" not in fresh


def _log(folder: Path) -> list[dict]:
    """The run's log lines without their wall times (which differ between any two runs)."""
    return [{k: v for k, v in e.items() if k != "wall_s"} for e in read_log(folder / "train_log.jsonl")]


@pytest.mark.parametrize("method", ["ddqn", "ics"])
def test_eval_at_start_scores_the_starting_networks_and_changes_nothing_else(
    method: str, tmp_path: Path, capsys
) -> None:
    base = ["train", "--method", method, "--scenario", "static", "--preset", "ci", "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a"), "--seed", "1", "--set", "total_env_steps=400"]) == 0
    stage = [*base, "--init", str(tmp_path / "a"), "--seed", "2", "--set", "total_env_steps=400"]
    stage += ["--set", "eval_interval=200", "--set", "eval_episodes=4"]
    # Frozen (no update): the networks at 0, 200 and 400 steps are the starting ones, so every
    # evaluation scores the same, and keep_best keeps the first of the tie, the one at step 0.
    frozen = ["--set", "learning_starts=100000", "--set", "eval_at_start=true"]
    assert main([*stage, *frozen, "--out", str(tmp_path / "f")]) == 0
    log = _log(tmp_path / "f")
    assert [e["env_steps"] for e in log] == [0, 200, 400]
    assert len({(e["eval_sr"], e["eval_aec"]) for e in log}) == 1
    record = json.loads((tmp_path / "f" / "training_record.json").read_text())
    assert record["selected"]["env_steps"] == 0
    # Learning: the extra evaluation at step 0 leaves the rest of the run as it was without it.
    assert main([*stage, "--set", "eval_at_start=true", "--out", str(tmp_path / "b")]) == 0
    assert main([*stage, "--out", str(tmp_path / "c")]) == 0
    with_start, without = _log(tmp_path / "b"), _log(tmp_path / "c")
    assert with_start[0]["env_steps"] == 0 and with_start[1:] == without
    picked = {run: json.loads((tmp_path / run / "training_record.json").read_text())["selected"] for run in "bc"}
    if picked["b"]["env_steps"] == picked["c"]["env_steps"]:
        for sub in ["."] if method == "ddqn" else ["nav", "main", "eva"]:
            b, c = (_tensors(tmp_path / run / sub) for run in "bc")
            assert all((b[k] == c[k]).all() for k in b)


def test_init_names_what_does_not_match(tmp_path: Path, capsys) -> None:
    base = ["train", "--scenario", "static", "--preset", "ci", "--no-progress", "--set", "total_env_steps=200"]
    assert main([*base, "--method", "ca", "--out", str(tmp_path / "ca")]) == 0
    capsys.readouterr()
    assert main([*base, "--method", "ddqn", "--out", str(tmp_path / "x"), "--init", str(tmp_path / "ca")]) == 2
    assert (
        f"--init {tmp_path / 'ca'}: that policy folder was made for method 'ca', not 'ddqn'" in capsys.readouterr().err
    )
    wider = ["--set", "hidden_sizes=16,16", "--init", str(tmp_path / "ca")]
    assert main([*base, "--method", "ca", "--out", str(tmp_path / "y"), *wider]) == 2
    assert "hidden_sizes: stored [32, 32], this run [16, 16]" in capsys.readouterr().err


def test_expert_weights_reach_the_trainer_the_checkpoints_and_the_record(tmp_path: Path, capsys) -> None:
    from icsrl_mav.agents.experts import EXPERTS

    base = ["train", "--method", "ca", "--scenario", "static", "--preset", "ci", "--no-progress"]
    changed = ["--expert-weights", "eva.c_dest=300", "--expert-weights", "eva.c_out=-300"]
    assert main([*base, "--out", str(tmp_path / "a"), "--set", "total_env_steps=200", *changed]) == 0
    stored = {
        name: json.loads((tmp_path / "a" / name / "checkpoint.json").read_text())["extra"]["reward_weights"]
        for name in ("nav", "main", "eva")
    }
    assert stored["eva"] == {**dataclasses.asdict(EXPERTS["eva"].weights), "c_dest": 300.0, "c_out": -300.0}
    assert stored["nav"] == dataclasses.asdict(EXPERTS["nav"].weights)  # the others keep their profiles
    assert stored["main"] == dataclasses.asdict(EXPERTS["main"].weights)
    record = json.loads((tmp_path / "a" / "training_record.json").read_text())
    assert record["expert_weights"] == {"eva": {"c_dest": 300.0, "c_out": -300.0}}

    # A polishing run must give the experts the weights they were trained on: without them it is refused,
    # named, before any work; with them it runs, and its chain of stages records them.
    polish = [*base, "--set", "total_env_steps=200", "--init", str(tmp_path / "a")]
    capsys.readouterr()
    assert main([*polish, "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "its eva expert was trained with c_dest=300.0, this run gives c_dest=100.0" in err
    assert not (tmp_path / "b").exists()
    # The same for a folder holding one policy per layout (as policies/ics/ does): resolved as the warm
    # start resolves it.
    shutil.copytree(tmp_path / "a", tmp_path / "layouts" / "static")
    layouts = [*base, "--set", "total_env_steps=200", "--init", str(tmp_path / "layouts")]
    assert main([*layouts, "--out", str(tmp_path / "b")]) == 2
    assert "its eva expert was trained with c_dest=300.0" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
    assert main([*polish, "--out", str(tmp_path / "c"), *changed]) == 0
    stages = json.loads((tmp_path / "c" / "training_record.json").read_text())["stages"]
    assert [st["expert_weights"] for st in stages] == [{"eva": {"c_dest": 300.0, "c_out": -300.0}}] * 2


def test_the_trainer_rewards_each_expert_with_its_own_weights() -> None:
    """The reward column of an expert whose weights were changed is the changed weights' total of the
    same step's terms; the other columns are their profiles' (the same worlds, the same actions)."""
    import numpy as np

    from icsrl_mav.agents.config import get_preset
    from icsrl_mav.agents.ensemble_train import EnsembleTrainer
    from icsrl_mav.agents.experts import EXPERTS, with_weights

    config = get_preset("ci").replace(seed=5, num_envs=8)
    eva = with_weights("eva", {"c_enemy": -7.0, "c_dest": 300.0})
    profiles = [EXPERTS["nav"], EXPERTS["main"], eva]
    changed = EnsembleTrainer(config, "static", profiles, intent=False, method="ca")
    plain = EnsembleTrainer(config, "static", ["nav", "main", "eva"], intent=False, method="ca")
    assert changed.worlds.weights == [p.weights for p in profiles]
    rng = np.random.default_rng(0)
    diffs = []
    for _ in range(400):
        actions = rng.integers(0, len(plain.worlds.grid), size=config.num_envs)
        a, b = changed.worlds.step(actions), plain.worlds.step(actions)
        np.testing.assert_array_equal(a.rewards[:, :2], b.rewards[:, :2])
        np.testing.assert_array_equal(a.total, b.total)  # the logged total reward is the balanced one
        # eva's column differs by (-7 - -5) per exposed step and (300 - 100) on reaching the target.
        diffs.append((a.rewards[:, 2] - b.rewards[:, 2]) / config.reward_scale)
        changed.worlds.restart(a), plain.worlds.restart(b)
    diffs = np.round(np.concatenate(diffs), 3)
    assert set(np.unique(diffs)) <= {0.0, -2.0, 200.0, 198.0}
    assert (diffs == -2.0).any()  # random flight meets a hostile: the changed penalty was paid


def _main_weight_changed(weights: dict[str, float]):
    """A ``ci`` config and two ``ca`` trainers on ``static`` (seed 3, 8 worlds): one whose ``main``
    expert has ``weights`` changed, one with the stock profiles."""
    from icsrl_mav.agents.config import get_preset
    from icsrl_mav.agents.ensemble_train import EnsembleTrainer
    from icsrl_mav.agents.experts import EXPERTS, with_weights

    config = get_preset("ci").replace(seed=3, num_envs=8)
    profiles = [EXPERTS["nav"], with_weights("main", weights), EXPERTS["eva"]]
    changed = EnsembleTrainer(config, "static", profiles, intent=False, method="ca")
    plain = EnsembleTrainer(config, "static", ["nav", "main", "eva"], intent=False, method="ca")
    return config, changed, plain


def test_a_time_cost_is_paid_on_every_step_by_the_expert_given_it() -> None:
    """``c_time`` (ours; 0 in the paper's reward): main's column lower by exactly the cost on every step,
    ending steps included; the other columns and the logged total unchanged."""
    import numpy as np

    config, changed, plain = _main_weight_changed({"c_time": -0.5})
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(300):
        actions = rng.integers(0, len(plain.worlds.grid), size=config.num_envs)
        a, b = changed.worlds.step(actions), plain.worlds.step(actions)
        np.testing.assert_array_equal(a.rewards[:, [0, 2]], b.rewards[:, [0, 2]])
        np.testing.assert_array_equal(a.total, b.total)
        np.testing.assert_allclose((a.rewards[:, 1] - b.rewards[:, 1]) / config.reward_scale, -0.5, atol=1e-5)
        ended += int(a.ended.sum())
        changed.worlds.restart(a), plain.worlds.restart(b)
    assert ended > 0  # the ending steps were among them


def test_an_exposure_event_cost_is_paid_on_the_steps_that_aec_counts() -> None:
    """``c_event`` (ours; 0 in the paper's reward): main's column lower by exactly the cost on the
    steps where the world's exposure-event count rises (an event starts), and only there; the other
    columns and the logged total unchanged."""
    import numpy as np

    config, changed, plain = _main_weight_changed({"c_event": -20.0})
    rng = np.random.default_rng(1)
    events = 0
    for _ in range(300):
        actions = rng.integers(0, len(plain.worlds.grid), size=config.num_envs)
        before = changed.worlds.world.exposure_events.copy()
        a, b = changed.worlds.step(actions), plain.worlds.step(actions)
        started = changed.worlds.world.exposure_events - before
        np.testing.assert_array_equal(a.rewards[:, [0, 2]], b.rewards[:, [0, 2]])
        np.testing.assert_array_equal(a.total, b.total)
        diff = (a.rewards[:, 1] - b.rewards[:, 1]) / config.reward_scale
        np.testing.assert_allclose(diff, -20.0 * started, atol=1e-5)
        events += int(started.sum())
        changed.worlds.restart(a), plain.worlds.restart(b)
    assert events > 0  # random flight enters detection: the cost was paid
