"""The scenarios are not trivial: flying straight at the target wins 15-50% of 1000 episodes; and
``contested`` is harder than ``static`` for the reactive planners (same layouts, shorter sensor)."""

from __future__ import annotations

import pytest

from icsrl_mav.baselines.game import GameTheoryPolicy
from icsrl_mav.baselines.pso import PSOPolicy
from icsrl_mav.baselines.simple import RandomPolicy, StraightLinePolicy
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.scenario import get_scenario


@pytest.mark.parametrize("scenario", ["static", "dynamic", "contested"])
def test_straight_line_success_lies_in_the_calibration_band(scenario: str) -> None:
    result = run_episodes(StraightLinePolicy, get_scenario(scenario), 1000, seed=2024)
    sr = result.summary()["success_rate"]
    assert 0.15 <= sr <= 0.50, f"straight-line SR {sr:.3f} outside [0.15, 0.50] on {scenario}"


def test_random_policy_is_worse_than_straight() -> None:
    config = get_scenario("static")
    straight = run_episodes(StraightLinePolicy, config, 300, seed=7).summary()["success_rate"]
    random = run_episodes(RandomPolicy, config, 300, seed=7).summary()["success_rate"]
    assert random < straight


@pytest.mark.slow
@pytest.mark.parametrize("planner", [PSOPolicy, GameTheoryPolicy], ids=["pso", "gt"])
def test_contested_multiplies_the_reactive_planners_exposures(planner: type) -> None:
    """Same 100 layouts; seeing a hostile only once seen multiplies the planners' exposures (their
    success rate changes less: measured in docs/results.md)."""
    static = run_episodes(planner, get_scenario("static"), 100, seed=2024).summary()
    contested = run_episodes(planner, get_scenario("contested"), 100, seed=2024).summary()
    straight = run_episodes(StraightLinePolicy, get_scenario("contested"), 100, seed=2024).summary()
    assert contested["aec"] > 5 * static["aec"], (contested["aec"], static["aec"])
    assert contested["success_rate"] >= straight["success_rate"] + 0.3  # still far better than ignoring hostiles
