"""The scenario is not trivial: flying straight at the target wins 15-50% of 1000 episodes."""

from __future__ import annotations

import pytest

from icsrl_mav.baselines.simple import RandomPolicy, StraightLinePolicy
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.scenario import get_scenario


@pytest.mark.parametrize("scenario", ["static", "dynamic"])
def test_straight_line_success_lies_in_the_calibration_band(scenario: str) -> None:
    result = run_episodes(StraightLinePolicy, get_scenario(scenario), 1000, seed=2024)
    sr = result.summary()["success_rate"]
    assert 0.15 <= sr <= 0.50, f"straight-line SR {sr:.3f} outside [0.15, 0.50] on {scenario}"


def test_random_policy_is_worse_than_straight() -> None:
    config = get_scenario("static")
    straight = run_episodes(StraightLinePolicy, config, 300, seed=7).summary()["success_rate"]
    random = run_episodes(RandomPolicy, config, 300, seed=7).summary()["success_rate"]
    assert random < straight
