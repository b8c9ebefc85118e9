"""Connection strings: each kind the ecosystem writes opens a real link (loopback, a pty, a file);
the ones pymavlink would misread are refused with a message that says what to write instead."""

from __future__ import annotations

import ast
import os
import socket
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mavlink import ConnectionSpec, connect, local_port, parse_connection
from icsrl_mav.link.tlog import TlogWriter
from sim_vehicle.testing import SimThread

LINK_DIR = Path(__file__).parents[1] / "icsrl_mav" / "link"
HEARTBEAT_S = 5.0


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("udpin:0.0.0.0:14550", ConnectionSpec("udpin", "0.0.0.0", 14550)),
        ("udpout:127.0.0.1:14550", ConnectionSpec("udpout", "127.0.0.1", 14550)),
        ("tcp:127.0.0.1:5760", ConnectionSpec("tcp", "127.0.0.1", 5760)),
        ("tcpin:127.0.0.1:0", ConnectionSpec("tcpin", "127.0.0.1", 0)),
        ("/dev/ttyACM0", ConnectionSpec("serial", "/dev/ttyACM0", baud=115_200)),
        ("/dev/ttyUSB0,57600", ConnectionSpec("serial", "/dev/ttyUSB0", baud=57_600)),
        ("COM3", ConnectionSpec("serial", "COM3", baud=115_200)),
        ("logs/flight.TLOG", ConnectionSpec("tlog", "logs/flight.TLOG")),
    ],
)
def test_connection_strings_of_the_ecosystem_are_understood(text: str, spec: ConnectionSpec) -> None:
    assert parse_connection(text) == spec


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("127.0.0.1:14550", "silently listen"),
        ("udp:127.0.0.1:14550", "write udpin:127.0.0.1:14550 or udpout:127.0.0.1:14550"),
        ("tcpout://127.0.0.1:5760", "MAVSDK-style URL"),
        ("tcp:127.0.0.1:0", "outside 1..65535"),
        ("udpout:127.0.0.1:70000", "outside 1..65535"),
        ("tcp:127.0.0.1:port", "is not a number"),
        ("tcp::5760", "no host"),
        ("serial:/dev/ttyS0:57600", "unknown kind 'serial'"),
        ("/dev/ttyUSB0,fast", "baud rate 'fast'"),
        ("a:b:c:d", "expected KIND:HOST:PORT"),
        ("  ", "empty connection string"),
    ],
)
def test_misleading_connection_strings_are_refused_with_the_fix(text: str, says: str) -> None:
    with pytest.raises(LinkError, match=says.replace(".", r"\.")):
        connect(text)


def test_tcp_connects_to_a_vehicle_and_sees_its_heartbeat() -> None:
    with SimThread(lockstep=True) as sim:
        conn = connect(sim.address, wait_heartbeat_s=HEARTBEAT_S)
        try:
            hb = conn.messages["HEARTBEAT"]
            assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
            assert conn.target_system == 1, f"target system {conn.target_system} after the HEARTBEAT"
        finally:
            conn.close()


def test_tcp_to_a_port_nobody_listens_on_is_a_link_error() -> None:
    with socket.socket() as held:  # bound, never listening: connections to it are refused
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        with pytest.raises(LinkError, match=f"cannot open tcp:127.0.0.1:{port}"):
            connect(f"tcp:127.0.0.1:{port}")


def test_udpin_on_port_zero_reports_its_port_and_talks_to_udpout() -> None:
    gcs = connect("udpin:127.0.0.1:0", wait_heartbeat_s=None)
    try:
        port = local_port(gcs)
        assert port > 0
        vehicle = connect(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, wait_heartbeat_s=None)
        try:
            vehicle.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
            hb = gcs.wait_heartbeat(timeout=HEARTBEAT_S)
            assert hb is not None and hb.get_srcSystem() == 1, "udpin did not receive udpout's HEARTBEAT"
            gcs.mav.ping_send(0, 7, 1, 1)  # udpin answers whoever spoke last
            ping = vehicle.recv_match(type="PING", blocking=True, timeout=HEARTBEAT_S)
            assert ping is not None and ping.seq == 7, "udpout did not receive udpin's reply"
        finally:
            vehicle.close()
    finally:
        gcs.close()


def test_tcpin_on_port_zero_accepts_a_client() -> None:
    server = connect("tcpin:127.0.0.1:0", wait_heartbeat_s=None)
    try:
        client = connect(f"tcp:127.0.0.1:{local_port(server)}", source_system=1, wait_heartbeat_s=None)
        try:
            client.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
            hb = server.wait_heartbeat(timeout=HEARTBEAT_S)
            assert hb is not None and hb.get_srcSystem() == 1, "tcpin did not receive the client's HEARTBEAT"
        finally:
            client.close()
    finally:
        server.close()


def test_no_heartbeat_in_time_is_a_link_error() -> None:
    with pytest.raises(LinkError, match=r"no HEARTBEAT on udpin:127\.0\.0\.1:0 within 0\.3 s"):
        connect("udpin:127.0.0.1:0", wait_heartbeat_s=0.3)  # nobody sends there


def test_a_serial_path_with_a_baud_rate_opens_the_port_both_ways() -> None:
    pytest.importorskip("serial")
    master, slave = os.openpty()
    try:
        conn = connect(f"{os.ttyname(slave)},57600", wait_heartbeat_s=None)
        try:
            encoder = mav.MAVLink(None, 1, 1)
            os.write(master, mav.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(encoder))
            hb = conn.wait_heartbeat(timeout=HEARTBEAT_S)
            assert hb is not None and hb.get_srcSystem() == 1, "no HEARTBEAT read from the serial port"
            conn.mav.ping_send(0, 9, 0, 0)
            reply = mav.MAVLink(None)
            msgs = reply.parse_buffer(os.read(master, 1024)) or []
            assert [m.get_type() for m in msgs] == ["PING"] and msgs[0].seq == 9, msgs
        finally:
            conn.close()
    finally:
        os.close(master)
        os.close(slave)


def test_a_tlog_is_read_only_and_never_run_whatever_its_path(tmp_path: Path) -> None:
    path = tmp_path / "bin" / "flight.tlog"  # pymavlink's mavlink_connection would execute this path
    encoder = mav.MAVLink(None, 1, 1)
    with TlogWriter(path) as log:
        for k in range(3):
            log.write(1_000_000 * (k + 1), mav.MAVLink_system_time_message(0, 1000 * k).pack(encoder))
    before = path.read_bytes()
    conn = connect(str(path))
    try:
        times = []
        while (msg := conn.recv_match(type="SYSTEM_TIME")) is not None:
            times.append(msg.time_boot_ms)
    finally:
        conn.close()
    assert times == [0, 1000, 2000]
    assert path.read_bytes() == before, "reading the tlog changed it"
    with pytest.raises(LinkError, match="no such file"):
        connect(str(tmp_path / "missing.tlog"))


def test_link_imports_no_policy_no_torch_and_no_vehicle() -> None:
    forbidden = ("torch", "icsrl_mav.agents", "icsrl_mav.intent", "icsrl_mav.tracking", "sim_vehicle")
    for path in sorted(LINK_DIR.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            bad = [n for n in names if n.startswith(forbidden)]
            assert not bad, f"{path.relative_to(LINK_DIR)} imports {bad}"
