"""A loopback MAVLink fault proxy: a bad link between a ground station and a vehicle, per frame.

:class:`FaultProxy` listens on ``127.0.0.1`` (a free port) and relays each client to the
vehicle's TCP port over its own upstream connection. Both byte streams are cut into MAVLink
frames by their header (v2: ``0xFD``, payload length, the signature flag; v1: ``0xFE``), so every
fault acts on whole frames:

- ``Faults(loss=, duplicate=, reorder=, delay_s=, jitter_s=)``: random loss, duplication,
  holding a frame back ``reorder_s`` so later ones pass it, and a delay, from a seeded RNG (one
  per connection and direction, so a lockstep run meets the same faults every time);
- ``Faults(drop=...)``: drop every frame a predicate picks (e.g. :func:`named_value` ``ep_t_s``);
  :meth:`FaultProxy.lose` drops only the next ``count`` of them, after ``skip``;
- :meth:`FaultProxy.cut`: reset every connection and reset each new one at once for
  ``duration_s`` (``math.inf``: for good); :meth:`FaultProxy.reset`: reset the connections once.

:class:`UdpFaultProxy` does the same to UDP datagrams (a cut drops everything for its duration).

Faults act on the directions in ``Faults.directions`` (``"down"``: vehicle to ground station,
``"up"``: the other way) and never on the frames ``Faults.spare`` picks: by default the
COMMAND_LONG/COMMAND_ACK exchange, which in lockstep is the simulation's clock (the step request
and its answer) rather than telemetry; a lost answer there is a dropped link
(:class:`~icsrl_mav.link.session.LockstepSession`), not the lossy radio these tests model.
"""

from __future__ import annotations

import contextlib
import heapq
import random
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

HOST = "127.0.0.1"
STX_V2, STX_V1 = 0xFD, 0xFE
SIGNATURE_BYTES = 13
POLL_S = 0.02
"""Longest the relay waits in ``select`` (how soon a cut or a due frame is seen)."""


@dataclass(frozen=True)
class Frame:
    """One MAVLink frame as it crossed the proxy."""

    raw: bytes
    direction: str
    """``down`` (vehicle to ground station) or ``up``."""

    @property
    def msgid(self) -> int:
        r = self.raw
        return r[7] | r[8] << 8 | r[9] << 16 if r[0] == STX_V2 else r[5]

    @property
    def message(self) -> mav.MAVLink_message | None:
        """The decoded message (None if it does not decode)."""
        try:
            return mav.MAVLink(None).decode(bytearray(self.raw))
        except (mav.MAVError, struct.error, ValueError, TypeError, IndexError, KeyError):
            return None


def split_frames(buf: bytearray) -> list[bytes]:
    """Take the complete frames off the front of ``buf`` (bytes before a start marker are dropped;
    an incomplete frame stays in ``buf``)."""
    frames, i = [], 0
    while True:
        while i < len(buf) and buf[i] not in (STX_V2, STX_V1):
            i += 1
        if len(buf) - i < 3:
            break
        signed = buf[i] == STX_V2 and buf[i + 2] & 0x01
        n = (12 if buf[i] == STX_V2 else 8) + buf[i + 1] + (SIGNATURE_BYTES if signed else 0)
        if len(buf) - i < n:
            break
        frames.append(bytes(buf[i : i + n]))
        i += n
    del buf[:i]
    return frames


def named_value(name: str) -> Callable[[Frame], bool]:
    """Picks the NAMED_VALUE_FLOAT frames of ``name`` (e.g. ``ep_t_s``)."""

    def match(frame: Frame) -> bool:
        if frame.msgid != mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return False
        msg = frame.message
        raw = b"" if msg is None else msg.name
        text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
        return text.rstrip("\x00") == name

    return match


def command_exchange(frame: Frame) -> bool:
    """COMMAND_LONG and COMMAND_ACK: the lockstep step exchange and the commands (spared by default)."""
    return frame.msgid in (mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_ACK)


def never(frame: Frame) -> bool:
    return False


