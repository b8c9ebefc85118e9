"""The referee scores an outside trajectory exactly as the world scores the same states (no sockets)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from icsrl_mav.errors import InputError
from icsrl_mav.referee import EventKind, FriendlyFix, Referee, ScenarioEvent, Severity
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import OUTCOMES, World

CONFIG = get_scenario("static")
SEED = 7
SPEED_M_S = 25.0
ARMED_AT_S = 1234.5
"""Vehicle time at which the episode clock starts (any value: the referee counts from its first fix)."""
HOSTILE_OFFSET_M = (600.0, 1_400.0)
"""Hostile 0 starts this far north/east of the friendly: the straight pass north goes through its
1.5 km detection radius and, flying 10 m/s faster, out of it again."""
MAX_STEPS = 700


def place_hostiles(world: World) -> None:
    """Hostile 0 beside the friendly's path heading south; the others in a column 6 km east of it."""
    start = world.pos[0]
    pos = np.zeros((1, world.k, 2))
    heading = np.full((1, world.k), math.pi)
    pos[0, 0] = start + HOSTILE_OFFSET_M
    for j in range(1, world.k):
        pos[0, j] = (2_000.0 * j, min(start[1] + 6_000.0, CONFIG.area_m - 200.0))
    world.set_hostiles(pos, heading)


def straight_north(step: int) -> tuple[float, float]:
    """The friendly's position (local north_m, east_m from home) after ``step`` decision steps."""
    return SPEED_M_S * CONFIG.dt_s * step, 0.0


def fly_reference() -> tuple[World, list[bool]]:
    """The same states stepped into a World directly; exposed flag per step (index 0 = before step 1)."""
    world = World(CONFIG, n=1, seed=SEED)
    place_hostiles(world)
    origin = world.pos[0].copy()
    exposed = [False]
    for step in range(1, MAX_STEPS):
        before = world.episode_stats()
        pos = np.array([straight_north(step)]) + origin
        world.step_external(pos, np.array([SPEED_M_S]), np.array([0.0]), CONFIG.dt_s)
        exposed.append(bool(world.episode_stats().exposure_time_s[0] > before.exposure_time_s[0]))
        if world.done[0]:
            return world, exposed
    raise AssertionError(f"reference episode still running after {MAX_STEPS} steps")


def changes(exposed: list[bool], to: bool) -> list[int]:
    return [k for k in range(1, len(exposed)) if exposed[k] == to and exposed[k - 1] != to]


def of_kind(events: list[ScenarioEvent], kind: EventKind) -> list[ScenarioEvent]:
    return [e for e in events if e.kind == kind]


def test_a_straight_pass_through_a_detection_radius_scores_exactly_as_the_world() -> None:
    reference, exposed = fly_reference()
    expect_exposed, expect_cleared = changes(exposed, True), changes(exposed, False)
    assert expect_exposed and expect_cleared, f"the pass should be exposed and then cleared: {exposed}"

    referee = Referee(CONFIG, SEED)
    place_hostiles(referee.world)
    assert referee.report(FriendlyFix(ARMED_AT_S, 0.0, 0.0, SPEED_M_S, 0.0)) == [], "the first fix only starts"
    events: list[ScenarioEvent] = []
    for step in range(1, len(exposed)):
        t_s = ARMED_AT_S + step * CONFIG.dt_s
        # A fix between two boundaries is not sampled: were it, the world would be out of the area.
        assert referee.report(FriendlyFix(t_s - 0.5, -99_999.0, 0.0, SPEED_M_S, 0.0)) == []
        events += referee.report(FriendlyFix(t_s, *straight_north(step), SPEED_M_S, 0.0))

    assert [e.step for e in of_kind(events, EventKind.EXPOSED)] == expect_exposed
    assert [e.step for e in of_kind(events, EventKind.CLEARED)] == expect_cleared
    assert {e.severity for e in of_kind(events, EventKind.EXPOSED)} == {Severity.WARNING}
    assert {e.severity for e in of_kind(events, EventKind.CLEARED)} == {Severity.INFO}
    final = events[-1]
    outcome = OUTCOMES[int(reference.outcome[0])]
    assert referee.outcome == outcome, f"referee says {referee.outcome}, the world {outcome}"
    assert final.kind == (EventKind.SUCCESS if outcome == "success" else EventKind.FAILED), final
    assert final.step == len(exposed) - 1 and outcome in final.text, final
    ours, theirs = referee.stats(), reference.episode_stats()
    for field in ("outcome", "time_s", "exposure_events", "exposure_time_s", "attack_time_s", "path_length_m"):
        assert np.array_equal(getattr(ours, field), getattr(theirs, field)), f"{field}: {getattr(ours, field)}"
    assert len(of_kind(events, EventKind.EXPOSED)) == int(theirs.exposure_events[0])
    assert np.array_equal(referee.world.h_pos, reference.h_pos), "hostiles flew differently"


def test_the_clock_stands_still_while_paused() -> None:
    referee = Referee(CONFIG, SEED)
    referee.report(FriendlyFix(10.0, 0.0, 0.0, SPEED_M_S, 0.0))
    referee.report(FriendlyFix(12.0, 50.0, 0.0, SPEED_M_S, 0.0))
    assert referee.steps == 2
    referee.pause()
    referee.report(FriendlyFix(100.0, 50.0, 0.0, SPEED_M_S, 0.0))  # resumes: 88 s on the ground do not count
    referee.report(FriendlyFix(100.5, 60.0, 0.0, SPEED_M_S, 0.0))
    assert referee.steps == 2, f"stepped {referee.steps} times after 2.5 s of armed time"
    referee.report(FriendlyFix(101.0, 70.0, 0.0, SPEED_M_S, 0.0))
    assert (referee.steps, referee.episode_time_s) == (3, 3.0 * CONFIG.dt_s)


