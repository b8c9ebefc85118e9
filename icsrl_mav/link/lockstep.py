"""Client of a lockstep vehicle: vehicle time moves only when this client asks.

The protocol (``docs/sim_vehicle.md``): ``COMMAND_LONG(MAV_CMD_USER_1, param1 = steps,
param2 = step length s)`` makes the vehicle fly that long and answer with a COMMAND_ACK whose
``result_param2`` is ``time_boot_ms`` after the step; everything it sent for the step precedes
the ACK. :meth:`LockstepClient.step` is therefore one complete, deterministic step, and every
wait is counted in vehicle time (:meth:`LockstepClient.step_until`). Wall time appears only as a
cap on a vehicle that stopped answering.
"""

from __future__ import annotations

import select
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mavlink import mavutil

LOCKSTEP_STEP_CMD = mav.MAV_CMD_USER_1
"""The step request's command id."""
READ_CHUNK_BYTES = 1 << 16
STEP_TOLERANCE_S = 1e-9


@dataclass
class StepResult:
    """What arrived during one lockstep step, and the vehicle time it ended at."""

    time_boot_ms: int
    messages: list[mav.MAVLink_message] = field(default_factory=list)

    def of_type(self, name: str) -> list[mav.MAVLink_message]:
        return [m for m in self.messages if m.get_type() == name]

    def last(self, name: str) -> mav.MAVLink_message | None:
        found = self.of_type(name)
        return found[-1] if found else None


class LockstepClient:
    """Drives a lockstep vehicle over a stream connection (``tcp:HOST:PORT``).

    Keeps the latest message of each type in :attr:`latest` and every STATUSTEXT in
    :attr:`texts`. ``timeout_wall_s`` caps the wall time one command or step may take.
    """

    def __init__(
        self,
        conn: mavutil.mavfile,
        timeout_wall_s: float = 10.0,
        target_system: int = 1,
        target_component: int = 1,
    ) -> None:
        self.conn = conn
        self.timeout_wall_s = timeout_wall_s
        self.target = (target_system, target_component)
        self.latest: dict[str, mav.MAVLink_message] = {}
        self.texts: list[str] = []
        self.time_boot_ms = 0
        """Vehicle time after the last step."""
        if not hasattr(conn.port, "recv"):  # a tcpin link before its client, a serial port, a log
            raise LinkError(f"LockstepClient needs a connected socket link (tcp:HOST:PORT), not {conn.address!r}")
        self._sock = conn.port
        self._queue: deque[mav.MAVLink_message] = deque()

    @property
    def t_s(self) -> float:
        return self.time_boot_ms / 1000.0

    def _recv(self, deadline: float) -> mav.MAVLink_message:
        """Next message. Reads the socket in large chunks and parses them in one go: mavutil's
        ``recv_match`` reads a TCP stream a few bytes at a time, which costs more than the
        vehicle's whole physics step."""
        while not self._queue:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"no answer within {self.timeout_wall_s} s wall time")
            ready, _, _ = select.select([self._sock], [], [], min(left, 0.5))
            if not ready:
                continue
            data = self._sock.recv(READ_CHUNK_BYTES)
            if not data:
                raise LinkError("vehicle closed the connection")
            parsed = self.conn.mav.parse_buffer(data) or []
            self._queue.extend(m for m in parsed if m.get_type() != "BAD_DATA")
        msg = self._queue.popleft()
        kind = msg.get_type()
        self.latest[kind] = msg
        if kind == "STATUSTEXT":
            self.texts.append(msg.text)
        return msg

    def send(self, msg: mav.MAVLink_message) -> None:
        """Send one message (it applies during the next step)."""
        self.conn.mav.send(msg)

    def command(self, command: int, *params: float) -> mav.MAVLink_message:
        """COMMAND_LONG and its COMMAND_ACK (the vehicle answers without a step)."""
        p = [*params, *[0.0] * (7 - len(params))]
        self.conn.mav.command_long_send(*self.target, command, 0, *p)
        deadline = time.monotonic() + self.timeout_wall_s
        while True:
            msg = self._recv(deadline)
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                return msg

    def exchange(self, command: int, *params: float) -> StepResult:
        """COMMAND_LONG answered without a step (REQUEST_MESSAGE, PARAM reads by command, ...):
        every message that arrived before its COMMAND_ACK, the ACK last; ``time_boot_ms`` unchanged."""
        p = [*params, *[0.0] * (7 - len(params))]
        self.conn.mav.command_long_send(*self.target, command, 0, *p)
        deadline = time.monotonic() + self.timeout_wall_s
        result = StepResult(time_boot_ms=self.time_boot_ms)
        while True:
            msg = self._recv(deadline)
            result.messages.append(msg)
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                return result

    def step(self, steps: int = 1, step_s: float = 0.0) -> StepResult:
        """Advance ``steps`` x ``step_s`` (0 = the scenario's decision step) and collect the traffic."""
        self.conn.mav.command_long_send(*self.target, LOCKSTEP_STEP_CMD, 0, float(steps), float(step_s), 0, 0, 0, 0, 0)
        deadline = time.monotonic() + self.timeout_wall_s
        result = StepResult(time_boot_ms=0)
        while True:
            msg = self._recv(deadline)
            if msg.get_type() == "COMMAND_ACK" and msg.command == LOCKSTEP_STEP_CMD:
                if msg.result != mav.MAV_RESULT_ACCEPTED:
                    raise LinkError(f"step request refused (MAV_RESULT {msg.result})")
                result.time_boot_ms = self.time_boot_ms = msg.result_param2
                return result
            result.messages.append(msg)

    def step_until(
        self, done: Callable[[dict[str, mav.MAVLink_message]], bool], limit_s: float, step_s: float = 0.1
    ) -> float | None:
        """Step ``step_s`` at a time until ``done(latest)``: the vehicle seconds it took, or None once
        ``limit_s`` of vehicle time has been flown without it.

        ``done`` is checked before the first step and after each one; it may index ``latest``
        freely: a message not received yet counts as not done."""
        elapsed = 0.0
        while True:
            try:
                finished = done(self.latest)
            except KeyError:  # a message the predicate reads has not arrived yet
                finished = False
            if finished:
                return elapsed
            if elapsed >= limit_s - STEP_TOLERANCE_S:
                return None
            self.step(1, step_s)
            elapsed += step_s

    def close(self) -> None:
        self.conn.close()
