"""MAVLink links over sockets (the I/O edge): TCP server like ArduPilot SITL, UDP out/in.

Connection strings follow pymavlink's habit: ``tcpin:HOST:PORT`` (also accepted as a plain
``HOST:PORT`` for ``--tcp``), ``udpout:HOST:PORT`` (``udp:HOST:PORT`` is read as udpout, as
MAVProxy's ``--out`` does), ``udpin:HOST:PORT``. Port 0 picks a free port. Host names are
resolved when the endpoint is parsed, so a bad address is refused before anything starts.

- ``udpout``: the socket is *connected* to the peer: the system binds it to the address of the
  interface that reaches the peer (loopback for a loopback peer) and delivers datagrams from
  that peer only; anything else sent to its port is discarded by the kernel.
- ``udpin``: a listening socket that answers whoever spoke last (anyone who can reach the port
  can talk to it: bind it to loopback, or turn signing on).

Every socket is non-blocking, and every link has its own bounded queue of frames: a peer that
stops reading loses its own oldest frames (counted in :attr:`Link.dropped_frames`), never
anyone else's, and never stalls the vehicle. A TCP client's kernel send buffer is kept small
(:data:`TCP_SNDBUF_BYTES`) so the queue, not the kernel, decides what a slow reader gets.
"""

from __future__ import annotations

import socket
from collections import Counter, deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError, LinkError
from sim_vehicle.limits import EVENTS_BURST, EVENTS_PER_S, PARAM_SET_BURST, PARAM_SET_PER_S, RateLimit

MAX_QUEUED_FRAMES = 1000
"""Frames queued per link; beyond this the oldest are dropped (about 5 s of default telemetry)."""
FRAMES_PER_WRITE = 64
READ_BUDGET_BYTES = 4096
"""At most this much is read from one link per poll, so a flooding peer gets its share of the
vehicle's time and no more."""
TCP_SNDBUF_BYTES = 64 * 1024


@dataclass(frozen=True)
class Endpoint:
    kind: str
    """``tcpin``, ``udpout`` or ``udpin``."""
    host: str
    port: int


def parse_endpoint(text: str, default_kind: str, kinds: tuple[str, ...] = ("tcpin", "udpout", "udpin")) -> Endpoint:
    """``[kind:]host:port`` -> Endpoint (host resolved to an IPv4 address); ConfigError otherwise."""
    parts = text.strip().split(":")
    if len(parts) == 2:
        kind, host, port = default_kind, parts[0], parts[1]
    elif len(parts) == 3:
        kind, host, port = parts
    else:
        raise ConfigError(f"link {text!r}: expected [{'|'.join(kinds)}:]HOST:PORT")
    kind = {"udp": "udpout", "tcp": "tcpin"}.get(kind, kind)
    if kind not in kinds:
        raise ConfigError(f"link {text!r}: unsupported kind {kind!r} (here: {', '.join(kinds)})")
    try:
        port_i = int(port)
    except ValueError:
        raise ConfigError(f"link {text!r}: port {port!r} is not a number") from None
    if not 0 <= port_i <= 65535 or (kind == "udpout" and port_i == 0):
        raise ConfigError(f"link {text!r}: bad port {port_i}")
    return Endpoint(kind, resolve_host(host or "127.0.0.1", text), port_i)


def resolve_host(host: str, where: str) -> str:
    """``host`` as a dotted IPv4 address; ConfigError naming ``where`` if it resolves to none."""
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        raise ConfigError(f"link {where!r}: host {host!r} does not resolve to an IPv4 address ({exc})") from None
    return str(infos[0][4][0])


def new_parser() -> mav.MAVLink:
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    return parser


