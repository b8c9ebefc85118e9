"""MAVProxy as the ground station of ``--gcs`` tests: listening on a free loopback UDP port, asked
through its stdin, its answers read from its output (``tests/test_fly_gcs.py``,
``tests/test_autopilots.py``)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class MavproxyStation:
    """``mavproxy.py --master udpin:127.0.0.1:PORT`` with its ``adsb`` module; ``address`` is what
    ``--gcs`` is given (``udpout:127.0.0.1:PORT``)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.port = _free_udp_port()
        self.log = folder / "mavproxy.out"
        self.proc: subprocess.Popen[str] | None = None

    @property
    def address(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def __enter__(self) -> MavproxyStation:
        assert MAVPROXY is not None, "mavproxy.py not installed"
        with self.log.open("w") as out:
            self.proc = subprocess.Popen(
                [MAVPROXY, "--master", f"udpin:127.0.0.1:{self.port}", "--no-state", "--state-basedir",
                 str(self.folder), "--cmd", "module load adsb"],
                stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True, cwd=self.folder,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )  # fmt: skip
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and "Waiting for heartbeat" not in self.output():
            time.sleep(0.1)  # its port is bound once it waits
        return self

    def ask(self, *lines: str) -> None:
        assert self.proc is not None and self.proc.stdin is not None
        for line in lines:
            self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def ask_what_it_sees(self) -> None:
        """Its ADSB contacts (count; one line per ICAO address) and its named values (one line per name)."""
        self.ask("adsb status", "status ADSB_VEHICLE*", "status NAMED_VALUE_FLOAT*")

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def __exit__(self, *exc: object) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def assert_sees_the_mission(
    said: str, names: tuple[str, ...] = ("ics_a", "ics_w", "ics_exp", "ep_t_s"), *, hostiles: bool = True
) -> None:
    """MAVProxy listed the named values ``names`` and, if the mission's sensor saw ``hostiles``,
    ADSB contacts (the hostiles), else none."""
    contacts = "ADSB_VEHICLE {ICAO_address" in said and "callsign : HOST" in said
    assert contacts == hostiles, f"ADSB contacts listed: {contacts}, hostiles seen: {hostiles}\n{said[-3000:]}"
    for name in names:
        assert f"name : {name}," in said, said[-3000:]
