"""pymavlink connections from the ecosystem's connection strings, with pymavlink's traps closed.

Accepted (pymavlink's and MAVProxy's habit):

| string | meaning |
| --- | --- |
| ``udpin:HOST:PORT`` | listen for UDP there, answer whoever spoke last (port 0: a free port, see :func:`local_port`) |
| ``udpout:HOST:PORT`` | send UDP there (and read the replies) |
| ``tcp:HOST:PORT`` | connect to a TCP server (ArduPilot SITL, ``sim_vehicle``) |
| ``tcpin:HOST:PORT`` | listen for one TCP client (port 0: a free port) |
| ``/dev/ttyUSB0``, ``/dev/ttyACM0,57600``, ``COM3`` | a serial port, optionally with its baud rate |
| ``flight.tlog`` | a telemetry log, read-only (no HEARTBEAT wait) |

Refused with a :class:`~icsrl_mav.errors.LinkError` that says what to write instead: a bare
``HOST:PORT`` (pymavlink would silently *listen* on UDP there), ``udp:`` (pymavlink listens,
MAVProxy's ``--out`` sends: ambiguous), MAVSDK-style URLs (``tcpout://...``), bad ports.

MAVLink 2 with the ``ardupilotmega`` dialect throughout (``MAVLINK20`` is set before pymavlink
loads, and the dialect is passed to every connection).

Signing (``connect(..., signing_key=KEY)``, ``icsrl fly --signing-key-file``): everything sent
is signed; received frames must be signed with the key (RADIO_STATUS and RADIO excepted, as the
spec allows), their signature checked before their timestamp (pymavlink checks the timestamp
first, so a forged frame could move the replay window: that order is fixed here). A key file
holds the 32-byte key as 64 hex digits (``link/signing_key.py``, docs/security.md).
"""

from __future__ import annotations

import hashlib
import os
import re
import select
import socket
import struct
import time
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil picks MAVLink 2 from this

from pymavlink import mavutil

from icsrl_mav.errors import ConfigError, LinkError
from icsrl_mav.link.signing_key import SIGNING_KEY_BYTES

DIALECT = "ardupilotmega"
GCS_SYSTEM_ID = 255
"""System id a ground station uses (MAVProxy, QGroundControl)."""
GCS_COMPONENT_ID = mavutil.mavlink.MAV_COMP_ID_MISSIONPLANNER
"""190, the ground-station component id."""
DEFAULT_SERIAL_BAUD = 115_200
HEARTBEAT_TIMEOUT_S = 10.0
UNSIGNED_ALLOWED = (mavutil.mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavutil.mavlink.MAVLINK_MSG_ID_RADIO)
"""Messages the signing spec lets through unsigned (radio modems inject them)."""
NEW_STREAM_WINDOW = 6_000_000
"""A new signed stream may start at most one minute (10 us units) behind our timestamp."""

Kind = Literal["udpin", "udpout", "tcp", "tcpin", "serial", "tlog"]
NETWORK_KINDS = ("udpin", "udpout", "tcp", "tcpin")
LISTENING_KINDS = ("udpin", "tcpin")
_SERIAL = re.compile(r"^(/dev/\S+|COM\d+)$", re.IGNORECASE)


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed connection string."""

    kind: Kind
    address: str
    """Host for the network kinds, the path for ``serial`` and ``tlog``."""
    port: int = 0
    baud: int = 0

    @property
    def device(self) -> str:
        """The string pymavlink's ``mavlink_connection`` gets."""
        if self.kind in NETWORK_KINDS:
            return f"{self.kind}:{self.address}:{self.port}"
        return self.address

    def __str__(self) -> str:
        return f"{self.address},{self.baud}" if self.kind == "serial" else self.device


