"""Metric definitions: Wilson interval, summaries, and the evaluate CLI's JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from icsrl_mav.cli import main
from icsrl_mav.metrics import summarize, wilson_interval
from icsrl_mav.world import OUT_OF_AREA, SHOT_DOWN, SUCCESS, TIMEOUT, EpisodeStats


def test_wilson_interval_matches_hand_computation() -> None:
    lo, hi = wilson_interval(88, 100)  # p = 0.88, z = 1.96: centre 0.8659, half-width 0.0641
    assert lo == pytest.approx(0.8019, abs=2e-4)
    assert hi == pytest.approx(0.9300, abs=2e-4)
    assert wilson_interval(0, 50)[0] == 0.0
    assert wilson_interval(50, 50)[1] == pytest.approx(1.0)


def test_summary_counts_success_failures_and_means() -> None:
    stats = EpisodeStats(
        outcome=np.array([SUCCESS, SHOT_DOWN, SUCCESS, OUT_OF_AREA, TIMEOUT], dtype=np.int8),
        time_s=np.array([200.0, 100.0, 300.0, 50.0, 600.0]),
        exposure_events=np.array([0, 2, 1, 0, 3]),
        exposure_time_s=np.array([0.0, 30.0, 10.0, 0.0, 40.0]),
        attack_time_s=np.zeros(5),
        path_length_m=np.array([5_000.0, 2_500.0, 7_500.0, 1_250.0, 15_000.0]),
    )
    s = summarize(stats)
    assert s["success_rate"] == pytest.approx(0.4)
    assert s["aec"] == pytest.approx(6 / 5)
    assert s["exposure_time_s_mean"] == pytest.approx(16.0)
    assert s["time_to_target_s_mean"] == pytest.approx(250.0)
    assert s["path_length_m_mean"] == pytest.approx(6_250.0)
    assert s["failures"] == {"out_of_area": 1, "shot_down": 1, "timeout": 1}


def test_evaluate_cli_writes_the_documented_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.json"
    assert main(["evaluate", "--method", "straight", "--episodes", "30", "--seed", "4", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in [
        "method", "scenario", "episodes", "seed", "success_rate", "success_rate_ci95", "aec",
        "exposure_time_s_mean", "time_to_target_s_mean", "path_length_m_mean", "failures",
    ]:  # fmt: skip
        assert key in data, key
    assert data["episodes"] == 30 and data["seed"] == 4 and len(data["success_rate_ci95"]) == 2
    assert "success rate" in capsys.readouterr().out
    main(["evaluate", "--method", "straight", "--episodes", "30", "--seed", "4", "--json", str(tmp_path / "b.json")])
    assert json.loads((tmp_path / "b.json").read_text())["success_rate"] == data["success_rate"]


def test_evaluate_cli_rejects_a_bad_episode_count(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--episodes", "0"]) == 2
    assert "episodes must be >= 1, got 0" in capsys.readouterr().err


def test_evaluate_cli_rejects_a_negative_seed_and_an_unwritable_json_before_running(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["evaluate", "--seed", "-1"]) == 2
    assert "seed must lie in [0, 2**63), got -1" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["evaluate", "--episodes", "1", "--json", str(blocker / "out.json")]) == 2
    err = capsys.readouterr()
    assert "--json" in err.err and "cannot write" in err.err
    assert "success rate" not in err.out  # rejected before the evaluation ran


def test_plot_episode_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "ep.png"
    assert main(["plot-episode", "--seed", "0", "--episode", "2", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_chosen_batch_reruns_exactly_as_in_the_full_evaluation() -> None:
    from icsrl_mav.baselines.simple import StraightLinePolicy
    from icsrl_mav.evaluate import run_episodes
    from icsrl_mav.scenario import get_scenario

    config = get_scenario("dynamic")
    full = run_episodes(StraightLinePolicy, config, 250, seed=3)
    part = run_episodes(StraightLinePolicy, config, 250, seed=3, batches={2}, record=5)
    np.testing.assert_array_equal(part.stats.outcome, full.stats.outcome[200:250])
    np.testing.assert_array_equal(part.stats.path_length_m, full.stats.path_length_m[200:250])
    assert len(part.trajectories) == 5
    assert part.trajectories[3].outcome == full.stats.outcome[203]


def test_evaluate_cli_refuses_a_policy_folder_for_a_baseline(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["evaluate", "--method", "pso", "--policy", str(tmp_path), "--episodes", "1"]) == 2
    assert "pso is not a learned method" in capsys.readouterr().err
