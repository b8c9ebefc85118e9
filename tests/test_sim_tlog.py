"""The vehicle's --tlog is a standard telemetry log: pymavlink's mavlogdump.py reads every frame
back, on vehicle time, and agrees with our own reader frame for frame."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.lockstep import LockstepClient
from icsrl_mav.link.mavlink import connect
from icsrl_mav.link.tlog import decode_tlog
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import SimThread

EPOCH_UNIX_S = 1_750_000_000.0
MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"
FLOWN_S = 5.0


def test_mavlogdump_reads_every_frame_sent_and_received_with_vehicle_timestamps(tmp_path: Path) -> None:
    tlog = tmp_path / "flight.tlog"
    with SimThread(VehicleConfig(epoch_unix_s=EPOCH_UNIX_S), lockstep=True, tlog_path=tlog) as sim:
        fc = LockstepClient(connect(sim.address))
        try:
            fc.step(2)
            assert fc.command(mav.MAV_CMD_DO_SET_MODE, 1, mav.COPTER_MODE_GUIDED).result == mav.MAV_RESULT_ACCEPTED
            assert fc.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
            fc.step(3)
        finally:
            fc.close()
        frames_in, frames_out = sim.server.frames_in, sim.server.frames_out

    out = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), "--format", "json", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    dumped = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert len(dumped) == frames_in + frames_out, (
        f"mavlogdump shows {len(dumped)} messages, the vehicle sent {frames_out} and received {frames_in}"
    )
    by_type = [(d["meta"]["type"], d["data"]) for d in dumped]
    arm = mav.MAV_CMD_COMPONENT_ARM_DISARM
    assert any(t == "COMMAND_LONG" and d["command"] == arm for t, d in by_type), "received arm command missing"
    assert any(t == "COMMAND_ACK" and d["command"] == arm for t, d in by_type), "sent arm ACK missing"
    assert any(t == "HEARTBEAT" and d["custom_mode"] == mav.COPTER_MODE_GUIDED for t, d in by_type), "no GUIDED"

    stamps = [d["meta"]["timestamp"] for d in dumped]
    assert stamps == sorted(stamps), "tlog timestamps go backwards"
    span_s = stamps[-1] - EPOCH_UNIX_S
    assert abs(span_s - FLOWN_S) < 1e-3, f"last tlog timestamp is {span_s:.3f} s of vehicle time, expected {FLOWN_S}"

    ours = [(msg.get_type(), round(t, 6)) for t, msg in decode_tlog(tlog)]
    theirs = [(d["meta"]["type"], round(d["meta"]["timestamp"], 6)) for d in dumped]
    assert ours == theirs, "icsrl_mav.link.tlog and mavlogdump read different logs"
