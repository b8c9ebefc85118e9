"""The vehicle's links and clocks: UDP out to a ground station (both ways), --speedup, lockstep,
and the vehicle's own endpoint strings (``--tcp``, ``--out``)."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError
from icsrl_mav.link.clock import VehicleClock, wait_for
from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import connect, local_port
from sim_vehicle.config import VehicleConfig
from sim_vehicle.links import Endpoint, parse_endpoint
from sim_vehicle.server import IDLE_HEARTBEAT_WALL_S
from sim_vehicle.testing import SimThread

GUIDED = mav.COPTER_MODE_GUIDED
SPEEDUP = 20.0
WALL_CAP_S = 20.0
"""Safety cap on waits measured in vehicle time (reached only if the vehicle stops sending)."""


def is_type(name: str) -> Callable[[mav.MAVLink_message], bool]:
    return lambda m: m.get_type() == name


def test_udp_out_ground_station_gets_telemetry_and_its_commands_are_answered() -> None:
    gcs = connect("udpin:127.0.0.1:0", wait_heartbeat_s=None)
    clock = VehicleClock()
    try:
        out = Endpoint("udpout", "127.0.0.1", local_port(gcs))
        with SimThread(lockstep=False, speedup=10.0, outs=[out]):
            hb = wait_for(gcs, clock, is_type("HEARTBEAT"), within_vehicle_s=20, wall_cap_s=WALL_CAP_S)
            assert hb is not None, "no HEARTBEAT on the udpout link within 20 s of vehicle time"
            gcs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
            ack = wait_for(gcs, clock, is_type("COMMAND_ACK"), within_vehicle_s=10, wall_cap_s=WALL_CAP_S)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, f"DO_SET_MODE over UDP answered {ack}"
            guided = wait_for(
                gcs,
                clock,
                lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == GUIDED,
                within_vehicle_s=5,
                wall_cap_s=WALL_CAP_S,
            )
            assert guided is not None, "mode change over the udpout link not shown in HEARTBEAT"
    finally:
        gcs.close()


def test_speedup_never_runs_vehicle_time_ahead_of_k_times_wall_time() -> None:
    """The one wall-clock property of --speedup: vehicle time is paced by wall time x K. The bound
    above is exact (the server never flies ahead of K x wall time since it started); the bound
    below only says the vehicle runs faster than real time, which any machine that runs the
    suite does."""
    target_s = 20.0
    gcs_start = time.monotonic()  # before the server's own start: a looser, never wrong, reference
    with SimThread(lockstep=False, speedup=SPEEDUP) as sim:
        conn = connect(sim.address)
        try:
            clock = VehicleClock()
            reached = wait_for(
                conn,
                clock,
                lambda m: getattr(m, "time_boot_ms", 0) >= target_s * 1000,
                within_vehicle_s=2 * target_s,
                wall_cap_s=target_s,  # = real time: a vehicle slower than that fails here
            )
            wall_s = time.monotonic() - gcs_start
        finally:
            conn.close()
    assert reached is not None, f"vehicle time stopped at {clock.t_s} s"
    tick_s = VehicleConfig().physics_dt_s
    assert clock.t_s <= SPEEDUP * wall_s + tick_s, (
        f"vehicle time {clock.t_s:.2f} s after {wall_s:.3f} s of wall time: ahead of x{SPEEDUP:g}"
    )
    assert clock.t_s > wall_s, f"vehicle time {clock.t_s:.2f} s after {wall_s:.2f} s of wall time: not sped up"


def test_lockstep_vehicle_time_stands_still_without_step_requests() -> None:
    """The idle HEARTBEATs come one per wall second: when the next one arrives, wall time has
    passed, and vehicle time must still be 0."""
    with SimThread(lockstep=True) as sim:
        fc = LockstepClient(connect(sim.address))  # the vehicle greets a new client with a HEARTBEAT
        try:
            idle = fc.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=10 * IDLE_HEARTBEAT_WALL_S)
            assert idle is not None, f"no idle HEARTBEAT within {10 * IDLE_HEARTBEAT_WALL_S} s (wall)"
            fc.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_SYSTEM_TIME)
            assert fc.latest["SYSTEM_TIME"].time_boot_ms == 0, "vehicle time moved without a step request"
            assert fc.step(1, 1.5).time_boot_ms == 1500
            fc.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_SYSTEM_TIME)
            assert fc.latest["SYSTEM_TIME"].time_boot_ms == 1500, "vehicle time moved after the step"
        finally:
            fc.close()


@pytest.mark.parametrize(
    ("text", "kind", "port"),
    [("127.0.0.1:5760", "tcpin", 5760), ("udpout:127.0.0.1:14550", "udpout", 14550), ("udp:10.0.0.2:1", "udpout", 1)],
)
def test_vehicle_endpoints_follow_ardupilot_sitl_and_mavproxy(text: str, kind: str, port: int) -> None:
    """``--tcp HOST:PORT`` serves like SITL's serial0; ``--out udp:`` sends, like MAVProxy's ``--out``."""
    ep = parse_endpoint(text, "tcpin")
    assert (ep.kind, ep.port) == (kind, port)


@pytest.mark.parametrize("text", ["5760", "serial:/dev/ttyS0:57600", "udpout:host:0", "tcp:h:99999", "a:b:c:d"])
def test_bad_vehicle_endpoints_are_refused(text: str) -> None:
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
