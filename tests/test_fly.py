"""``icsrl fly`` flies whole missions on sim_vehicle over loopback MAVLink, and fails safe.

Every vehicle binds port 0; waits are on the fly process's own output (it prints when the
mission starts) with wall-clock caps, never sleeps.
"""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.mavlink import connect
from sim_vehicle.testing import VehicleProcess, stop_process

SIM = [sys.executable, "-m", "sim_vehicle"]
FLY = [sys.executable, "-m", "icsrl_mav", "fly"]
WALL_CAP_S = 120.0


def fly(*args: str, timeout_s: float = WALL_CAP_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*FLY, *args], capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.parametrize(("seed", "outcome", "code"), [(2, "success", 0), (1, "shot_down", 1)])
def test_fly_completes_a_seeded_mission_on_a_lockstep_sim_vehicle(
    tmp_path: Path, seed: int, outcome: str, code: int
) -> None:
    with VehicleProcess(SIM, "--lockstep", "--seed", str(seed), "--epoch", "1700000000") as vehicle:
        done = fly(
            "--connect",
            vehicle.address,
            "--method",
            "straight",
            "--log",
            str(tmp_path),
            "--json",
            str(tmp_path / "s.json"),
        )
    assert done.returncode == code, done.stdout + done.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["outcome"] == outcome and summary["lockstep"] is True, summary
    lines = (tmp_path / "decisions.jsonl").read_text().splitlines()
    assert len(lines) == summary["decisions"] > 100
    first = json.loads(lines[0])
    assert {"t_s", "own", "hostiles", "command", "expert", "target"} <= set(first)
    assert summary["setpoints_sent"] >= 19 * summary["decisions"], summary  # 20 Hz against 1 Hz decisions
    assert (tmp_path / "flight.tlog").stat().st_size > 100_000
    assert "vehicle left in HOLD" in done.stdout


def _wait_for_line(proc: subprocess.Popen[str], needle: str, wall_cap_s: float) -> list[str]:
    seen: list[str] = []
    deadline = time.monotonic() + wall_cap_s
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if needle in line:
            return seen
    raise AssertionError(f"{needle!r} not printed within {wall_cap_s} s; got {''.join(seen)}")


def _mode_of(address: str) -> tuple[int, bool]:
    conn = connect(address)
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None and hb.get_srcSystem() == 1:
                return hb.custom_mode, bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        raise AssertionError("no vehicle HEARTBEAT within 10 s")
    finally:
        conn.close()


def test_sigterm_leaves_the_vehicle_holding(tmp_path: Path) -> None:
    with VehicleProcess(SIM, "--speedup", "5", "--seed", "2") as vehicle:
        proc = subprocess.Popen(
            [*FLY, "--connect", vehicle.address, "--method", "straight", "--json", str(tmp_path / "s.json")],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            _wait_for_line(proc, "mission started", WALL_CAP_S)
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=30)
        finally:
            stop_process(proc)
        mode, armed = _mode_of(vehicle.address)
    assert proc.returncode == 1, out
    assert "vehicle left in HOLD" in out, out
    assert mode == mav.COPTER_MODE_LOITER and armed, f"vehicle in mode {mode}, armed {armed}: not holding"
    assert json.loads((tmp_path / "s.json").read_text())["outcome"] == "interrupted"


def test_a_killed_link_stops_the_stream_and_exits_3() -> None:
    vehicle = VehicleProcess(SIM, "--speedup", "5", "--seed", "2")
    with vehicle:
        proc = subprocess.Popen(
            [*FLY, "--connect", vehicle.address, "--method", "straight", "--link-lost", "2"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            _wait_for_line(proc, "mission started", WALL_CAP_S)
            assert vehicle.proc is not None
            vehicle.proc.kill()  # the link dies with the vehicle's end of it
            out, _ = proc.communicate(timeout=30)
        finally:
            stop_process(proc)
    assert proc.returncode == 3, out
    assert "link lost" in out or "no telemetry" in out, out


class FakeAutopilot:
    """A peer that only sends HEARTBEATs (a fault we cannot cause with sim_vehicle: a vehicle
    without SIM_* parameters, or another autopilot). It answers nothing else."""

    def __init__(self, autopilot: int, vehicle_type: int) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.autopilot, self.vehicle_type = autopilot, vehicle_type
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self) -> None:
        self.server.settimeout(10.0)
        try:
            client, _ = self.server.accept()
        except OSError:
            return
        encoder = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        encoder.robust_parsing = True
        with client:
            while not self.stopped.is_set():
                hb = encoder.heartbeat_encode(self.vehicle_type, self.autopilot, 0, 0, mav.MAV_STATE_STANDBY)
                try:
                    client.sendall(hb.pack(encoder))
                except OSError:
                    return
                self.stopped.wait(0.2)

    def __enter__(self) -> FakeAutopilot:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stopped.set()
        self.server.close()
        self.thread.join(timeout=5)


def test_the_real_vehicle_guard_refuses_a_vehicle_without_sim_parameters() -> None:
    with FakeAutopilot(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_QUADROTOR) as peer:
        done = fly("--connect", f"tcp:127.0.0.1:{peer.port}", "--method", "straight")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "looks like a real aircraft" in done.stderr and "--allow-real-vehicle" in done.stderr, done.stderr


def test_an_unsupported_autopilot_is_named() -> None:
    with FakeAutopilot(mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_FIXED_WING) as peer:
        done = fly("--connect", f"tcp:127.0.0.1:{peer.port}", "--method", "straight")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "MAV_AUTOPILOT_PX4" in done.stderr and "MAV_TYPE_FIXED_WING" in done.stderr, done.stderr


def test_bad_threats_argument_is_exit_2() -> None:
    done = fly("--connect", "tcp:127.0.0.1:9", "--threats", "sim:x")
    assert done.returncode == 2 and "sim:SEED" in done.stderr, done.stderr


class CuttableRelay:
    """A TCP relay between fly and the vehicle whose link the test can cut (a fault we cannot
    cause otherwise without killing the vehicle). Each new client gets a new upstream link."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.pairs: list[tuple[socket.socket, socket.socket]] = []
        self.accepted = 0
        self.thread = threading.Thread(target=self._accept, daemon=True)

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.server.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.upstream_port))
            self.pairs.append((client, upstream))
            self.accepted += 1
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def cut(self) -> None:
        for client, upstream in self.pairs:
            for s in (client, upstream):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def __enter__(self) -> CuttableRelay:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.close()
        self.cut()


def test_a_cut_link_stops_the_stream_then_reconnects_and_resumes(tmp_path: Path) -> None:
    with VehicleProcess(SIM, "--speedup", "5", "--seed", "2") as vehicle, CuttableRelay(vehicle.port) as relay:
        proc = subprocess.Popen(
            [
                *FLY,
                "--connect",
                f"tcp:127.0.0.1:{relay.port}",
                "--method",
                "straight",
                "--json",
                str(tmp_path / "s.json"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            seen = _wait_for_line(proc, "mission started", WALL_CAP_S)
            relay.cut()
            seen += _wait_for_line(proc, "setpoint stream stopped", 30)
            seen += _wait_for_line(proc, "resuming", 30)
            seen += _wait_for_line(proc, "fly: t=", 30)  # deciding again
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=30)
        finally:
            stop_process(proc)
    out = "".join(seen) + out
    assert proc.returncode == 1 and "vehicle left in HOLD" in out, out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["link_drops"] >= 1 and relay.accepted >= 2, (summary, relay.accepted)
