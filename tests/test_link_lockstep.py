"""LockstepClient against a real lockstep vehicle over loopback TCP: steps, waits in vehicle time."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import connect
from sim_vehicle.testing import lockstep_vehicle


def test_a_step_ends_at_its_ack_with_all_its_telemetry() -> None:
    with lockstep_vehicle() as fc:
        fc.step()
        result = fc.step(2, 0.5)
        assert result.time_boot_ms == fc.time_boot_ms == 2000 and fc.t_s == 2.0
        stamps = [m.time_boot_ms for m in result.of_type("LOCAL_POSITION_NED")]
        assert stamps == list(range(1100, 2001, 100)), f"10 Hz LOCAL_POSITION_NED of the step at {stamps} ms"
        assert result.last("LOCAL_POSITION_NED") is fc.latest["LOCAL_POSITION_NED"]
        assert result.last("NO_SUCH_MESSAGE") is None


def test_step_until_counts_vehicle_time_and_stops_at_its_limit() -> None:
    with lockstep_vehicle() as fc:
        took = fc.step_until(lambda m: m["LOCAL_POSITION_NED"].time_boot_ms >= 1500, limit_s=5.0, step_s=0.5)
        assert (took, fc.t_s) == (1.5, 1.5)
        assert fc.step_until(lambda m: False, limit_s=2.0, step_s=0.5) is None
        assert fc.t_s == 3.5, f"flew to {fc.t_s} s: a wait of 2 s should stop at 3.5 s"


def test_a_refused_step_is_a_link_error() -> None:
    with lockstep_vehicle() as fc:
        assert fc.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == (
            mav.MAV_RESULT_ACCEPTED
        )
        with pytest.raises(LinkError, match="step request refused"):
            fc.step(1, 601.0)  # the vehicle flies at most 600 s per request
        assert any("exceeds 600 s" in t for t in fc.texts), fc.texts


def test_a_link_without_a_connected_socket_is_refused() -> None:
    server = connect("tcpin:127.0.0.1:0", wait_heartbeat_s=None)  # no client yet
    try:
        with pytest.raises(LinkError, match="needs a connected socket link"):
            LockstepClient(server)
    finally:
        server.close()