def parse_connection(text: str) -> ConnectionSpec:
    """Parse a connection string (table above); :class:`LinkError` says why one is refused."""
    s = text.strip()
    if not s:
        raise LinkError("empty connection string: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, ...")
    if s.lower().endswith(".tlog"):
        return ConnectionSpec("tlog", s)
    path, _, baud = s.partition(",")
    if _SERIAL.match(path):
        return ConnectionSpec("serial", path, baud=_baud(text, baud))
    if "://" in s:
        raise LinkError(
            f"connection {text!r}: a MAVSDK-style URL; pymavlink's form is tcp:HOST:PORT, tcpin:HOST:PORT, "
            "udpin:HOST:PORT or udpout:HOST:PORT"
        )
    parts = s.split(":")
    if len(parts) == 2:
        raise LinkError(
            f"connection {text!r}: a bare HOST:PORT, on which pymavlink would silently listen for UDP; "
            f"write udpin:{s} to listen, udpout:{s} to send, or tcp:{s} to connect over TCP"
        )
    if len(parts) != 3:
        raise LinkError(f"connection {text!r}: expected KIND:HOST:PORT, a serial path or a .tlog file")
    kind, host, port_text = parts
    if kind == "udp":
        raise LinkError(
            f"connection {text!r}: 'udp:' listens in pymavlink but sends in MAVProxy's --out; "
            f"write udpin:{host}:{port_text} or udpout:{host}:{port_text}"
        )
    if kind not in NETWORK_KINDS:
        raise LinkError(f"connection {text!r}: unknown kind {kind!r} (udpin, udpout, tcp, tcpin)")
    if not host:
        raise LinkError(f"connection {text!r}: no host")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(f"connection {text!r}: port {port_text!r} is not a number") from None
    lowest = 0 if kind in LISTENING_KINDS else 1
    if not lowest <= port <= 65535:
        raise LinkError(f"connection {text!r}: port {port} outside {lowest}..65535")
    return ConnectionSpec(kind, host, port)  # type: ignore[arg-type]


def _baud(text: str, baud: str) -> int:
    if not baud:
        return DEFAULT_SERIAL_BAUD
    try:
        value = int(baud)
    except ValueError:
        raise LinkError(f"connection {text!r}: baud rate {baud!r} is not a number") from None
    if value <= 0:
        raise LinkError(f"connection {text!r}: baud rate {value} must be positive")
    return value


def signing_key_of(conn: mavutil.mavfile) -> bytes | None:
    """The key ``conn`` signs with (None: unsigned), to reopen a link the same way."""
    mav_ = getattr(conn, "mav", None)
    return None if mav_ is None else mav_.signing.secret_key


def _check_signature_first(self: mavutil.mavlink.MAVLink, msgbuf: bytearray, src_system: int, src_comp: int) -> bool:
    """pymavlink's check, in the C library's order: signature first, then the replay window."""
    key = self.signing.secret_key
    if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
        return False
    low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    stamp = low | high << 32
    stream = (msgbuf[-13], src_system, src_comp)
    last = self.signing.stream_timestamps.get(stream)
    if last is not None and stamp <= last:
        return False
    if last is None and stamp + NEW_STREAM_WINDOW < self.signing.timestamp:
        return False
    self.signing.stream_timestamps[stream] = stamp
    self.signing.timestamp = max(self.signing.timestamp, stamp)
    return True


def enable_signing(conn: mavutil.mavfile, key: bytes) -> None:
    """Sign everything ``conn`` sends with ``key`` and accept only frames signed with it."""
    if len(key) != SIGNING_KEY_BYTES:
        raise ConfigError(f"signing key: {len(key)} bytes, expected {SIGNING_KEY_BYTES}")
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda _mav, msg_id: msg_id in UNSIGNED_ALLOWED)
    conn.mav.check_signature = types.MethodType(_check_signature_first, conn.mav)


