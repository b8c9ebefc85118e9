"""Scoring: exposure and attack accounting, episode outcomes, and the reward terms.

Definitions (``docs/scenario.md``, the metrics of ``docs/architecture.md``):

- *exposed*: inside some hostile's ``detect_radius_m``; an *exposure event* starts on a step
  that is exposed after one that was not (AEC counts these).
- *under attack*: inside some hostile's ``attack_radius_m``; time under attack accumulates over
  the episode, and beyond ``t_safe_s`` the friendly is shot down.
- outcomes, first match wins on a step: out of the area, shot down, success (inside
  ``success_radius_m`` of the target), timeout (``max_steps``). Failures take precedence over
  success on the same step (conservative). An ended episode keeps its outcome until reset.

The reward is returned raw, as :class:`RewardTerms`, and combined by :class:`RewardWeights`, so
each expert can weight the same terms differently (the paper's R_nav, R_threat, R_const).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from icsrl_mav.scenario import ScenarioConfig

# Episode outcome codes (``World.outcome``); index into OUTCOMES for names.
RUNNING, SUCCESS, SHOT_DOWN, OUT_OF_AREA, TIMEOUT = range(5)
OUTCOMES = ("running", "success", "shot_down", "out_of_area", "timeout")


@dataclass(frozen=True)
class RewardTerms:
    """Raw per-step reward ingredients, each shaped ``(N,)``.

    ``progress_m`` is ``d_{t-1} - d_t`` (metres closer to the target; after a target
    relocation ``d_{t-1}`` is measured to the new target, so a jump is not rewarded).
    The others are 0/1 indicators: ``goal`` (entered the target radius), ``threat`` (inside
    some hostile's detection radius), ``event`` (an exposure event starts: exposed on this step
    and not on the one before, what AEC counts), ``out`` (left the area), ``fail`` (time under
    attack exceeded T_safe).
    """

    progress_m: np.ndarray
    goal: np.ndarray
    threat: np.ndarray
    event: np.ndarray
    out: np.ndarray
    fail: np.ndarray

    @classmethod
    def concat(cls, parts: Sequence[RewardTerms]) -> RewardTerms:
        """The rows of ``parts`` one after another (worlds stepped side by side)."""
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(cls)})


@dataclass(frozen=True)
class RewardWeights:
    """The paper's reward constants; one instance per expert.

    R_nav = lambda_dis * (d_{t-1} - d_t) + I_goal * c_dest,
    R_threat = c_enemy * I[inside any detection radius] (+ c_event * I[an exposure event starts], ours),
    R_const = I_out * c_out + I_fail * c_fail,
    R_total = R_nav + R_threat + R_const (+ c_time on every step, ours; 0 in the paper's reward).
    """

    lambda_dis: float = 0.01
    """Reward per metre of progress towards the target (1/m)."""
    c_dest: float = 100.0
    """Bonus on entering the target radius."""
    c_enemy: float = -1.0
    """Penalty per step spent inside some hostile's detection radius (negative)."""
    c_out: float = -100.0
    """Penalty on leaving the area (negative)."""
    c_fail: float = -100.0
    """Penalty when time under attack exceeds T_safe (negative)."""
    c_time: float = 0.0
    """Reward on every step, a time cost when negative (ours; 0 = the paper's reward, which has no
    such term). Holding off a guarded target then costs something within the discount's horizon,
    where a penalty at the time limit itself lies beyond it (docs/training.md)."""
    c_event: float = 0.0
    """Penalty on the step an exposure event starts (ours; 0 = the paper's reward, whose exposure
    penalty is per exposed step). AEC counts events, not steps: a brief graze of a detection radius
    costs one step's ``c_enemy`` but a whole event on the metric (docs/training.md)."""

    def nav(self, terms: RewardTerms) -> np.ndarray:
        return self.lambda_dis * terms.progress_m + self.c_dest * terms.goal

    def threat(self, terms: RewardTerms) -> np.ndarray:
        threat = self.c_enemy * terms.threat
        return threat + self.c_event * terms.event if self.c_event else threat

    def const(self, terms: RewardTerms) -> np.ndarray:
        return self.c_out * terms.out + self.c_fail * terms.fail

    def total(self, terms: RewardTerms) -> np.ndarray:
        total = self.nav(terms) + self.threat(terms) + self.const(terms)
        return total + self.c_time if self.c_time else total


@dataclass(frozen=True)
class EpisodeStats:
    """Per-world episode statistics, each shaped ``(M,)`` for the M worlds asked for."""

    outcome: np.ndarray
    """Outcome code, index into ``OUTCOMES``."""
    time_s: np.ndarray
    exposure_events: np.ndarray
    exposure_time_s: np.ndarray
    attack_time_s: np.ndarray
    path_length_m: np.ndarray


def accumulate_exposure(
    config: ScenarioConfig,
    d2_min: np.ndarray,
    dt_s: float,
    prev_exposed: np.ndarray,
    attack_time_s: np.ndarray,
    exposure_time_s: np.ndarray,
    exposure_events: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of exposure accounting from the squared distance to the nearest hostile ``(N,)``.

    Adds ``dt_s`` to ``attack_time_s`` / ``exposure_time_s`` where under attack / exposed and
    counts an exposure event where exposed now but not in ``prev_exposed`` (all in place).
    Returns the new exposed mask (the caller's next ``prev_exposed``) and the mask of the events
    counted (``RewardTerms.event``).
    """
    exposed = d2_min < config.detect_radius_m**2
    attacked = d2_min < config.attack_radius_m**2
    attack_time_s += dt_s * attacked
    exposure_time_s += dt_s * exposed
    started = exposed & ~prev_exposed
    exposure_events += started
    return exposed, started


def outside_area(config: ScenarioConfig, pos_m: np.ndarray) -> np.ndarray:
    """``(N,)``: the friendly at ``pos_m`` ``(N, 2)`` is outside the square area."""
    pn, pe = pos_m[:, 0], pos_m[:, 1]
    return (pn < 0) | (pe < 0) | (pn > config.area_m) | (pe > config.area_m)


def step_outcome(
    out: np.ndarray, fail: np.ndarray, success: np.ndarray, steps: np.ndarray, max_steps: int
) -> np.ndarray:
    """The outcome this step would give, ``(M,)`` codes: failures first, then success, then timeout."""
    # np.select's choice, first condition first, without its Python-level setup (it ran every step).
    later = np.where(success, SUCCESS, np.where(steps >= max_steps, TIMEOUT, RUNNING))
    return np.where(out, OUT_OF_AREA, np.where(fail, SHOT_DOWN, later))


def settle_outcomes(
    outcome: np.ndarray, out: np.ndarray, fail: np.ndarray, success: np.ndarray, steps: np.ndarray, max_steps: int
) -> None:
    """In place: the running episodes that end this step take their :func:`step_outcome`; an
    episode that has ended keeps its outcome. Only the few ending worlds are coded."""
    ending = out | fail | success | (steps >= max_steps)
    ending &= outcome == RUNNING
    idx = np.flatnonzero(ending)
    if idx.size:
        outcome[idx] = step_outcome(out[idx], fail[idx], success[idx], steps[idx], max_steps)


def reward_terms(
    progress_m: np.ndarray,
    exposed: np.ndarray,
    started: np.ndarray,
    out: np.ndarray,
    fail: np.ndarray,
    success: np.ndarray,
) -> RewardTerms:
    """The step's :class:`RewardTerms` (``started``: the exposure events that
    :func:`accumulate_exposure` counted on this step); the goal bonus is paid only on a step without
    failure."""
    return RewardTerms(
        progress_m=progress_m,
        goal=(success & ~out & ~fail).astype(float),
        threat=exposed.astype(float),
        event=started.astype(float),
        out=out.astype(float),
        fail=fail.astype(float),
    )
