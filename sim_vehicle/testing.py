"""Client-side helpers for tests and benchmarks: an in-process vehicle and a lockstep client.

Not used by the vehicle itself. ``SimThread`` runs a :class:`SimServer` on a free TCP port in
a background thread; ``LockstepClient`` drives a lockstep vehicle over a real pymavlink TCP
connection: each :meth:`LockstepClient.step` sends the step request and collects everything
the vehicle sent until the step's COMMAND_ACK.
"""

from __future__ import annotations

import os
import select
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil picks MAVLink 2 from this, at import

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from sim_vehicle.config import LOCKSTEP_STEP_CMD, VehicleConfig
from sim_vehicle.links import Endpoint
from sim_vehicle.server import SimServer
from sim_vehicle.vehicle import Vehicle


class SimThread:
    """A vehicle served on ``127.0.0.1:<free port>`` from a daemon thread."""

    def __init__(
        self,
        config: VehicleConfig | None = None,
        lockstep: bool = True,
        speedup: float = 1.0,
        tlog_path: Path | None = None,
        outs: list[Endpoint] | None = None,
    ) -> None:
        self.vehicle = Vehicle(config or VehicleConfig(), lockstep=lockstep)
        self.server = SimServer(
            self.vehicle, [Endpoint("tcpin", "127.0.0.1", 0)], outs or [], speedup=speedup, tlog_path=tlog_path
        )
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self.server.tcp_ports[0]

    def __enter__(self) -> SimThread:
        self.server.open()
        self._thread = threading.Thread(target=self.server.serve, name="sim_vehicle", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.server.close()


def connect(port: int, timeout_wall_s: float = 10.0) -> mavutil.mavfile:
    """pymavlink TCP connection (as a GCS, sysid 255 / compid 190) that has seen a HEARTBEAT."""
    conn = mavutil.mavlink_connection(
        f"tcp:127.0.0.1:{port}", source_system=255, source_component=190, autoreconnect=False
    )
    if conn.wait_heartbeat(timeout=timeout_wall_s) is None:
        conn.close()
        raise LinkError(f"no HEARTBEAT from 127.0.0.1:{port} within {timeout_wall_s} s")
    return conn


@dataclass
class StepResult:
    """What arrived during one lockstep step."""

    time_boot_ms: int
    messages: list[mav.MAVLink_message] = field(default_factory=list)

    def of_type(self, name: str) -> list[mav.MAVLink_message]:
        return [m for m in self.messages if m.get_type() == name]

    def last(self, name: str) -> mav.MAVLink_message | None:
        found = self.of_type(name)
        return found[-1] if found else None


class LockstepClient:
    """Drives a lockstep vehicle; keeps the latest message of each type in :attr:`latest`."""

    def __init__(self, conn: mavutil.mavfile, timeout_wall_s: float = 10.0) -> None:
        self.conn = conn
        self.timeout_wall_s = timeout_wall_s
        self.latest: dict[str, mav.MAVLink_message] = {}
        self.texts: list[str] = []
        self._sock = conn.port
        self._queue: deque[mav.MAVLink_message] = deque()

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
            data = self._sock.recv(1 << 16)
            if not data:
                raise LinkError("vehicle closed the connection")
            self._queue.extend(m for m in (self.conn.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
        msg = self._queue.popleft()
        kind = msg.get_type()
        self.latest[kind] = msg
        if kind == "STATUSTEXT":
            self.texts.append(msg.text)
        return msg

    def command(self, command: int, *params: float) -> mav.MAVLink_message:
        """COMMAND_LONG and its COMMAND_ACK (lockstep: the vehicle answers without a step)."""
        p = [*params, *[0.0] * (7 - len(params))]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        deadline = time.monotonic() + self.timeout_wall_s
        while True:
            msg = self._recv(deadline)
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                return msg

    def step(self, steps: int = 1, step_s: float = 0.0) -> StepResult:
        """Advance ``steps`` x ``step_s`` (0 = the scenario's decision step) and collect the traffic."""
        self.conn.mav.command_long_send(1, 1, LOCKSTEP_STEP_CMD, 0, float(steps), float(step_s), 0, 0, 0, 0, 0)
        deadline = time.monotonic() + self.timeout_wall_s
        result = StepResult(time_boot_ms=0)
        while True:
            msg = self._recv(deadline)
            if msg.get_type() == "COMMAND_ACK" and msg.command == LOCKSTEP_STEP_CMD:
                if msg.result != mav.MAV_RESULT_ACCEPTED:
                    raise LinkError(f"step request refused (MAV_RESULT {msg.result})")
                result.time_boot_ms = msg.result_param2
                return result
            result.messages.append(msg)

    def step_until(
        self, done: Callable[[dict[str, mav.MAVLink_message]], bool], limit_s: float, step_s: float = 0.1
    ) -> float | None:
        """Step ``step_s`` at a time until ``done(latest)``; vehicle seconds it took, None past ``limit_s``.

        ``done`` may index ``latest`` freely: a message not received yet counts as not done."""
        elapsed = 0.0
        while elapsed <= limit_s + 1e-9:
            try:
                finished = done(self.latest)
            except KeyError:  # a message the predicate reads has not arrived yet
                finished = False
            if finished:
                return elapsed
            self.step(1, step_s)
            elapsed += step_s
        return None

    def close(self) -> None:
        self.conn.close()


@contextmanager
def lockstep_vehicle(config: VehicleConfig | None = None, tlog_path: Path | None = None) -> Iterator[LockstepClient]:
    """An in-process lockstep vehicle and a connected client; both cleaned up on exit."""
    with SimThread(config, lockstep=True, tlog_path=tlog_path) as sim:
        client = LockstepClient(connect(sim.port))
        try:
            yield client
        finally:
            client.close()


class VehicleProcess:
    """``python -m sim_vehicle`` (or another launcher) as a subprocess on a free TCP port.

    ``argv_prefix`` is the command up to the options, e.g. ``[sys.executable, "-m", "sim_vehicle"]``
    or ``["icsrl", "sim"]``; ``--tcp 127.0.0.1:0`` is added and the port read from its first line.
    """

    def __init__(self, argv_prefix: list[str], *options: str) -> None:
        self.argv = [*argv_prefix, "--tcp", "127.0.0.1:0", *options]
        self.proc: subprocess.Popen[str] | None = None
        self.port = 0
        self.output: list[str] = []
        """Everything the vehicle printed (diagnostics for failing tests)."""

    def _drain(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                self.output.append(line)
        except ValueError:  # stdout closed by __exit__
            return

    def __enter__(self) -> VehicleProcess:
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        assert self.proc.stdout is not None
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.output.append(line)
            if "listening on tcp:" in line:
                self.port = int(line.rsplit(":", 1)[1])
                # Keep reading its output, so a chatty vehicle never blocks on a full pipe.
                threading.Thread(target=self._drain, daemon=True).start()
                return self
        self.__exit__()
        raise LinkError(f"{' '.join(self.argv)} did not report its TCP port")

    def __exit__(self, *exc: object) -> None:
        if self.proc is None:
            return
        stop_process(self.proc)


def stop_process(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Terminate a child process, kill it if it does not exit within ``grace_s``."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=grace_s)
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


class VehicleClock:
    """Tracks vehicle time from the ``time_boot_ms`` of received telemetry (real-time runs)."""

    def __init__(self) -> None:
        self.time_boot_ms = 0

    def update(self, msg: mav.MAVLink_message) -> None:
        t = getattr(msg, "time_boot_ms", None)
        if t is not None and t > self.time_boot_ms:
            self.time_boot_ms = t

    @property
    def t_s(self) -> float:
        return self.time_boot_ms / 1000.0


def wait_for(
    conn: mavutil.mavfile,
    clock: VehicleClock,
    done: Callable[[mav.MAVLink_message], bool],
    within_vehicle_s: float,
    wall_cap_s: float,
) -> mav.MAVLink_message | None:
    """First message with ``done(msg)`` within ``within_vehicle_s`` of vehicle time (None if not).

    ``wall_cap_s`` only guards against a vehicle that stopped sending altogether.
    """
    start_s = clock.t_s
    wall_deadline = time.monotonic() + wall_cap_s
    while time.monotonic() < wall_deadline:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        clock.update(msg)
        if done(msg):
            return msg
        if clock.t_s - start_s > within_vehicle_s:
            return None
    return None
