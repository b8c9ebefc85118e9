"""A whole scenario episode flown over MAVLink: straight at the target until the world decides."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.world import OUTCOMES
from sim_vehicle.config import VehicleConfig
from sim_vehicle.harness import lockstep_vehicle

CRUISE_M_S = 25.0
VELOCITY_ONLY = 0x0DC7
EPISODE_LIMIT_S = 700  # the scenario's time limit is 600 s of episode time


@pytest.mark.parametrize("seed", [1, 2])
def test_flying_straight_at_the_target_ends_the_episode_with_an_event_and_an_outcome(seed: int) -> None:
    """Outcome-agnostic (the scenario may be retuned): whatever the world decides is reported."""
    with lockstep_vehicle(VehicleConfig(seed=seed)) as fc:
        fc.step(2)
        assert fc.command(mav.MAV_CMD_DO_SET_MODE, 1, 4).result == mav.MAV_RESULT_ACCEPTED
        assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
        assert fc.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 50).result == mav.MAV_RESULT_ACCEPTED
        fc.step(12)

        values: dict[str, float] = {}
        for _ in range(EPISODE_LIMIT_S):
            for m in fc.step().of_type("NAMED_VALUE_FLOAT"):
                values[m.name] = m.value
            if values.get("outcome", 0.0) != 0.0:
                break
            here = fc.latest["LOCAL_POSITION_NED"]
            dn, de = values["tgt_n_m"] - here.x, values["tgt_e_m"] - here.y
            scale = CRUISE_M_S / max(math.hypot(dn, de), 1e-6)
            fc.conn.mav.set_position_target_local_ned_send(
                0, 1, 1, 1, VELOCITY_ONLY, 0, 0, 0, dn * scale, de * scale, 0, 0, 0, 0, 0, 0
            )
        outcome = OUTCOMES[int(values.get("outcome", 0.0))]
        assert outcome != "running", f"episode still running after {EPISODE_LIMIT_S} s: {values}"
        expected = "target reached" if outcome == "success" else f"failed ({outcome})"
        assert any(f"Scenario: {expected}" in t for t in fc.texts), f"outcome {outcome} but texts {fc.texts}"
        if outcome != "success":
            assert any("Scenario: exposed" in t for t in fc.texts), f"failed without being exposed: {fc.texts}"
