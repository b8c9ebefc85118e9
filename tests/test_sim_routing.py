"""Per-link routing, like ArduPilot's channels: a reply goes to the link that asked, message
intervals are per link, a slow or hostile reader loses only its own frames; ``udpout`` takes
frames from its peer only, ``--udp-in`` listens.

Lockstep tests are exact (nothing moves between requests). The flood test runs in real time
and checks what a flying ground station cares about, its position stream keeping its rate,
with wide margins (a loaded 2-core machine must not make it flaky).
"""

from __future__ import annotations

import itertools
import select
import socket
import subprocess
import sys
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.clock import VehicleClock, wait_for
from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import connect, local_port
from sim_vehicle.links import Endpoint
from sim_vehicle.testing import SimThread, stop_process

REAL32 = mav.MAV_PARAM_TYPE_REAL32
WALL_CAP_S = 20.0


class Listener:
    """A second ground station that only reads (raw TCP, parsed in chunks)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=WALL_CAP_S)
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.messages: list[tuple[float, mav.MAVLink_message]] = []

    def read_until(self, done: Callable[[mav.MAVLink_message], bool], wall_cap_s: float = WALL_CAP_S) -> None:
        deadline = time.monotonic() + wall_cap_s
        while time.monotonic() < deadline:
            if select.select([self.sock], [], [], 0.2)[0]:
                data = self.sock.recv(1 << 16)
                assert data, "the vehicle closed the listener's connection"
                now = time.monotonic()
                new = [(now, m) for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
                self.messages.extend(new)
                if any(done(m) for _, m in new):
                    return
        raise AssertionError(f"listener: condition not met within {wall_cap_s} s (wall)")

    def collect(self, wall_s: float) -> None:
        """Read everything that arrives for ``wall_s`` seconds of wall time."""
        deadline = time.monotonic() + wall_s
        while (left := deadline - time.monotonic()) > 0:
            if select.select([self.sock], [], [], min(left, 0.2))[0]:
                data = self.sock.recv(1 << 16)
                assert data, "the vehicle closed the listener's connection"
                now = time.monotonic()
                self.messages.extend(
                    (now, m) for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"
                )

    def types(self) -> list[str]:
        return [m.get_type() for _, m in self.messages]

    def close(self) -> None:
        self.sock.close()


def at_least_ms(t_ms: int) -> Callable[[mav.MAVLink_message], bool]:
    """An ATTITUDE (10 Hz) stamped ``t_ms`` or later: everything sent before it has arrived."""
    return lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms >= t_ms


def test_replies_go_to_the_asking_link_only() -> None:
    with SimThread(lockstep=True) as sim:
        fc = LockstepClient(connect(sim.address))
        other = Listener(sim.port)
        try:
            fc.step(1, 0.5)
            ack = fc.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == mav.MAV_RESULT_ACCEPTED
            fc.conn.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
            fc.conn.mav.timesync_send(0, 12345)
            fc.step(1, 2.0)
            other.read_until(at_least_ms(2400))
            leaked = {"COMMAND_ACK", "AUTOPILOT_VERSION", "PARAM_VALUE", "TIMESYNC"} & set(other.types())
            assert not leaked, f"replies to the other link reached the listener: {sorted(leaked)}"
            assert other.types().count("HEARTBEAT") >= 2, "the listener got no telemetry"
        finally:
            other.close()
            fc.close()


def test_a_changed_parameter_is_announced_on_every_link() -> None:
    """ArduPilot's habit: every ground station's parameter list stays true."""
    with SimThread(lockstep=True) as sim:
        fc = LockstepClient(connect(sim.address))
        other = Listener(sim.port)
        try:
            fc.conn.mav.param_set_send(1, 1, b"SIM_SPD_XY_MS", 12.0, REAL32)
            fc.step(1, 0.5)
            other.read_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_SPD_XY_MS")
        finally:
            other.close()
            fc.close()


def test_message_interval_changes_the_asking_links_streams_only() -> None:
    with SimThread(lockstep=True) as sim:
        fc = LockstepClient(connect(sim.address))
        other = Listener(sim.port)
        try:
            for msg_id in (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                ack = fc.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)
                assert ack.result == mav.MAV_RESULT_ACCEPTED
            got = fc.step(1, 3.0)
            assert not got.of_type("HEARTBEAT") and not got.of_type("LOCAL_POSITION_NED"), "streams not off here"
            other.read_until(at_least_ms(2900))
            beats = other.types().count("HEARTBEAT")
            positions = other.types().count("LOCAL_POSITION_NED")
            assert beats >= 3 and positions >= 29, (
                f"the other link lost its streams: {beats} HEARTBEAT, {positions} LPN"
            )
            ack = fc.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HEARTBEAT)
            assert fc.latest["MESSAGE_INTERVAL"].interval_us == -1, "GET_MESSAGE_INTERVAL shows another link's rate"
        finally:
            other.close()
            fc.close()


FLOODER = r"""
import socket, sys, time
from pymavlink.dialects.v20 import ardupilotmega as mav
enc = mav.MAVLink(None, 255, 190)
burst = b"".join(
    [mav.MAVLink_param_request_list_message(1, 1).pack(enc) for _ in range(20)]
    + [mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, i, -1, 0, 0, 0, 0, 0).pack(enc)
       for i in (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]
    + [mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(enc)
       for _ in range(20)]
)
sock = socket.socket()
sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # and never reads: its replies pile up
sock.connect(("127.0.0.1", int(sys.argv[1])))
print("flooding", flush=True)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    sock.sendall(burst)
"""
FLOOD_S = 8.0
WINDOW_S = 5.0
POSITION_HZ = 10.0


def test_a_flooding_client_that_never_reads_does_not_slow_another_clients_position_stream() -> None:
    with SimThread(lockstep=False, speedup=1.0) as sim:
        flyer = Listener(sim.port)
        flooder = subprocess.Popen(
            [sys.executable, "-c", FLOODER, str(sim.port), str(FLOOD_S)], stdout=subprocess.PIPE, text=True
        )
        try:
            assert flooder.stdout is not None and "flooding" in flooder.stdout.readline()
            flyer.collect(1.0)  # the flood builds up
            flyer.messages.clear()
            flyer.collect(WINDOW_S)
            stamps = [t for t, m in flyer.messages if m.get_type() == "LOCAL_POSITION_NED"]
            beats = flyer.types().count("HEARTBEAT")
            flood_links = [lk for lk in sim.server.links if lk.dropped_frames]
            flyer_link = sim.server.links[0]
        finally:
            stop_process(flooder)
            flyer.close()
    expected = POSITION_HZ * WINDOW_S
    assert len(stamps) >= 0.5 * expected, (
        f"{len(stamps)} positions in {WINDOW_S} s under flood (nominal {expected:.0f})"
    )
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert max(gaps) < 2.0, f"position stream stalled {max(gaps):.2f} s under flood (limit 2 s; it was 2.9 s)"
    assert beats >= 0.5 * WINDOW_S, f"{beats} HEARTBEATs in {WINDOW_S} s: the flooder's interval request reached us"
    assert flood_links, "the flooder's queue never overflowed: it was not flooding"
    assert flyer_link.dropped_frames == 0, f"the flying client lost {flyer_link.dropped_frames} frames"


def test_udpout_takes_frames_from_its_peer_only_and_binds_to_loopback_for_a_loopback_peer() -> None:
    gcs = connect("udpin:127.0.0.1:0", wait_heartbeat_s=None)
    clock = VehicleClock()
    try:
        with SimThread(lockstep=False, speedup=10.0, outs=[Endpoint("udpout", "127.0.0.1", local_port(gcs))]) as sim:
            link = sim.server.links[0]
            local_host, vehicle_port = link.sock.getsockname()
            assert local_host == "127.0.0.1", f"udpout bound to {local_host}, not the loopback interface"
            assert wait_for(gcs, clock, lambda m: m.get_type() == "HEARTBEAT", within_vehicle_s=20, wall_cap_s=20)
            stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                enc = mav.MAVLink(None, 255, 190)
                stranger.sendto(
                    mav.MAVLink_param_set_message(1, 1, b"SIM_SPD_XY_MS", 3.0, REAL32).pack(enc),
                    ("127.0.0.1", vehicle_port),
                )
            finally:
                stranger.close()
            gcs.mav.param_set_send(1, 1, b"SIM_SPD_DN_MS", 2.0, REAL32)  # the peer's own: applied
            answer = wait_for(
                gcs,
                clock,
                lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_SPD_DN_MS",
                within_vehicle_s=20,
                wall_cap_s=WALL_CAP_S,
            )
            assert answer is not None and answer.param_value == 2.0, "the configured peer's PARAM_SET not applied"
            assert sim.vehicle.params["SIM_SPD_XY_MS"] != 3.0, "a PARAM_SET from a stranger's port was applied"
    finally:
        gcs.close()


def test_udp_in_listens_and_answers_the_ground_station_that_spoke() -> None:
    with SimThread(lockstep=False, speedup=10.0, udp_in=[Endpoint("udpin", "127.0.0.1", 0)]) as sim:
        port = sim.server.links[0].sock.getsockname()[1]
        gcs = connect(f"udpout:127.0.0.1:{port}", wait_heartbeat_s=None)
        clock = VehicleClock()
        try:
            gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = wait_for(gcs, clock, lambda m: m.get_type() == "HEARTBEAT", within_vehicle_s=20, wall_cap_s=WALL_CAP_S)
            assert hb is not None, "no HEARTBEAT back on the --udp-in link"
        finally:
            gcs.close()
