"""``icsrl fly --gcs``: MAVProxy, a real ground station, sees the hostiles and the decisions.

MAVProxy listens on a loopback UDP port with its ``adsb`` module loaded (tests/gcs_station.py);
``icsrl fly --gcs udpout:...`` flies a real-time ``sim_vehicle`` and forwards the vehicle's frames,
the hostiles (ADSB_VEHICLE) and each decision (NAMED_VALUE_FLOAT). While hostiles are in sight
(fly's progress lines say so) the test asks MAVProxy what it sees. The same check runs against
PX4 SIH in tests/test_autopilots.py.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from gcs_station import MAVPROXY, MavproxyStation, assert_sees_the_mission  # tests/gcs_station.py

from sim_vehicle.testing import VehicleProcess

SIM = [sys.executable, "-m", "sim_vehicle"]
FLY = [sys.executable, "-m", "icsrl_mav", "fly", "--method", "ics"]


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_mavproxy_lists_the_hostiles_as_adsb_contacts_and_the_decisions_as_named_values(tmp_path: Path) -> None:
    summary = tmp_path / "summary.json"
    with (
        MavproxyStation(tmp_path) as gcs,
        VehicleProcess(SIM, "--speedup", "8", "--seed", "3", "--scenario", "contested") as vehicle,
    ):
        fly = subprocess.Popen(
            [*FLY, "--connect", vehicle.address, "--scenario", "contested", "--gcs", gcs.address,
             "--json", str(summary)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        said, asked = [], 0
        assert fly.stdout is not None
        for line in fly.stdout:
            said.append(line)
            if line.startswith("fly: t=") and "hostiles 0" not in line and asked < 3:
                asked += 1  # hostiles in sight: ask MAVProxy what it sees
                gcs.ask_what_it_sees()
        code = fly.wait(60)
    seen = gcs.output()
    assert code in (0, 1) and asked, "".join(said[-20:])
    assert "fly: ground station at udpout:127.0.0.1:" in "".join(said)
    result = json.loads(summary.read_text())
    assert result["gcs"]["forwarded"] > 1000, result["gcs"]
    counts = [int(x.split("total threat count: ")[1].split()[0]) for x in seen.splitlines() if "threat count: " in x]
    assert counts and max(counts) >= 1, seen[-3000:]  # MAVProxy's adsb module holds the contacts
    assert_sees_the_mission(seen)


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_what_the_ground_station_sends_reaches_the_vehicle_only_with_gcs_commands(tmp_path: Path) -> None:
    """MAVProxy's ``mode LOITER`` mid-mission: dropped (and said) without --gcs-commands; with it
    the vehicle leaves GUIDED and the mission ends as aborted."""
    for forward in (False, True):
        folder = tmp_path / ("forward" if forward else "drop")
        folder.mkdir()
        with (
            MavproxyStation(folder) as gcs,
            VehicleProcess(SIM, "--speedup", "8", "--seed", "3") as vehicle,
        ):
            args = [*FLY, "--connect", vehicle.address, "--gcs", gcs.address, "--json", str(folder / "s.json")]
            fly = subprocess.Popen(
                [*args, *(["--gcs-commands"] if forward else [])],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            )  # fmt: skip
            said, asked = [], False
            assert fly.stdout is not None
            for line in fly.stdout:
                said.append(line)
                progress = re.match(r"fly: t=\s*(\d+) s", line)
                if not asked and progress and int(progress.group(1)) >= 20:
                    asked = True  # fly's progress lines come every 10 s of mission time, from wherever it started
                    gcs.ask("mode LOITER")
                if "not forwarded to the vehicle" in line:
                    fly.send_signal(signal.SIGINT)  # seen: the rest of the mission would show nothing new
            fly.wait(60)
        text = "".join(said)
        result = json.loads((folder / "s.json").read_text())
        if forward:
            assert asked, text[-2000:]
            assert result["gcs"]["from_gcs"] > 0 and result["outcome"] != "success", (result, text[-2000:])
        else:
            assert result["gcs"]["dropped_from_gcs"] >= 1 and "not forwarded to the vehicle" in text, text[-2000:]
            assert result["outcome"] in ("interrupted", "success", "shot_down", "timeout", "out_of_area"), result


def test_forwarding_our_own_frames_leaves_them_as_the_session_packed_them() -> None:
    """The forwarder re-packs our frames as the vehicle's for the ground station, on a copy: the
    session decodes the buffer it packed (sim threats' scenario frames are known by our system id;
    when the forwarder re-packed them in place, PX4 + ``--threats sim:SEED`` + ``--gcs`` ended with
    "no target, origin within 5 s")."""
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from icsrl_mav.link.gcs import GcsForwarder

    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.bind(("127.0.0.1", 0))
    station.settimeout(5.0)
    forwarder = GcsForwarder(f"udpout:127.0.0.1:{station.getsockname()[1]}", say=lambda _: None)
    try:
        ours = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        msg = mav.MAVLink_named_value_float_message(1000, b"tgt_n_m", 12.5)
        packed = bytes(msg.pack(ours))
        forwarder.mirror(msg, False)
        assert bytes(msg.get_msgbuf()) == packed and msg.get_srcSystem() == 255
        got = mav.MAVLink(None).decode(bytearray(station.recv(512)))
        assert (got.get_type(), got.name, got.value) == ("NAMED_VALUE_FLOAT", "tgt_n_m", 12.5)
        assert got.get_srcSystem() == 1  # as the vehicle's (none attached: system 1)
    finally:
        forwarder.close()
        station.close()
