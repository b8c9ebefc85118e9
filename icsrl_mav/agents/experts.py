"""The three experts' reward profiles (paper Sec. "Context Analysis"), in one place.

Every profile is a :class:`~icsrl_mav.world.RewardWeights` over the same raw reward terms
(progress, goal, threat, out, fail), so one env step scores all three. The paper names the
roles and the direction of each weighting but gives no numbers; the values below are ours,
relative to the balanced default ``RewardWeights()`` (lambda_dis 0.01 /m, c_dest 100,
c_enemy -1 per exposed step, c_out -100, c_fail -100).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from icsrl_mav.errors import ConfigError
from icsrl_mav.validate import finite_float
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


WEIGHT_FIELDS = tuple(f.name for f in dataclasses.fields(RewardWeights))
"""The reward weights an expert's profile sets (``--expert-weights EXPERT.FIELD=VALUE``)."""
PENALTIES = ("c_enemy", "c_out", "c_fail", "c_time", "c_event")
"""Weights that must stay <= 0 (penalties); the others (progress, goal) must stay >= 0."""


def parse_expert_weights(pairs: Sequence[str], experts: Sequence[str] = tuple(EXPERTS)) -> dict[str, dict[str, float]]:
    """``["eva.c_dest=300", "eva.c_out=-300"]`` -> ``{"eva": {"c_dest": 300.0, "c_out": -300.0}}``.

    Each pair names one of ``experts`` and one :class:`RewardWeights` field; the value is a finite
    float of the field's sign (penalties <= 0, progress and goal >= 0). A :class:`ConfigError`
    names the pair and what was wrong with it.
    """
    out: dict[str, dict[str, float]] = {}
    for pair in pairs:
        where, sep, text = pair.partition("=")
        expert, dot, name = where.partition(".")
        if not sep or not dot:
            raise ConfigError(f"--expert-weights {pair!r}: need EXPERT.FIELD=VALUE, e.g. eva.c_dest=300")
        if expert not in experts:
            raise ConfigError(f"--expert-weights {pair!r}: no expert {expert!r}; this method has {list(experts)}")
        if name not in WEIGHT_FIELDS:
            raise ConfigError(f"--expert-weights {pair!r}: no weight {name!r}; choose one of {list(WEIGHT_FIELDS)}")
        try:
            value = finite_float(text)
        except argparse.ArgumentTypeError as e:
            raise ConfigError(f"--expert-weights {pair!r}: {e}") from None
        if (name in PENALTIES and value > 0) or (name not in PENALTIES and value < 0):
            sign = "<= 0 (a penalty)" if name in PENALTIES else ">= 0"
            raise ConfigError(f"--expert-weights {pair!r}: {name} must be {sign}")
        out.setdefault(expert, {})[name] = value
    return out


def with_weights(name: str, overrides: Mapping[str, float] | None = None) -> ExpertProfile:
    """Expert ``name``'s profile with the weight fields in ``overrides`` replaced."""
    profile = get_expert(name)
    if not overrides:
        return profile
    return dataclasses.replace(profile, weights=dataclasses.replace(profile.weights, **overrides))