def connect(
    address: str | ConnectionSpec,
    *,
    source_system: int = GCS_SYSTEM_ID,
    source_component: int = GCS_COMPONENT_ID,
    wait_heartbeat_s: float | None = HEARTBEAT_TIMEOUT_S,
    signing_key: bytes | None = None,
) -> mavutil.mavfile:
    """Open ``address`` as a ground station; by default return only once a HEARTBEAT arrived.

    ``wait_heartbeat_s`` is wall time (nothing tells vehicle time before the first message);
    None returns at once (a listening link whose peer speaks later). A ``.tlog`` is opened
    read-only and never waits. With ``signing_key`` the link signs and checks signatures
    (unsigned frames from the vehicle are dropped). Raises :class:`LinkError` when the link
    cannot be opened, fails (reset, closed) before a HEARTBEAT, or no HEARTBEAT came.
    """
    spec = address if isinstance(address, ConnectionSpec) else parse_connection(address)
    if spec.kind == "tlog":
        return open_tlog(spec.address)
    try:
        conn = mavutil.mavlink_connection(
            spec.device,
            baud=spec.baud or DEFAULT_SERIAL_BAUD,
            source_system=source_system,
            source_component=source_component,
            dialect=DIALECT,
            autoreconnect=False,
            retries=1,  # one TCP connection attempt: pymavlink would otherwise print and sleep between tries
        )
    except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
        raise LinkError(f"cannot open {spec}: {exc}") from exc
    if signing_key is not None:
        enable_signing(conn, signing_key)
    if wait_heartbeat_s is None:
        return conn
    try:
        heartbeat = _wait_heartbeat(conn, spec, wait_heartbeat_s)
    except LinkError:
        conn.close()
        raise
    except OSError as exc:  # a peer that accepts and then resets (ConnectionResetError, ...)
        conn.close()
        raise LinkError(f"{spec}: the connection failed while waiting for a HEARTBEAT: {exc}") from exc
    if heartbeat is None:
        conn.close()
        raise LinkError(f"no HEARTBEAT on {spec} within {wait_heartbeat_s} s (wall)")
    return conn


def _wait_heartbeat(conn: mavutil.mavfile, spec: ConnectionSpec, timeout_s: float) -> mavutil.mavlink.MAVLink_message:
    """The first HEARTBEAT within ``timeout_s`` (wall), or None. On a TCP link a peer that closed
    is seen at once (a peek for EOF) and raised as :class:`LinkError`: pymavlink would read it as an
    empty read, printing "EOF on TCP socket" on every try until the timeout."""
    sock = getattr(conn, "port", None)
    if spec.kind == "udpout":
        return _hello_until_heartbeat(conn, timeout_s)
    if spec.kind != "tcp" or not isinstance(sock, socket.socket):
        return conn.wait_heartbeat(timeout=timeout_s)
    deadline = time.monotonic() + timeout_s
    while True:
        msg = conn.recv_match(type="HEARTBEAT", blocking=False)  # whatever is buffered first
        if msg is not None:
            return msg
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        ready, _, _ = select.select([sock], [], [], min(left, 0.1))
        if ready and not sock.recv(1, socket.MSG_PEEK):
            raise LinkError(f"{spec}: the peer closed the connection before a HEARTBEAT")


def _hello_until_heartbeat(conn: mavutil.mavfile, timeout_s: float) -> mavutil.mavlink.MAVLink_message:
    """``udpout``: send our GCS HEARTBEAT once a second while waiting, so that a peer that answers
    whoever spoke last (a vehicle or relay listening with ``udpin``) learns where to send."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        conn.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavutil.mavlink.MAV_STATE_ACTIVE
        )
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=min(left, 1.0))
        if msg is not None:
            return msg


def open_tlog(path: str | Path) -> mavutil.mavfile:
    """A ``.tlog`` as a read-only pymavlink connection (``recv_match`` reads it message by message).

    Opened directly, not through ``mavlink_connection``, which runs a file whose path contains
    ``/bin/`` as a program.
    """
    if not Path(path).is_file():
        raise LinkError(f"tlog {str(path)!r}: no such file")
    mavutil.set_dialect(DIALECT)
    try:
        return mavutil.mavmmaplog(str(path))
    except (OSError, ValueError) as exc:
        raise LinkError(f"cannot read tlog {str(path)!r}: {exc}") from exc


def local_port(conn: mavutil.mavfile) -> int:
    """The local port a network connection is bound to (the free port picked for ``...:0``)."""
    sock = getattr(conn, "listen", None) or getattr(conn, "port", None)  # tcpin listens on .listen
    try:
        return int(sock.getsockname()[1])  # type: ignore[union-attr]
    except (AttributeError, OSError, IndexError, TypeError):
        raise LinkError(f"{getattr(conn, 'address', conn)!r} is not a network connection") from None