def test_a_fix_after_a_gap_steps_the_world_once_per_boundary_crossed() -> None:
    referee = Referee(CONFIG, SEED)
    referee.report(FriendlyFix(0.0, 0.0, 0.0, SPEED_M_S, 0.0))
    referee.report(FriendlyFix(3.2 * CONFIG.dt_s, 80.0, 0.0, SPEED_M_S, 0.0))
    assert referee.steps == 3


@pytest.mark.parametrize(
    ("fix", "says"),
    [
        (FriendlyFix(1.0, math.nan, 0.0, SPEED_M_S, 0.0), "north_m=nan"),
        (FriendlyFix(1.0, 0.0, 0.0, math.inf, 0.0), "speed_m_s=inf"),
        (FriendlyFix(1.0, 0.0, 0.0, -1.0, 0.0), "negative ground speed"),
        (FriendlyFix(0.5, 0.0, 0.0, SPEED_M_S, 0.0), "older than the last"),
    ],
)
def test_a_bad_fix_is_rejected_and_changes_nothing(fix: FriendlyFix, says: str) -> None:
    referee = Referee(CONFIG, SEED)
    referee.report(FriendlyFix(0.0, 0.0, 0.0, SPEED_M_S, 0.0))
    referee.report(FriendlyFix(0.9, 20.0, 0.0, SPEED_M_S, 0.0))
    with pytest.raises(InputError, match=says):
        referee.report(fix)
    referee.report(FriendlyFix(1.0, 25.0, 0.0, SPEED_M_S, 0.0))
    assert referee.steps == 1, "the rejected fix moved the clock or the world"


def test_the_world_is_frozen_once_the_episode_has_an_outcome() -> None:
    referee = Referee(CONFIG, SEED)
    outside_n_m = -referee.origin_ne_m[0] - 100.0  # south of the area's edge
    referee.report(FriendlyFix(0.0, outside_n_m, 0.0, SPEED_M_S, math.pi))
    events = referee.report(FriendlyFix(1.0, outside_n_m, 0.0, SPEED_M_S, math.pi))
    assert [(e.kind, e.step) for e in events] == [(EventKind.FAILED, 1)] and "out_of_area" in events[0].text
    assert events[0].severity == Severity.CRITICAL and referee.outcome == "out_of_area"
    hostiles = referee.world.h_pos
    assert referee.report(FriendlyFix(30.0, 0.0, 0.0, SPEED_M_S, 0.0)) == []
    assert (referee.steps, referee.episode_time_s) == (1, CONFIG.dt_s), "stepped after the outcome"
    assert np.array_equal(referee.world.h_pos, hostiles), "hostiles moved after the outcome"


def test_reaching_the_target_is_a_success_event() -> None:
    referee = Referee(CONFIG, SEED)
    tn, te = referee.target_ne_m
    assert math.hypot(tn, te) > CONFIG.success_radius_m, "the target should not start within reach"
    referee.report(FriendlyFix(0.0, tn, te, SPEED_M_S, 0.0))
    events = referee.report(FriendlyFix(1.0, tn, te, SPEED_M_S, 0.0))
    assert [(e.kind, e.severity) for e in events] == [(EventKind.SUCCESS, Severity.NOTICE)], events
    assert referee.outcome == "success" and not referee.running


def test_visible_hostiles_are_the_worlds_measurements_from_home() -> None:
    referee = Referee(CONFIG, SEED)
    place_hostiles(referee.world)
    referee.report(FriendlyFix(0.0, 0.0, 0.0, SPEED_M_S, 0.0))
    referee.report(FriendlyFix(1.0, *straight_north(1), SPEED_M_S, 0.0))
    w = referee.world
    reports = referee.visible_hostiles()
    assert [r.index for r in reports] == np.flatnonzero(w.visible[0]).tolist() == [0]
    r = reports[0]
    expect = np.concatenate([w.meas_pos[0, 0] - referee.origin_ne_m, w.meas_vel[0, 0]])
    assert np.allclose((r.north_m, r.east_m, r.vn_m_s, r.ve_m_s), expect, rtol=0, atol=1e-9)
    true = w.h_pos[0, 0] - referee.origin_ne_m
    assert math.hypot(r.north_m - true[0], r.east_m - true[1]) > 0.0, "no sensor noise"


def test_fix_from_velocity_takes_the_course_over_ground_and_the_yaw_while_hovering() -> None:
    moving = FriendlyFix.from_velocity(0.0, 1.0, 2.0, vn_m_s=0.0, ve_m_s=10.0, yaw_rad=0.3)
    assert (moving.speed_m_s, moving.course_rad) == (10.0, pytest.approx(math.pi / 2))
    hovering = FriendlyFix.from_velocity(0.0, 1.0, 2.0, vn_m_s=0.01, ve_m_s=-0.02, yaw_rad=0.3)
    assert hovering.course_rad == 0.3


def test_severities_are_mavlinks_without_importing_pymavlink() -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    for severity in Severity:
        assert getattr(mav, f"MAV_SEVERITY_{severity.name}") == severity.value, severity
    referee_source = Path(__file__).parents[1] / "icsrl_mav" / "referee.py"
    imported = set()
    for node in ast.walk(ast.parse(referee_source.read_text())):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
    allowed = {"__future__", "math", "dataclasses", "enum", "numpy"}
    assert {m for m in imported if not m.startswith("icsrl_mav.")} <= allowed, imported
    assert {m for m in imported if m.startswith("icsrl_mav.")} <= {
        "icsrl_mav.errors",
        "icsrl_mav.scenario",
        "icsrl_mav.world",
    }, imported
