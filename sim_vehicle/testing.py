"""Running the vehicle for tests and benchmarks: in a thread, or as a subprocess.

Not used by the vehicle itself; the ground-station side (connections, the lockstep client,
vehicle-time waits) lives in :mod:`icsrl_mav.link`. Both ways of running bind TCP port 0 and
report the port the system gave, so no port is ever probed and then released:

- :class:`SimThread`: a :class:`~sim_vehicle.server.SimServer` in a daemon thread of this
  process (:attr:`SimThread.port`); :func:`lockstep_vehicle` adds a connected
  :class:`~icsrl_mav.link.lockstep.LockstepClient`.
- :class:`VehicleProcess`: ``python -m sim_vehicle`` / ``icsrl sim`` as a child process, the port
  read from its first line (``sim_vehicle: listening on tcp:HOST:PORT``).
"""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from icsrl_mav.errors import LinkError
from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import connect
from sim_vehicle.config import VehicleConfig
from sim_vehicle.links import Endpoint
from sim_vehicle.server import SimServer
from sim_vehicle.vehicle import Vehicle

HOST = "127.0.0.1"
START_TIMEOUT_WALL_S = 30.0
"""How long a child vehicle may take to print its port (interpreter start on a loaded machine)."""
STOP_GRACE_S = 5.0


class SimThread:
    """A vehicle served on ``127.0.0.1:<port the system picked>`` from a daemon thread."""

    def __init__(
        self,
        config: VehicleConfig | None = None,
        lockstep: bool = True,
        speedup: float = 1.0,
        tlog_path: Path | None = None,
        outs: list[Endpoint] | None = None,
        signing_key: bytes | None = None,
        udp_in: list[Endpoint] | None = None,
    ) -> None:
        self.vehicle = Vehicle(config or VehicleConfig(), lockstep=lockstep)
        self.server = SimServer(
            self.vehicle,
            [Endpoint("tcpin", HOST, 0)],
            outs or [],
            speedup=speedup,
            tlog_path=tlog_path,
            signing_key=signing_key,
            udp_in=udp_in,
        )
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self.server.tcp_ports[0]

    @property
    def address(self) -> str:
        """Connection string for a ground station (``tcp:127.0.0.1:PORT``)."""
        return f"tcp:{HOST}:{self.port}"

    def __enter__(self) -> SimThread:
        self.server.open()
        self._thread = threading.Thread(target=self.server.serve, name="sim_vehicle", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.stop()
        if self._thread is not None:
            self._thread.join(timeout=STOP_GRACE_S)
        self.server.close()


@contextmanager
def lockstep_vehicle(
    config: VehicleConfig | None = None, tlog_path: Path | None = None, signing_key: bytes | None = None
) -> Iterator[LockstepClient]:
    """An in-process lockstep vehicle and a connected client (both signing with ``signing_key``,
    if given); both cleaned up on exit."""
    with SimThread(config, lockstep=True, tlog_path=tlog_path, signing_key=signing_key) as sim:
        client = LockstepClient(connect(sim.address, signing_key=signing_key))
        try:
            yield client
        finally:
            client.close()


class VehicleProcess:
    """``python -m sim_vehicle`` (or another launcher) as a subprocess on a TCP port it picks.

    ``argv_prefix`` is the command up to the options, e.g. ``[sys.executable, "-m", "sim_vehicle"]``
    or ``["icsrl", "sim"]``; ``--tcp 127.0.0.1:0`` is added and the port read from its first line.
    """

    def __init__(self, argv_prefix: list[str], *options: str) -> None:
        self.argv = [*argv_prefix, "--tcp", f"{HOST}:0", *options]
        self.proc: subprocess.Popen[str] | None = None
        self.port = 0
        self.output: list[str] = []
        """Everything the vehicle printed (diagnostics for failing tests)."""

    @property
    def address(self) -> str:
        """Connection string for a ground station (``tcp:127.0.0.1:PORT``)."""
        return f"tcp:{HOST}:{self.port}"

    def _drain(self, stdout: object) -> None:
        try:
            for line in stdout:  # type: ignore[attr-defined]
                self.output.append(line)
        except ValueError:  # stdout closed by __exit__
            return

    def __enter__(self) -> VehicleProcess:
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        stdout = self.proc.stdout
        if stdout is None:  # cannot happen with stdout=PIPE; keeps the type checker honest
            raise LinkError(f"{' '.join(self.argv)}: no stdout pipe")
        deadline = time.monotonic() + START_TIMEOUT_WALL_S
        while time.monotonic() < deadline:
            line = stdout.readline()
            if not line:
                break
            self.output.append(line)
            if "listening on tcp:" in line:
                self.port = int(line.rsplit(":", 1)[1])
                # Keep reading its output, so a chatty vehicle never blocks on a full pipe.
                threading.Thread(target=self._drain, args=(stdout,), daemon=True).start()
                return self
        self.__exit__()
        raise LinkError(f"{' '.join(self.argv)} did not report its TCP port; it printed: {''.join(self.output)}")

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None:
            stop_process(self.proc)


def stop_process(proc: subprocess.Popen, grace_s: float = STOP_GRACE_S) -> None:
    """Terminate a child process, kill it if it does not exit within ``grace_s``; close its pipes."""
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
