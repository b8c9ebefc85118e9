"""A ground-station session with one vehicle: time passes, telemetry is decoded, frames are logged.

Two ways for vehicle time to pass behind one interface (:class:`Session`):

- :class:`LockstepSession`: a lockstep vehicle (``sim_vehicle --lockstep``) flies exactly the
  requested vehicle time (:class:`~icsrl_mav.link.lockstep.LockstepClient`); deterministic.
- :class:`RealtimeSession`: any other vehicle (ArduPilot, PX4, ``sim_vehicle`` in real time);
  :meth:`Session.advance` reads telemetry for that long on the wall clock and sends our GCS
  heartbeat once a second. No telemetry for ``telemetry_timeout_s`` marks the link stale
  (:attr:`Session.stale`); the caller stops streaming setpoints then.

A link that fails (reset, closed by the peer, a step that gets no answer) is a dropped link, in
both: :attr:`Session.stale` is set, :attr:`Session.link_drops` counted, and ``advance`` reopens
the connection string with a backoff (0.5, 1, 2, 4, 4, ... s), never raising; the caller decides
when the link is lost for good (``icsrl fly``: ``link_lost_s``). A session made without a
connection string raises :class:`~icsrl_mav.errors.LinkError` instead. Socket errors never
leave this module as anything but :class:`~icsrl_mav.errors.LinkError`.

Every frame received and sent goes through :meth:`Session.log`, into a ``.tlog`` when one is
given (``unix_us`` = wall time of the ground station, as MAVProxy writes them).
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import mavutil
from icsrl_mav.link.params import decode_value, encode_value, uses_bytewise
from icsrl_mav.link.telemetry import Telemetry
from icsrl_mav.link.tlog import TlogWriter

GCS_HEARTBEAT_PERIOD_S = 1.0
TELEMETRY_TIMEOUT_S = 1.0
"""No telemetry for longer than this (wall time) and the link is stale: setpoints stop."""
COMMAND_TIMEOUT_S = 5.0
PARAM_TIMEOUT_S = 2.0
PARAM_TRIES = 3
"""A parameter read is asked up to 3 times, 2 s (wall) apart; a name the vehicle lacks costs 6 s."""
RECONNECT_FIRST_S = 0.5
RECONNECT_MAX_S = 4.0
"""A stale link is reopened after 0.5 s, then 1, 2, 4, 4, ... s (each try waits that long for a HEARTBEAT)."""
PARAM_STEP_S = 0.05
"""Vehicle time a lockstep parameter read takes (one physics tick)."""
SPIN_BEFORE_TICK_S = 0.001
"""A real-time ``advance`` sleeps (``select``) until this long before its tick, then spins: on a busy
machine a process woken at the tick first waits for a core (milliseconds at a load of 6 on 2
cores), one already running sends on time (bench/setpoint_jitter.py --compare)."""


def _param_id(msg: mav.MAVLink_message) -> str:
    raw = msg.param_id
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]


class Session:
    """The common part: telemetry, the tlog, the GCS heartbeat, commands."""

    lockstep = False
    param_tries = PARAM_TRIES

    def __init__(self, conn: mavutil.mavfile, tlog_path: Path | None = None) -> None:
        self.conn = conn
        self.telemetry = Telemetry(check_sequence=True)
        self.tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        self.sent = 0
        self.received = 0
        self.stale = False
        self.link_drops = 0
        self.param_types: dict[str, int] = {}
        """MAV_PARAM_TYPE of each parameter the vehicle has reported, by name."""
        self._next_heartbeat_s = 0.0
        self.mirror: Callable[[mav.MAVLink_message, bool], None] | None = None
        """Called with every frame received (True) and every frame of our own logged (False):
        ``icsrl fly --gcs`` (:class:`~icsrl_mav.link.gcs.GcsForwarder`)."""
        conn.mav.set_send_callback(self._on_send)

    # --- logging ------------------------------------------------------------------------------
    def log(self, msg: mav.MAVLink_message) -> None:
        if self.tlog is not None:
            self.tlog.write(time.time_ns() // 1000, bytes(msg.get_msgbuf()))

    def log_only(self, msg: mav.MAVLink_message) -> None:
        """Pack ``msg`` with our ids and write it to the tlog without sending it (decision records)."""
        msg.pack(self.conn.mav)
        self.log(msg)
        if self.mirror is not None:
            self.mirror(msg, False)

    def _on_send(self, msg: mav.MAVLink_message) -> None:
        self.sent += 1
        self.log(msg)

    def take(self, msg: mav.MAVLink_message) -> None:
        """One received message: logged and decoded."""
        if msg.get_type() == "BAD_DATA":
            return
        self.received += 1
        self.log(msg)
        if self.mirror is not None:
            self.mirror(msg, True)
        self.telemetry.update(msg)

    # --- sending ------------------------------------------------------------------------------
    @property
    def target(self) -> tuple[int, int]:
        v = self.telemetry.vehicle
        return (v.system_id, v.component_id) if v is not None else (1, 1)

    def send(self, msg: mav.MAVLink_message) -> None:
        self.conn.mav.send(msg)

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def command(self, command: int, *params: float) -> mav.MAVLink_message:
        """COMMAND_LONG to the vehicle and its COMMAND_ACK."""
        raise NotImplementedError

    @property
    def bytewise_params(self) -> bool:
        """Integer parameters travel byte-wise (PX4), not cast to float (ArduPilot): :mod:`.params`."""
        v = self.telemetry.vehicle
        return v is not None and uses_bytewise(v.autopilot)

    def param(self, name: str) -> float | None:
        """The vehicle's parameter ``name`` (decoded by its reported type), or None if it has none by
        that name. Its type is remembered in :attr:`param_types` for :meth:`set_param`."""
        for _ in range(self.param_tries):  # a request or its answer may be lost, or wait behind a busy link
            self.conn.mav.param_request_read_send(*self.target, name.encode(), -1)
            answer = self._param_answer(frozenset({name}), PARAM_TIMEOUT_S)
            if answer is not None:
                return self._decoded(answer)
        return None

    def first_param(self, names: tuple[str, ...], within_s: float, tries: int = 2) -> str | None:
        """Ask for all of ``names`` at once (again ``tries`` times within ``within_s``, for a lossy
        link); the first of them the vehicle has, or None. One wait for all, however many names a
        vehicle lacks (PX4 answers nothing for a name it does not have)."""
        wanted = frozenset(names)
        for _ in range(tries):
            for name in names:
                self.conn.mav.param_request_read_send(*self.target, name.encode(), -1)
            found = self._param_answer(wanted, within_s / tries)
            if found is not None:
                self._decoded(found)
                return _param_id(found)
        return None

    def set_param(self, name: str, value: float) -> float | None:
        """PARAM_SET ``name`` to ``value``; returns the value the vehicle echoes in PARAM_VALUE
        (clipped to its range, maybe), None if none came.

        ArduPilot takes every parameter as a REAL32 number. PX4 wants the parameter's own type, an
        integer's bytes in the float field: the type comes from the vehicle (read first if this
        session has not seen it). Raises :class:`~icsrl_mav.errors.ConfigError` for a value the
        type cannot hold.
        """
        param_type = mav.MAV_PARAM_TYPE_REAL32
        if self.bytewise_params:
            if name not in self.param_types and self.param(name) is None:
                return None
            param_type = self.param_types[name]
        field = encode_value(name, value, param_type, self.bytewise_params)
        self.conn.mav.param_set_send(*self.target, name.encode(), field, param_type)
        return self._decoded(self._param_answer(frozenset({name}), PARAM_TIMEOUT_S))

    def _decoded(self, msg: mav.MAVLink_message | None) -> float | None:
        """The value a PARAM_VALUE carries, by its type and the vehicle's encoding; its type remembered."""
        if msg is None:
            return None
        self.param_types[_param_id(msg)] = int(msg.param_type)
        return decode_value(msg.param_value, int(msg.param_type), self.bytewise_params)

    def _param_answer(self, names: frozenset[str], timeout_s: float) -> mav.MAVLink_message | None:
        """The PARAM_VALUE of one of ``names`` that answers a request just sent (None: no answer
        within ``timeout_s`` of wall time, or, in lockstep, in the step the request was sent in).
        Every frame read meanwhile is taken (logged and decoded), none dropped."""
        raise NotImplementedError

    def advance(self, duration_s: float) -> None:
        raise NotImplementedError

    def close(self) -> None:
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None
        self.conn.close()


