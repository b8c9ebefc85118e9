"""Waits in vehicle time: a budget in vehicle seconds, and a wall-clock cap that is an error."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.clock import VehicleClock, wait_for


class ScriptedLink:
    """Hands out a fixed list of messages, then nothing (``recv_match`` returns None, as pymavlink's does)."""

    def __init__(self, messages: list[mav.MAVLink_message]) -> None:
        self.messages = list(messages)

    def recv_match(self, blocking: bool, timeout: float) -> mav.MAVLink_message | None:
        return self.messages.pop(0) if self.messages else None


def telemetry(*times_ms: int) -> list[mav.MAVLink_message]:
    return [mav.MAVLink_local_position_ned_message(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) for t in times_ms]


def test_the_clock_follows_the_largest_time_boot_ms() -> None:
    clock = VehicleClock()
    for msg in [*telemetry(1500, 1200), mav.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)]:
        clock.update(msg)
    assert clock.t_s == 1.5


def test_wait_for_returns_the_first_message_that_meets_the_condition() -> None:
    clock = VehicleClock()
    link = ScriptedLink(telemetry(100, 200, 300, 400))
    found = wait_for(link, clock, lambda m: m.time_boot_ms >= 300, within_vehicle_s=1.0, wall_cap_s=5.0)
    assert found is not None and found.time_boot_ms == 300 and clock.time_boot_ms == 300
    assert len(link.messages) == 1, "read past the message it returned"


def test_wait_for_gives_up_when_its_vehicle_time_is_spent() -> None:
    clock = VehicleClock()
    clock.time_boot_ms = 10_000
    link = ScriptedLink(telemetry(*range(10_500, 13_000, 500)))
    assert wait_for(link, clock, lambda m: False, within_vehicle_s=1.5, wall_cap_s=5.0) is None
    assert clock.time_boot_ms == 12_000, "gave up before 1.5 s of vehicle time had passed"


def test_a_silent_vehicle_reaches_the_wall_cap_as_an_error() -> None:
    with pytest.raises(LinkError, match=r"wall-clock cap 0.05 s reached after 0.0 s of vehicle time"):
        wait_for(ScriptedLink([]), VehicleClock(), lambda m: True, within_vehicle_s=10.0, wall_cap_s=0.05)
