"""One policy across scenarios: the shared observation layout, :class:`MixedVectorEnv`,
:class:`MixedWorld` / :class:`MixedStage`, and ``ddqn`` and ``ics`` trained with ``--scenario all``
that ``resolve_policy`` then picks for static, dynamic and contested (while a per-scenario folder
is still refused where its layout does not fit)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from icsrl_mav.cli import main
from icsrl_mav.env import InfiltrationVectorEnv, MixedVectorEnv
from icsrl_mav.errors import CheckpointError, ConfigError
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import ScenarioMix, get_scenario, get_training_scenario

STATIC, CONTESTED = get_scenario("static"), get_scenario("contested")


def test_shared_layout_scales_by_the_largest_sensor_range_and_names_a_real_difference() -> None:
    shared = ObservationLayout.shared([STATIC, CONTESTED])
    assert shared.sensor_range_m == STATIC.sensor_range_m == 2000.0
    assert shared == ObservationLayout.for_scenario(STATIC)  # static's own: its range is the largest
    assert ObservationLayout.for_scenario(CONTESTED).sensor_range_m == 1500.0
    assert dataclasses.replace(shared, sensor_range_m=1500.0) == ObservationLayout.for_scenario(CONTESTED)
    with pytest.raises(ConfigError, match="differ in n_hostiles"):
        ObservationLayout.shared([STATIC, CONTESTED.replace(n_hostiles=4)])


def test_mix_by_name_and_its_digest() -> None:
    mix = get_training_scenario("all")
    assert isinstance(mix, ScenarioMix) and mix.member_names == ["static", "dynamic", "contested"]
    assert mix.digest() != STATIC.digest() and mix.digest() == get_training_scenario("all").digest()
    with pytest.raises(ConfigError, match="unknown scenario 'nowhere'"):
        get_training_scenario("nowhere")


def test_mixed_env_is_its_members_side_by_side() -> None:
    """Rows of each member equal that member's own vector env (same seed it was given, same layout,
    same actions) step by step, through autoresets; episodes say which member they came from."""
    mix = ScenarioMix("pair", (STATIC, CONTESTED))
    mixed = MixedVectorEnv(5, mix)
    assert mixed.scenario_index.tolist() == [0, 0, 0, 1, 1]
    obs, _ = mixed.reset(seed=7)
    seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(7).spawn(2)]
    alone = [InfiltrationVectorEnv(n, c, layout=mixed.layout) for n, c in ((3, STATIC), (2, CONTESTED))]
    alone_obs = np.concatenate([e.reset(seed=s)[0] for e, s in zip(alone, seeds, strict=True)])
    np.testing.assert_array_equal(obs, alone_obs)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(700):  # past the 600 s time limit: every row ends at least once
        actions = rng.integers(0, 15, size=5)
        obs, rew, term, trunc, infos = mixed.step(actions)
        parts = [alone[0].step(actions[:3]), alone[1].step(actions[3:])]
        np.testing.assert_array_equal(obs, np.concatenate([p[0] for p in parts]))
        np.testing.assert_array_equal(rew, np.concatenate([p[1] for p in parts]))
        np.testing.assert_array_equal(term | trunc, np.concatenate([p[2] | p[3] for p in parts]))
        if "_episode" in infos:
            rows = np.flatnonzero(infos["_episode"])
            ended += rows.size
            assert infos["episode"]["scenario"][rows].tolist() == [int(r >= 3) for r in rows]
            for r in rows:
                part, i = (parts[0], r) if r < 3 else (parts[1], r - 3)
                np.testing.assert_array_equal(infos["final_obs"][r], part[4]["final_obs"][i])
                assert infos["episode"]["outcome"][r] == part[4]["episode"]["outcome"][i]
    assert ended >= 5


def test_contested_rows_are_scaled_by_the_shared_range() -> None:
    """A contested hostile in view reads as position / 2000 m in the shared layout (its own: / 1500 m)."""
    env = InfiltrationVectorEnv(64, CONTESTED, layout=ObservationLayout.shared([STATIC, CONTESTED]))
    env.reset(seed=1)
    for _ in range(400):
        x = env.world.decision_input()
        if x.hostile_valid.any():
            break
        env.step(np.full(64, 7))
    w = int(np.flatnonzero(x.hostile_valid.any(axis=1))[0])
    ranges = np.hypot(*(x.hostile_pos_m[w] - x.pos_m[w]).T)[x.hostile_valid[w]]
    nearest = env.layout.hostile_block(env.world.observe())[w, 0]
    own = ObservationLayout.for_scenario(CONTESTED).hostile_block(ObservationLayout.for_scenario(CONTESTED).encode(x))
    assert nearest[5] == pytest.approx(ranges.min() / 2000.0, rel=1e-6)
    assert own[w, 0, 5] == pytest.approx(ranges.min() / 1500.0, rel=1e-6)


def _train(out: Path, scenario: str, *extra: str) -> None:
    args = ["train", "--method", "ddqn", "--scenario", scenario, "--out", str(out), "--preset", "ci", "--no-progress"]
    assert (
        main([*args, "--set", "total_env_steps=600", "--set", "eval_interval=300", "--set", "eval_episodes=2", *extra])
        == 0
    )


def test_ddqn_trained_across_scenarios_serves_each_and_warm_starts(tmp_path: Path, capsys) -> None:
    from icsrl_mav.agents.ensemble import load_ensemble, resolve_policy

    _train(tmp_path / "all", "all")
    record = json.loads((tmp_path / "all" / "training_record.json").read_text())
    assert record["scenario"] == "all" and record["scenarios"] == ["static", "dynamic", "contested"]
    log = [json.loads(line) for line in (tmp_path / "all" / "train_log.jsonl").read_text().splitlines()]
    last = log[-1]
    per = [last[f"eval_sr_{s}"] for s in ("static", "dynamic", "contested")]
    assert last["eval_sr"] == pytest.approx(np.mean(per))  # the monitor's mean over the members
    for name in ("static", "dynamic", "contested"):
        config = get_scenario(name)
        assert resolve_policy(tmp_path / "all", config) == tmp_path / "all"
        (expert,) = load_ensemble(tmp_path / "all", config).experts
        assert expert.layout.sensor_range_m == 2000.0 and expert.layout.n_hostiles == config.n_hostiles
    from icsrl_mav.agents.policy import DQNPolicy

    assert DQNPolicy.from_checkpoint(tmp_path / "all", CONTESTED).layout.sensor_range_m == 2000.0
    capsys.readouterr()
    summary = tmp_path / "contested.json"
    evaluate = ["evaluate", "--method", "ddqn", "--policy", str(tmp_path / "all"), "--scenario", "contested"]
    assert main([*evaluate, "--episodes", "2", "--no-progress", "--json", str(summary)]) == 0
    assert json.loads(summary.read_text())["episodes"] == 2

    # --init from it into another run across scenarios: the stored network, bit for bit.
    _train(tmp_path / "again", "all", "--init", str(tmp_path / "all"), "--set", "learning_starts=100000")
    from safetensors.numpy import load_file

    before, after = (load_file(next((tmp_path / d).glob("*.safetensors"))) for d in ("all", "again"))
    assert all(np.array_equal(before[k], after[k]) for k in before)
    # A policy of static's layout alone does not serve contested, so it cannot start a run across all.
    _train(tmp_path / "static", "static")
    with pytest.raises(CheckpointError, match="no policy for scenario 'contested'"):
        resolve_policy(tmp_path / "static", CONTESTED)
    with pytest.raises(CheckpointError, match="sensor_range_m"):  # each differing field named
        DQNPolicy.from_checkpoint(tmp_path / "static", CONTESTED)
    capsys.readouterr()
    args = ["train", "--method", "ddqn", "--scenario", "all", "--out", str(tmp_path / "bad"), "--preset", "ci"]
    assert main([*args, "--init", str(tmp_path / "static"), "--no-progress"]) == 2
    assert "no policy for scenario 'contested'" in capsys.readouterr().err


def test_mixed_world_and_stage_are_their_members_side_by_side() -> None:
    """MixedWorld rows equal each member's own World (given the seeds it spawns), through resets;
    MixedStage gives each member's rows what that member's own intent stage gives."""
    from icsrl_mav.agents.ensemble import load_intent_stage_factory
    from icsrl_mav.world import World
    from icsrl_mav.world.mixed import MixedStage, MixedWorld

    mix = ScenarioMix("pair", (STATIC, CONTESTED))
    mixed = MixedWorld(mix, 5, seed=np.random.SeedSequence(11))
    alone = [
        World(c, n, seed=s) for c, n, s in zip(mix.members, (3, 2), np.random.SeedSequence(11).spawn(2), strict=True)
    ]
    factories = [load_intent_stage_factory(c) for c in mix.members]
    stage = MixedStage(mixed.split, factories)
    stages = [f(n) for f, n in zip(factories, (3, 2), strict=True)]
    rng = np.random.default_rng(1)
    grid = np.array([[0.0, 0.0], [1.0, 0.1], [-1.0, -0.1]])
    for _ in range(250):
        x = mixed.decision_input()
        parts = [w.decision_input() for w in alone]
        np.testing.assert_array_equal(x.pos_m, np.concatenate([p.pos_m for p in parts]))
        np.testing.assert_array_equal(x.hostile_valid, np.concatenate([p.hostile_valid for p in parts]))
        aug = stage(x)
        own = [st(p) for st, p in zip(stages, parts, strict=True)]
        np.testing.assert_array_equal(aug.predicted_m, np.concatenate([o.predicted_m for o in own]))
        cmd = grid[rng.integers(0, 3, size=5)]
        terms = mixed.step(cmd)
        each = [alone[0].step(cmd[:3]), alone[1].step(cmd[3:])]
        np.testing.assert_array_equal(terms.threat, np.concatenate([t.threat for t in each]))
        np.testing.assert_array_equal(mixed.outcome, np.concatenate([w.outcome for w in alone]))
        done = mixed.outcome != 0
        if done.any():
            rows = np.flatnonzero(done)
            first = mixed.decision_input(rows)
            mixed.reset(done)
            stage.reset(done)
            for w, st, sl in zip(alone, stages, mixed.split.slices(), strict=True):
                w.reset(done[sl])
                st.reset(done[sl])
            assert first.n == rows.size


def test_ensemble_trained_across_scenarios_serves_each(tmp_path: Path, capsys) -> None:
    from icsrl_mav.agents.ensemble import load_ensemble

    out = tmp_path / "ics_all"
    args = ["train", "--method", "ics", "--scenario", "all", "--out", str(out), "--preset", "ci", "--no-progress"]
    assert main([*args, "--set", "total_env_steps=600", "--set", "eval_interval=300", "--set", "eval_episodes=2"]) == 0
    manifest = json.loads((out / "ensemble.json").read_text())
    assert manifest["scenarios"] == ["static", "dynamic", "contested"]
    last = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()][-1]
    per = [last[f"eval_sr_{s}"] for s in ("static", "dynamic", "contested")]
    assert last["eval_sr"] == pytest.approx(np.mean(per))
    for name in ("static", "contested"):
        policy = load_ensemble(out, get_scenario(name))
        assert [e.layout.sensor_range_m for e in policy.experts] == [2000.0] * 3
        assert [bool(e.layout.intent_leads) for e in policy.experts] == [False, True, False]