class Link:
    """One peer (or one datagram socket): a parser for its bytes, an encoder (its own sequence
    numbers and signing link id) and a bounded queue of frames to send."""

    def __init__(self, sock: socket.socket, name: str) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.name = name
        self.parser = new_parser()
        self.encoder = mav.MAVLink(None)
        self.channel = -1
        """The vehicle channel of this link (set by the server)."""
        self.queue: deque[bytes] = deque()
        self.partial = b""
        """The unsent rest of the last write (never dropped: the peer has its start)."""
        self.dropped_frames = 0
        self.sent_frames = 0
        self.closed = False
        self.authenticated = False
        """It sent a frame the vehicle accepted (signed with the key, when signing is on)."""
        self.param_sets = RateLimit(PARAM_SET_PER_S, PARAM_SET_BURST)
        self.events = RateLimit(EVENTS_PER_S, EVENTS_BURST)
        """What this link may handle, and cause on the other links (:mod:`sim_vehicle.limits`)."""
        self.limited: Counter[str] = Counter()
        """What of this link the limits dropped, by reason."""
        self.last_limit_warning = -float("inf")
        self.limited_warned = 0
        """Sum of :attr:`limited` when this link was last told."""

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> bytes:
        """Bytes received now (empty if none); marks the link closed when the peer hung up."""
        raise NotImplementedError

    def enqueue(self, frame: bytes) -> None:
        """Queue one frame; a full queue loses its oldest frame (this peer reads too slowly)."""
        self.queue.append(frame)
        if len(self.queue) > MAX_QUEUED_FRAMES:
            self.queue.popleft()
            self.dropped_frames += 1

    def pump(self) -> None:
        """Send what the socket takes now; keep the rest queued."""
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class TcpClientLink(Link):
    def __init__(self, sock: socket.socket, name: str) -> None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, TCP_SNDBUF_BYTES)
        super().__init__(sock, name)

    def read(self) -> bytes:
        try:
            data = self.sock.recv(READ_BUDGET_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self.close()
        return data

    def pump(self) -> None:
        while not self.closed and (self.partial or self.queue):
            if not self.partial:
                n = min(FRAMES_PER_WRITE, len(self.queue))
                self.partial = b"".join(self.queue.popleft() for _ in range(n))
                self.sent_frames += n
            try:
                sent = self.sock.send(self.partial)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.close()
                return
            self.partial = self.partial[sent:]
            if self.partial:
                return  # the kernel buffer is full: the rest waits for the next poll


class UdpLink(Link):
    """``udpout``: a socket connected to one peer; ``udpin``: answers whoever spoke last."""

    def __init__(self, sock: socket.socket, name: str, peer: tuple[str, int] | None) -> None:
        super().__init__(sock, name)
        self.peer = peer
        self.fixed_peer = peer is not None

    def read(self) -> bytes:
        try:
            data, addr = self.sock.recvfrom(READ_BUDGET_BYTES)
        except OSError:  # nothing there, or an ICMP error for an earlier datagram (no listener yet)
            return b""
        if not self.fixed_peer:
            self.peer = addr
        return data

    def pump(self) -> None:
        if self.closed:
            return
        if self.peer is None:
            self.queue.clear()  # a listening link nobody has spoken to yet: nobody to send to
            return
        while self.queue:
            frame = self.queue.popleft()
            try:
                if self.fixed_peer:
                    self.sock.send(frame)
                else:
                    self.sock.sendto(frame, self.peer)
                self.sent_frames += 1
            except (BlockingIOError, InterruptedError):
                self.queue.appendleft(frame)
                return
            except OSError:  # the peer is not listening (ICMP unreachable): the datagram is lost
                self.dropped_frames += 1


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
        # connect(): bound to the interface that routes to the peer, and only its datagrams arrive
        sock.connect((endpoint.host, endpoint.port))
        local = sock.getsockname()
        name = f"udpout {endpoint.host}:{endpoint.port} (from {local[0]}:{local[1]})"
        return UdpLink(sock, name, (endpoint.host, endpoint.port))
    except OSError as exc:
        sock.close()
        raise LinkError(f"cannot open {endpoint.kind} {endpoint.host}:{endpoint.port}: {exc}") from exc
