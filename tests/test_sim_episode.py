"""A whole scenario episode flown over MAVLink ends as the world says it must.

The ground station flies straight at the target (read from NAMED_VALUE_FLOAT) until the vehicle
reports an outcome. The trajectory it saw (LOCAL_POSITION_NED and ATTITUDE at each decision-step
boundary of armed time) is then replayed into a fresh ``World`` with the same seed: outcome,
exposure events and the scenario STATUSTEXTs must agree with that replay, whatever the outcome.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.lockstep import LockstepClient, StepResult
from icsrl_mav.link.setpoint import velocity_target
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import OUTCOMES, World
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import lockstep_vehicle

CRUISE_M_S = 25.0
TAKEOFF_ALT_M = 50.0
CLIMB_STEPS = 12
EPISODE_LIMIT_STEPS = 700  # the scenario's time limit is 600 s of episode time
HOVER_SPEED_M_S = 0.1  # below it the vehicle reports its yaw as the course (docs/sim_vehicle.md)


@dataclass(frozen=True)
class Seen:
    """The friendly at one decision-step boundary, as the ground station received it."""

    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float
    yaw_rad: float


def at_boundary(result: StepResult) -> Seen:
    """Position and attitude stamped with the step's last tick: the state the world was stepped with."""
    local = [m for m in result.of_type("LOCAL_POSITION_NED") if m.time_boot_ms == result.time_boot_ms]
    att = [m for m in result.of_type("ATTITUDE") if m.time_boot_ms == result.time_boot_ms]
    assert local and att, f"no LOCAL_POSITION_NED/ATTITUDE at t={result.time_boot_ms} ms"
    return Seen(local[-1].x, local[-1].y, local[-1].vx, local[-1].vy, att[-1].yaw)


def fly_straight_at_the_target(fc: LockstepClient) -> tuple[list[Seen], dict[str, float]]:
    fc.step(2)
    assert fc.command(mav.MAV_CMD_DO_SET_MODE, 1, mav.COPTER_MODE_GUIDED).result == mav.MAV_RESULT_ACCEPTED
    assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED  # episode clock starts
    alt = TAKEOFF_ALT_M
    assert fc.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt).result == mav.MAV_RESULT_ACCEPTED
    seen = [at_boundary(fc.step()) for _ in range(CLIMB_STEPS)]
    values: dict[str, float] = {}
    for _ in range(EPISODE_LIMIT_STEPS):
        here = seen[-1]
        dn, de = values.get("tgt_n_m", here.north_m) - here.north_m, values.get("tgt_e_m", here.east_m) - here.east_m
        scale = CRUISE_M_S / max(math.hypot(dn, de), 1e-6)
        fc.send(velocity_target(dn * scale, de * scale))
        result = fc.step()
        seen.append(at_boundary(result))
        values.update({m.name: m.value for m in result.of_type("NAMED_VALUE_FLOAT")})
        if values["outcome"] != 0.0:
            return seen, values
    raise AssertionError(f"episode still running after {EPISODE_LIMIT_STEPS} steps: {values}")


def replay(config: ScenarioConfig, seed: int, seen: list[Seen]) -> World:
    world = World(config, n=1, seed=seed)
    origin = world.pos[0].copy()
    for s in seen:
        speed = math.hypot(s.vn_m_s, s.ve_m_s)
        course = math.atan2(s.ve_m_s, s.vn_m_s) if speed > HOVER_SPEED_M_S else s.yaw_rad
        pos = np.array([[s.north_m, s.east_m]]) + origin
        world.step_external(pos, np.array([speed]), np.array([course]), config.dt_s)
    return world


@pytest.mark.parametrize("seed", [1, 2])  # shot down, success (both branches)
def test_an_episode_flown_over_mavlink_ends_as_the_world_replaying_its_trajectory(seed: int) -> None:
    config = VehicleConfig(seed=seed)
    with lockstep_vehicle(config) as fc:
        seen, values = fly_straight_at_the_target(fc)
        texts = [t for t in fc.texts if t.startswith("Scenario:")]

    world = replay(config.scenario, seed, seen)
    stats = world.episode_stats()
    outcome = OUTCOMES[int(stats.outcome[0])]
    reported = OUTCOMES[int(values["outcome"])]
    assert reported == outcome, f"vehicle reported {reported}, the replayed world ends {outcome}"
    assert values["ep_t_s"] == stats.time_s[0] == len(seen) * config.scenario.dt_s, (values, stats.time_s)
    expected = "target reached" if outcome == "success" else f"failed ({outcome})"
    assert texts and expected in texts[-1], f"outcome {outcome} but scenario texts {texts}"
    exposed = sum(t == "Scenario: exposed to a hostile" for t in texts)
    assert exposed == int(stats.exposure_events[0]), f"{exposed} exposed texts, world counts {stats.exposure_events}"
    assert values["att_t_s"] == stats.attack_time_s[0], (values, stats.attack_time_s)
