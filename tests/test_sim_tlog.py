"""The vehicle's --tlog is a standard telemetry log: pymavlink's mavlogdump.py reads it back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.config import VehicleConfig
from sim_vehicle.harness import LockstepClient, SimThread, connect

EPOCH_UNIX_S = 1_750_000_000.0
MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def test_mavlogdump_reads_every_frame_sent_and_received_with_vehicle_timestamps(tmp_path: Path) -> None:
    tlog = tmp_path / "flight.tlog"
    with SimThread(VehicleConfig(epoch_unix_s=EPOCH_UNIX_S), lockstep=True, tlog_path=tlog) as sim:
        fc = LockstepClient(connect(sim.port))
        try:
            fc.step(2)
            assert fc.command(mav.MAV_CMD_DO_SET_MODE, 1, 4).result == mav.MAV_RESULT_ACCEPTED
            assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
            fc.step(3)
        finally:
            fc.close()
        frames_in, frames_out = sim.server.frames_in, sim.server.frames_out

    out = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    # mavlogdump prints "YYYY-MM-DD HH:MM:SS.ss: TYPE {fields}" per message
    lines = [ln.split(": ", 1)[1] for ln in out.splitlines() if ": " in ln]
    assert len(lines) == frames_in + frames_out, (
        f"mavlogdump shows {len(lines)} messages, the vehicle sent {frames_out} and received {frames_in}"
    )
    assert any(ln.startswith("COMMAND_LONG") and "command : 400" in ln for ln in lines), "received arm command missing"
    assert any(ln.startswith("COMMAND_ACK") and "command : 400" in ln for ln in lines), "sent arm ACK missing"
    assert any(ln.startswith("HEARTBEAT") and "custom_mode : 4" in ln for ln in lines), "GUIDED heartbeat missing"

    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    stamps = []
    while (msg := log.recv_msg()) is not None:
        stamps.append(msg._timestamp)
    assert stamps == sorted(stamps), "tlog timestamps go backwards"
    span_s = stamps[-1] - EPOCH_UNIX_S
    assert abs(span_s - 5.0) < 1e-3, f"last tlog timestamp is {span_s:.3f} s of vehicle time, expected 5.000 s"