@dataclass(frozen=True)
class Faults:
    """What the proxy does to each frame (probabilities per frame; seconds of wall time)."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    """Probability that a frame is held back ``reorder_s`` (the frames behind it pass it)."""
    reorder_s: float = 0.03
    delay_s: float = 0.0
    jitter_s: float = 0.0
    """Each frame is delayed ``delay_s`` plus a uniform draw in [0, jitter_s] (order kept only
    where the draws keep it)."""
    drop: Callable[[Frame], bool] = never
    """Every frame this picks is lost."""
    spare: Callable[[Frame], bool] = command_exchange
    """Frames never faulted (pass :func:`never` to fault every frame)."""
    directions: tuple[str, ...] = ("down", "up")


@dataclass
class FaultStats:
    frames: int = 0
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0
    resets: int = 0
    lost_by_match: int = 0


@dataclass
class _Lose:
    match: Callable[[Frame], bool]
    count: int
    skip: int


@dataclass
class _Pair:
    """One relayed connection: the ground station's side (``client``) and the vehicle's."""

    index: int
    client: socket.socket
    upstream: socket.socket
    reset: bool = False
    queues: dict[str, list[tuple[float, int, bytes]]] = field(default_factory=lambda: {"down": [], "up": []})
    rngs: dict[str, random.Random] = field(default_factory=dict)
    udp: bool = False
    client_addr: tuple[str, int] | None = None
    """UDP: where the ground station spoke from last (None: not heard yet)."""
    upstream_addr: tuple[str, int] | None = None

    def send(self, direction: str, raw: bytes) -> None:
        if not self.udp:
            (self.client if direction == "down" else self.upstream).sendall(raw)
            return
        to = self.client_addr if direction == "down" else self.upstream_addr
        if to is not None:
            (self.client if direction == "down" else self.upstream).sendto(raw, to)


def _reset_socket(sock: socket.socket) -> None:
    """Close with an RST (SO_LINGER 0), as a crashed or rebooted peer does."""
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    with contextlib.suppress(OSError):
        sock.close()


class FaultProxy:
    """Relay ``127.0.0.1:<free port>`` -> ``127.0.0.1:upstream_port`` with :class:`Faults` (changeable
    at any time through :attr:`faults`)."""

    def __init__(self, upstream_port: int, faults: Faults | None = None, seed: int = 0) -> None:
        self.upstream_port = upstream_port
        self.faults = faults or Faults()
        self.seed = seed
        self.stats = FaultStats()
        self.accepted = 0
        self.server = socket.create_server((HOST, 0))
        self.port = self.server.getsockname()[1]
        self._lock = threading.Lock()
        self._pairs: list[_Pair] = []
        self._lose: list[_Lose] = []
        self._cut_until = 0.0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def address(self) -> str:
        return f"tcp:{HOST}:{self.port}"

    # --- faults ---------------------------------------------------------------------------------
    def lose(self, match: Callable[[Frame], bool], count: int = 1, skip: int = 0) -> None:
        """Drop the next ``count`` frames ``match`` picks, after letting ``skip`` of them through."""
        with self._lock:
            self._lose.append(_Lose(match, count, skip))

    def cut(self, duration_s: float) -> None:
        """Reset every connection now; reset new ones at once for ``duration_s`` (inf: for good)."""
        with self._lock:
            self._cut_until = time.monotonic() + duration_s
            for pair in self._pairs:
                pair.reset = True

    def reset(self) -> None:
        """Reset every connection now (new ones are relayed)."""
        with self._lock:
            for pair in self._pairs:
                pair.reset = True

    @property
    def cutting(self) -> bool:
        return time.monotonic() < self._cut_until

    # --- relay ----------------------------------------------------------------------------------
    def __enter__(self) -> FaultProxy:
        thread = threading.Thread(target=self._accept, name="faultproxy", daemon=True)
        thread.start()
        self._threads.append(thread)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self.server.close()
        for thread in self._threads:
            thread.join(timeout=5.0)

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.server], [], [], POLL_S * 5)
                if not ready:
                    continue
                client, _ = self.server.accept()
            except OSError:
                return
            if self.cutting:
                self.stats.resets += 1
                _reset_socket(client)
                continue
            try:
                upstream = socket.create_connection((HOST, self.upstream_port), timeout=5.0)
            except OSError:
                _reset_socket(client)
                continue
            for s in (client, upstream):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                pair = _Pair(self.accepted, client, upstream)
                pair.rngs = {d: random.Random(f"{self.seed}:{pair.index}:{d}") for d in ("down", "up")}
                self._pairs.append(pair)
                self.accepted += 1
            thread = threading.Thread(target=self._relay, args=(pair,), name=f"faultproxy-{pair.index}", daemon=True)
            thread.start()
            self._threads.append(thread)

    def _relay(self, pair: _Pair) -> None:
        bufs = {"up": bytearray(), "down": bytearray()}
        source = {pair.client: "up", pair.upstream: "down"}
        try:
            while not self._stop.is_set() and not pair.reset:
                due = [q[0][0] for q in pair.queues.values() if q]
                wait_s = POLL_S if not due else max(0.0, min(POLL_S, min(due) - time.monotonic()))
                ready, _, _ = select.select(list(source), [], [], wait_s)
                for sock in ready:
                    direction = source[sock]
                    data = sock.recv(65536)
                    if not data:
                        return
                    bufs[direction] += data
                    for raw in split_frames(bufs[direction]):
                        self._route(pair, Frame(raw, direction))
                self._flush(pair)
        except OSError:
            return
        finally:
            with self._lock:
                if pair in self._pairs:
                    self._pairs.remove(pair)
            if pair.reset:
                self.stats.resets += 1
                _reset_socket(pair.client)
                _reset_socket(pair.upstream)
            else:
                for s in (pair.client, pair.upstream):
                    with contextlib.suppress(OSError):
                        s.close()

    def _route(self, pair: _Pair, frame: Frame) -> None:
        f, rng = self.faults, pair.rngs[frame.direction]
        self.stats.frames += 1
        if f.spare(frame):
            self._send(pair, frame.direction, frame.raw)
            return
        if self._lost_by_match(frame):
            return
        if frame.direction not in f.directions:
            self._send(pair, frame.direction, frame.raw)
            return
        if f.drop(frame) or rng.random() < f.loss:
            self.stats.dropped += 1
            return
        copies = 2 if rng.random() < f.duplicate else 1
        self.stats.duplicated += copies - 1
        delay_s = f.delay_s + (rng.uniform(0.0, f.jitter_s) if f.jitter_s else 0.0)
        if rng.random() < f.reorder:
            delay_s += f.reorder_s
        for _ in range(copies):
            if delay_s <= 0.0 and not pair.queues[frame.direction]:
                self._send(pair, frame.direction, frame.raw)
            else:
                self.stats.delayed += 1
                heapq.heappush(pair.queues[frame.direction], (time.monotonic() + delay_s, self.stats.frames, frame.raw))

    def _lost_by_match(self, frame: Frame) -> bool:
        with self._lock:
            for rule in self._lose:
                if rule.count > 0 and rule.match(frame):
                    if rule.skip > 0:
                        rule.skip -= 1
                        return False
                    rule.count -= 1
                    self.stats.lost_by_match += 1
                    return True
        return False

    def _flush(self, pair: _Pair) -> None:
        now = time.monotonic()
        for direction, queue in pair.queues.items():
            while queue and queue[0][0] <= now:
                self._send(pair, direction, heapq.heappop(queue)[2])

    @staticmethod
    def _send(pair: _Pair, direction: str, raw: bytes) -> None:
        pair.send(direction, raw)


class UdpFaultProxy(FaultProxy):
    """The same faults on UDP: the ground station sends to :attr:`port` (``udpout:127.0.0.1:PORT``), the
    vehicle to :attr:`vehicle_port` (its ``udpout`` endpoint); each datagram's frames are faulted one
    by one and forwarded to whoever spoke last on the other side. UDP has no connection: a
    :meth:`cut` drops every datagram both ways for its duration, :meth:`reset` does nothing."""

    def __init__(self, faults: Faults | None = None, seed: int = 0) -> None:
        super().__init__(0, faults, seed)
        self.server.close()
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind((HOST, 0))
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        vehicle.bind((HOST, 0))
        self.port, self.vehicle_port = gcs.getsockname()[1], vehicle.getsockname()[1]
        self._pair = _Pair(0, gcs, vehicle, udp=True)
        self._pair.rngs = {d: random.Random(f"{self.seed}:0:{d}") for d in ("down", "up")}
        self.accepted = 1

    @property
    def address(self) -> str:
        return f"udpout:{HOST}:{self.port}"

    def __enter__(self) -> UdpFaultProxy:
        thread = threading.Thread(target=self._relay_udp, name="faultproxy-udp", daemon=True)
        thread.start()
        self._threads.append(thread)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        for sock in (self._pair.client, self._pair.upstream):
            sock.close()

    def _relay_udp(self) -> None:
        pair = self._pair
        source = {pair.client: "up", pair.upstream: "down"}
        while not self._stop.is_set():
            due = [q[0][0] for q in pair.queues.values() if q]
            wait_s = POLL_S if not due else max(0.0, min(POLL_S, min(due) - time.monotonic()))
            ready, _, _ = select.select(list(source), [], [], wait_s)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65536)
                except OSError:
                    continue
                direction = source[sock]
                if direction == "up":
                    pair.client_addr = addr
                else:
                    pair.upstream_addr = addr
                for raw in split_frames(bytearray(data)):
                    if self.cutting:
                        self.stats.frames += 1
                        self.stats.dropped += 1
                        continue
                    try:
                        self._route(pair, Frame(raw, direction))
                    except OSError:
                        continue
            try:
                self._flush(pair)
            except OSError:
                continue
