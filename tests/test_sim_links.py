"""Links and clocks: UDP out to a ground station (both ways), --speedup, connection strings."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError
from sim_vehicle.harness import SimThread, VehicleClock, wait_for
from sim_vehicle.links import Endpoint, parse_endpoint

mavutil = pytest.importorskip("pymavlink.mavutil")


def test_udp_out_ground_station_gets_telemetry_and_its_commands_are_answered() -> None:
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = gcs.port.getsockname()[1]
    clock = VehicleClock()
    try:
        with SimThread(lockstep=False, speedup=10.0, outs=[Endpoint("udpout", "127.0.0.1", port)]):
            hb = wait_for(gcs, clock, lambda m: m.get_type() == "HEARTBEAT", within_vehicle_s=20, wall_cap_s=10)
            assert hb is not None, "no HEARTBEAT on the udpout link"
            gcs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
            ack = wait_for(gcs, clock, lambda m: m.get_type() == "COMMAND_ACK", within_vehicle_s=10, wall_cap_s=5)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, f"DO_SET_MODE over UDP answered {ack}"
            guided = wait_for(
                gcs,
                clock,
                lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 4,
                within_vehicle_s=5,
                wall_cap_s=5,
            )
            assert guided is not None, "mode change over the udpout link not shown in HEARTBEAT"
    finally:
        gcs.close()


def test_speedup_runs_vehicle_time_k_times_faster_than_wall_time() -> None:
    speedup, wall_s = 20.0, 1.5
    with SimThread(lockstep=False, speedup=speedup) as sim:
        start_wall, start_vehicle = time.monotonic(), sim.vehicle.t_s
        time.sleep(wall_s)
        ratio = (sim.vehicle.t_s - start_vehicle) / (time.monotonic() - start_wall)
    # Generous on the low side: CI machines are shared; the clock never runs ahead of K x wall.
    assert 0.6 * speedup < ratio < 1.05 * speedup, f"vehicle time ran {ratio:.1f}x wall time, expected {speedup}x"


def test_lockstep_vehicle_time_stands_still_without_step_requests() -> None:
    with SimThread(lockstep=True) as sim:
        time.sleep(0.3)
        assert sim.vehicle.t_s == 0.0, f"lockstep vehicle time moved to {sim.vehicle.t_s} s on its own"


@pytest.mark.parametrize(
    ("text", "kind", "port"),
    [("127.0.0.1:5760", "tcpin", 5760), ("udpout:127.0.0.1:14550", "udpout", 14550), ("udp:10.0.0.2:1", "udpout", 1)],
)
def test_connection_strings_follow_pymavlink(text: str, kind: str, port: int) -> None:
    ep = parse_endpoint(text, "tcpin")
    assert (ep.kind, ep.port) == (kind, port)


@pytest.mark.parametrize("text", ["5760", "serial:/dev/ttyS0:57600", "udpout:host:0", "tcp:h:99999", "a:b:c:d"])
def test_bad_connection_strings_are_refused(text: str) -> None:
    with pytest.raises(ConfigError):
        parse_endpoint(text, "tcpin")


def test_command_line_refuses_a_bad_link_with_a_message() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "sim_vehicle", "--tcp", "127.0.0.1:notaport", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2, f"exit code {run.returncode}, expected 2; stderr: {run.stderr}"
    assert "port 'notaport' is not a number" in run.stderr, run.stderr