class Reconnector:
    """When to try reopening a dropped link: after 0.5 s, then 1, 2, 4, 4, ... s (wall time)."""

    def __init__(self) -> None:
        self.backoff_s = RECONNECT_FIRST_S
        self.next_try_wall = 0.0

    def due(self, now: float) -> float | None:
        """The HEARTBEAT wait of a try due now (the try is booked), or None if none is due yet."""
        if now < self.next_try_wall:
            return None
        wait_s = min(self.backoff_s, RECONNECT_MAX_S)
        self.next_try_wall = now + self.backoff_s
        self.backoff_s = min(2.0 * self.backoff_s, RECONNECT_MAX_S)
        return wait_s

    def succeeded(self) -> None:
        self.backoff_s = RECONNECT_FIRST_S
        self.next_try_wall = 0.0


class LockstepSession(Session):
    """Vehicle time moves by step requests; ``advance`` is one step of that length.

    With ``address`` a failed exchange is a dropped link (:attr:`stale`), reopened by
    :meth:`advance` with a backoff; a lockstep vehicle does not move meanwhile.
    """

    lockstep = True
    param_tries = 1  # a lockstep vehicle answers within the step, or has no such parameter

    def __init__(
        self,
        conn: mavutil.mavfile,
        tlog_path: Path | None = None,
        timeout_wall_s: float = 10.0,
        address: str | None = None,
    ) -> None:
        super().__init__(conn, tlog_path)
        self.client = LockstepClient(conn, timeout_wall_s=timeout_wall_s)
        self.address = address
        """Connection string to reopen a dropped link with (None: a failure raises LinkError)."""
        self.reconnects = 0
        self._reconnector = Reconnector()

    def _dropped(self, exc: Exception) -> LinkError:
        """The link failed during an exchange: mark it dropped; the error to raise or swallow."""
        if not self.stale:
            self.stale = True
            self.link_drops += 1
        return exc if isinstance(exc, LinkError) else LinkError(f"link failed: {exc}")

    def command(self, command: int, *params: float) -> mav.MAVLink_message:
        if self.stale:
            raise LinkError("link down (reconnecting)")
        try:
            result = self.client.exchange(command, *params)
        except (LinkError, OSError) as exc:
            raise self._dropped(exc) from exc
        for msg in result.messages:
            self.take(msg)
        return result.messages[-1]

    def _param_answer(self, names: frozenset[str], timeout_s: float) -> mav.MAVLink_message | None:
        if self.stale:
            raise LinkError("link down (reconnecting)")
        try:
            result = self.client.step(1, PARAM_STEP_S)  # the answer precedes the step's ACK
        except (LinkError, OSError) as exc:
            raise self._dropped(exc) from exc
        found = None
        for msg in result.messages:
            self.take(msg)
            if found is None and msg.get_type() == "PARAM_VALUE" and _param_id(msg) in names:
                found = msg
        return found

    def advance(self, duration_s: float) -> None:
        """One step of ``duration_s`` vehicle time; on a dropped link, one reconnection try (or a
        wait of at most ``duration_s`` wall seconds for the next) instead."""
        if self.stale:
            self._reconnect(duration_s)
            return
        if self.telemetry.time_boot_ms >= self._next_heartbeat_ms:
            self.heartbeat()
            self._next_heartbeat_ms = self.telemetry.time_boot_ms + round(1000 * GCS_HEARTBEAT_PERIOD_S)
        try:
            result = self.client.step(1, duration_s)
        except (LinkError, OSError) as exc:
            error = self._dropped(exc)
            if self.address is None:
                raise error from exc
            return
        for msg in result.messages:
            self.take(msg)
        self.telemetry.time_boot_ms = max(self.telemetry.time_boot_ms, result.time_boot_ms)

    _next_heartbeat_ms = 0

    def _reconnect(self, idle_s: float) -> None:
        from icsrl_mav.link.mavlink import connect, signing_key_of

        now = time.monotonic()
        wait_s = None if self.address is None else self._reconnector.due(now)
        if wait_s is None:
            time.sleep(max(0.0, min(idle_s, self._reconnector.next_try_wall - now)))
            return
        assert self.address is not None
        try:
            conn = connect(self.address, wait_heartbeat_s=wait_s, signing_key=signing_key_of(self.conn))
        except LinkError:
            return
        try:
            client = LockstepClient(conn, timeout_wall_s=self.client.timeout_wall_s)
        except LinkError:
            conn.close()
            return
        with contextlib.suppress(OSError):
            self.conn.close()
        self.conn, self.client = conn, client
        self.telemetry.forget_sequences()
        conn.mav.set_send_callback(self._on_send)
        self.reconnects += 1
        self._reconnector.succeeded()
        self.stale = False
        heartbeat = conn.messages.get("HEARTBEAT")
        if heartbeat is not None:
            self.take(heartbeat)


