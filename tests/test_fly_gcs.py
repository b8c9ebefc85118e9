"""``--gcs``: MAVProxy, a real ground station, sees the hostiles and the decisions of a mission.

MAVProxy listens on a UDP port with its ``adsb`` module loaded; the mission's
:class:`~icsrl_mav.link.gcs.GcsForwarder` sends it the vehicle's frames, the scenario's hostiles as
ADSB_VEHICLE and the decisions as NAMED_VALUE_FLOAT. While hostiles are in sight the test asks
MAVProxy (``adsb status``, ``status ADSB_VEHICLE*``, ``status NAMED_VALUE_FLOAT*``) and reads its answers.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from icsrl_mav.link.gcs import GcsForwarder
from icsrl_mav.methods import get_method
from icsrl_mav.runtime import MissionOptions, fly_mission, open_session
from icsrl_mav.scenario import get_scenario
from sim_vehicle.testing import VehicleProcess

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
SIM = [sys.executable, "-m", "sim_vehicle"]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _say(proc: subprocess.Popen, line: str) -> None:
    assert proc.stdin is not None
    proc.stdin.write(line + "\n")
    proc.stdin.flush()


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_mavproxy_lists_the_hostiles_as_adsb_contacts_and_the_decisions_as_named_values(tmp_path: Path) -> None:
    port = _free_udp_port()
    log = tmp_path / "mavproxy.out"
    with log.open("w") as out:
        mavproxy = subprocess.Popen(
            [MAVPROXY, "--master", f"udpin:127.0.0.1:{port}", "--no-state", "--state-basedir", str(tmp_path),
             "--cmd", "module load adsb"],
            stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
    asked: list[str] = []

    def say(line: str) -> None:
        if line.startswith("fly: t=") and "hostiles 0" not in line and len(asked) < 3:
            asked.append(line)  # hostiles in sight: ask MAVProxy what it sees
            _say(mavproxy, "adsb status")  # its contact count (this MAVProxy cannot print their distances)
            _say(mavproxy, "status ADSB_VEHICLE*")  # one line per contact (ICAO address)
            _say(mavproxy, "status NAMED_VALUE_FLOAT*")  # one line per name (its instance field)

    config = get_scenario("contested")
    try:
        time.sleep(2.0)  # MAVProxy binds its port
        with VehicleProcess(SIM, "--speedup", "8", "--seed", "3", "--scenario", "contested") as vehicle:
            session = open_session(vehicle.address)
            gcs = GcsForwarder(f"udpout:127.0.0.1:{port}", say=say)
            gcs.attach(session)
            try:
                method = get_method("ics").builder()(config, 0)
                result = fly_mission(session, method, MissionOptions(config), say=say, publisher=gcs)
            finally:
                session.close()
                gcs.close()
        time.sleep(1.0)
    finally:
        if mavproxy.poll() is None:
            _say(mavproxy, "exit")
            try:
                mavproxy.wait(10)
            except subprocess.TimeoutExpired:
                mavproxy.kill()
                mavproxy.wait()
    said = log.read_text(errors="replace")
    assert result.decisions > 50 and asked, (result.summary(), said[-2000:])
    assert gcs.forwarded > 1000
    counts = [
        int(line.split("total threat count: ")[1].split()[0])
        for line in said.splitlines()
        if "total threat count: " in line
    ]
    assert counts and max(counts) >= 1, said[-3000:]  # MAVProxy's adsb module holds the contacts
    assert "ADSB_VEHICLE {ICAO_address" in said and "callsign : HOST" in said, said[-3000:]
    for name in ("ics_a", "ics_w", "ics_exp", "ep_t_s"):  # the decisions' and the vehicle's
        assert f"name : {name}," in said, said[-3000:]
