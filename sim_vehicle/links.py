"""MAVLink links over sockets (the I/O edge): TCP server like ArduPilot SITL, UDP out/in.

Connection strings follow pymavlink's habit: ``tcpin:HOST:PORT`` (also accepted as a plain
``HOST:PORT`` for ``--tcp``), ``udpout:HOST:PORT`` (``udp:HOST:PORT`` is read as udpout, as
MAVProxy's ``--out`` does), ``udpin:HOST:PORT``. Port 0 picks a free port.

Every socket is non-blocking. A peer that stops reading gets its data buffered up to
``MAX_PENDING_BYTES`` and then dropped (counted), so a slow ground station never stalls the
vehicle.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError, LinkError

MAX_PENDING_BYTES = 2 * 1024 * 1024


@dataclass(frozen=True)
class Endpoint:
    kind: str
    """``tcpin``, ``udpout`` or ``udpin``."""
    host: str
    port: int


def parse_endpoint(text: str, default_kind: str) -> Endpoint:
    """``[kind:]host:port`` -> Endpoint; raises ConfigError on anything else."""
    parts = text.strip().split(":")
    if len(parts) == 2:
        kind, host, port = default_kind, parts[0], parts[1]
    elif len(parts) == 3:
        kind, host, port = parts
    else:
        raise ConfigError(f"link {text!r}: expected [tcpin|udpout|udpin:]HOST:PORT")
    kind = {"udp": "udpout", "tcp": "tcpin"}.get(kind, kind)
    if kind not in ("tcpin", "udpout", "udpin"):
        raise ConfigError(f"link {text!r}: unsupported kind {kind!r} (tcpin, udpout, udpin)")
    try:
        port_i = int(port)
    except ValueError:
        raise ConfigError(f"link {text!r}: port {port!r} is not a number") from None
    if not 0 <= port_i <= 65535 or (kind == "udpout" and port_i == 0):
        raise ConfigError(f"link {text!r}: bad port {port_i}")
    return Endpoint(kind, host or "127.0.0.1", port_i)


def new_parser() -> mav.MAVLink:
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    return parser


class Link:
    """One peer (or one datagram socket): a parser for its bytes and a send buffer."""

    def __init__(self, sock: socket.socket, name: str) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.name = name
        self.parser = new_parser()
        self.pending = b""
        self.dropped_bytes = 0
        self.closed = False

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> bytes:
        """Bytes received now (empty if none); marks the link closed when the peer hung up."""
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class TcpClientLink(Link):
    def read(self) -> bytes:
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self.close()
        return data

    def write(self, data: bytes) -> None:
        if self.closed:
            return
        if len(self.pending) + len(data) > MAX_PENDING_BYTES:
            self.dropped_bytes += len(data)
            data = b""
        buf = self.pending + data
        if not buf:
            return
        try:
            sent = self.sock.send(buf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self.close()
            return
        self.pending = buf[sent:]


class UdpLink(Link):
    """``udpout``: sends to a fixed address; ``udpin``: sends to whoever spoke last."""

    def __init__(self, sock: socket.socket, name: str, peer: tuple[str, int] | None) -> None:
        super().__init__(sock, name)
        self.peer = peer
        self.fixed_peer = peer is not None

    def read(self) -> bytes:
        try:
            data, addr = self.sock.recvfrom(65536)
        except (BlockingIOError, InterruptedError, ConnectionError):
            return b""
        except OSError:
            return b""
        if not self.fixed_peer:
            self.peer = addr
        return data

    def write(self, data: bytes) -> None:
        if self.peer is None or self.closed:
            return
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError, ConnectionError):
            self.dropped_bytes += len(data)
        except OSError:
            self.dropped_bytes += len(data)


class TcpListener:
    """Accepts TCP ground stations (several at once), like ArduPilot SITL's serial0."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((endpoint.host, endpoint.port))
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"cannot listen on tcp {endpoint.host}:{endpoint.port}: {exc}") from exc
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.host, self.port = self.sock.getsockname()[:2]

    def fileno(self) -> int:
        return self.sock.fileno()

    def accept(self) -> TcpClientLink | None:
        try:
            conn, addr = self.sock.accept()
        except (BlockingIOError, InterruptedError):
            return None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return TcpClientLink(conn, f"tcp {addr[0]}:{addr[1]}")

    def close(self) -> None:
        self.sock.close()


def open_udp(endpoint: Endpoint) -> UdpLink:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if endpoint.kind == "udpin":
            sock.bind((endpoint.host, endpoint.port))
            return UdpLink(sock, f"udpin {endpoint.host}:{sock.getsockname()[1]}", None)
        sock.bind(("0.0.0.0", 0))
        return UdpLink(sock, f"udpout {endpoint.host}:{endpoint.port}", (endpoint.host, endpoint.port))
    except OSError as exc:
        sock.close()
        raise LinkError(f"cannot open {endpoint.kind} {endpoint.host}:{endpoint.port}: {exc}") from exc