class RealtimeSession(Session):
    """A vehicle on its own clock: telemetry is read for the asked wall time."""

    def __init__(
        self,
        conn: mavutil.mavfile,
        tlog_path: Path | None = None,
        telemetry_timeout_s: float = TELEMETRY_TIMEOUT_S,
        address: str | None = None,
    ) -> None:
        super().__init__(conn, tlog_path)
        self.telemetry_timeout_s = telemetry_timeout_s
        self.last_rx_wall = time.monotonic()
        self.address = address
        """Connection string to reopen a stale link with (None: never reconnect)."""
        self.reconnects = 0
        self._reconnector = Reconnector()

    def _reconnect(self, now: float) -> None:
        """A stale stream link (TCP): reopen it, waiting longer each time (backoff)."""
        if self.address is None or not self.address.startswith(("tcp:", "udpout:")):
            return
        wait_s = self._reconnector.due(now)
        if wait_s is None:
            return
        from icsrl_mav.link.mavlink import connect, signing_key_of

        try:
            conn = connect(self.address, wait_heartbeat_s=wait_s, signing_key=signing_key_of(self.conn))
        except LinkError:
            return
        with contextlib.suppress(OSError):
            self.conn.close()
        self.conn = conn
        self._eof = False
        self.telemetry.forget_sequences()
        conn.mav.set_send_callback(self._on_send)
        self.reconnects += 1
        self._reconnector.succeeded()
        heartbeat = conn.messages.get("HEARTBEAT")
        if heartbeat is not None:
            self.take(heartbeat)
            self.last_rx_wall = time.monotonic()
            self.stale = False

    def _read(
        self, until_wall: float, want: Callable[[mav.MAVLink_message], bool] | None = None
    ) -> mav.MAVLink_message | None:
        """Take every frame that arrives until ``until_wall``; with ``want``, return the first frame
        it accepts as soon as it arrives (None if none came)."""
        while True:
            now = time.monotonic()
            if now - self._last_heartbeat_wall >= GCS_HEARTBEAT_PERIOD_S:
                self.heartbeat()
                self._last_heartbeat_wall = now
            left = until_wall - now
            if left <= 0:
                return None
            try:
                msg = self._recv_one(min(left, 0.05))
            except (OSError, ConnectionError) as exc:
                if self.address is None:
                    raise LinkError(f"link failed: {exc}") from exc
                msg = None  # a broken socket is a stale link: reopened below
            now = time.monotonic()
            if msg is None:
                if now - self.last_rx_wall > self.telemetry_timeout_s and not self.stale:
                    self.stale = True
                    self.link_drops += 1
                if self.stale:
                    self._reconnect(now)
                continue
            if msg.get_type() == "BAD_DATA":
                continue
            self.last_rx_wall = now
            self.stale = False
            self.take(msg)
            if want is not None and want(msg):
                return msg

    _last_heartbeat_wall = 0.0

    def _recv_one(self, wait_s: float) -> mav.MAVLink_message | None:
        """One message within ``wait_s``, or None. A TCP peer that closed is seen here (peek for
        EOF): pymavlink would report it as an empty read on every call, printing each time."""
        sock = getattr(self.conn, "port", None)
        if not isinstance(sock, socket.socket):
            return self.conn.recv_match(blocking=True, timeout=wait_s)
        msg = self.conn.recv_match(blocking=False)  # whatever is already buffered first
        if msg is not None:
            return msg
        if self._eof:
            time.sleep(wait_s)  # nothing to read until the link is reopened
            return None
        ready, _, _ = select.select([sock], [], [], wait_s)
        if not ready:
            return None
        try:
            peek = sock.recv(1, socket.MSG_PEEK)
        except BlockingIOError:
            return None
        if not peek:
            self._eof = True
            return None
        return self.conn.recv_match(blocking=False)

    _eof = False

    def advance(self, duration_s: float) -> None:
        """Read telemetry until the next tick of a fixed-rate schedule ``duration_s`` apart (wall
        time); a loop that fell more than one tick behind restarts the schedule from now."""
        now = time.monotonic()
        deadline = self._next_tick_wall + duration_s
        if not now - duration_s <= deadline - duration_s <= now + duration_s:
            deadline = now + duration_s
        self._next_tick_wall = deadline
        self._read(deadline - SPIN_BEFORE_TICK_S)
        while time.monotonic() < deadline:
            pass

    _next_tick_wall = -1e18

    def _param_answer(self, names: frozenset[str], timeout_s: float) -> mav.MAVLink_message | None:
        def answers(msg: mav.MAVLink_message) -> bool:
            return msg.get_type() == "PARAM_VALUE" and _param_id(msg) in names

        return self._read(time.monotonic() + timeout_s, want=answers)

    def command(self, command: int, *params: float) -> mav.MAVLink_message:
        p = [*params, *[0.0] * (7 - len(params))]

        def acks(msg: mav.MAVLink_message) -> bool:
            return msg.get_type() == "COMMAND_ACK" and msg.command == command

        for confirmation in range(3):  # COMMAND_LONG may be lost on UDP: resend, confirmation + 1
            self.conn.mav.command_long_send(*self.target, command, confirmation, *p)
            ack = self._read(time.monotonic() + COMMAND_TIMEOUT_S / 3, want=acks)
            if ack is not None:
                return ack
        raise LinkError(f"no COMMAND_ACK for command {command} within {COMMAND_TIMEOUT_S} s")
