"""The three experts' reward profiles (paper Sec. "Context Analysis"), in one place.

Every profile is a :class:`~icsrl_mav.world.RewardWeights` over the same raw reward terms
(progress, goal, threat, out, fail), so one env step scores all three. The paper names the
roles and the direction of each weighting but gives no numbers; the values below are ours,
relative to the balanced default ``RewardWeights()`` (lambda_dis 0.01 /m, c_dest 100,
c_enemy -1 per exposed step, c_out -100, c_fail -100).
"""

from __future__ import annotations

from dataclasses import dataclass

from icsrl_mav.errors import ConfigError
from icsrl_mav.world import RewardWeights


@dataclass(frozen=True)
class ExpertProfile:
    """One expert: its reward weights, whether it sees intent predictions (S_aug), its role."""

    name: str
    weights: RewardWeights
    uses_intent: bool
    role: str


EXPERTS: dict[str, ExpertProfile] = {
    # Safe cruise (paper: "navigation-dominant ... ignores potential threat penalties ...
    # solely based on R_nav"). No exposure penalty; progress counts double so the shortest
    # path dominates. The terminal constraint penalties stay: leaving the area or being shot
    # down ends the episode, and an expert that may die for free learns nothing about reaching
    # the target safely past a hostile that is already on it.
    "nav": ExpertProfile(
        name="nav",
        weights=RewardWeights(lambda_dis=0.02, c_dest=100.0, c_enemy=0.0, c_out=-100.0, c_fail=-100.0),
        uses_intent=False,
        role="safe cruise: time-optimal path to the target",
    ),
    # Stealth planning (paper: "a balanced global reward", observation S_aug = [S, predicted
    # hostile states]). Exactly the default weights, i.e. the paper's R_total.
    "main": ExpertProfile(
        name="main",
        weights=RewardWeights(),
        uses_intent=True,
        role="pre-emptive stealth: skirt predicted radar coverage",
    ),
    # Breakthrough (paper: "trained with a high penalty weight on continuous exposure").
    # Five times the per-step exposure penalty (a 20 s exposure costs as much as the goal bonus)
    # and twice the failure penalty; progress at half weight so escaping beats pressing on.
    "eva": ExpertProfile(
        name="eva",
        weights=RewardWeights(lambda_dis=0.005, c_dest=100.0, c_enemy=-5.0, c_out=-100.0, c_fail=-200.0),
        uses_intent=False,
        role="hostile breakthrough: break the lock, leave detection",
    ),
}
"""The ensemble K = {nav, main, eva}, in the paper's order."""


def get_expert(name: str) -> ExpertProfile:
    try:
        return EXPERTS[name]
    except KeyError:
        raise ConfigError(f"unknown expert {name!r}; choose one of {sorted(EXPERTS)}") from None
