"""MAVProxy, run from a script on stdin, flies the vehicle and its UDP output shows the flight."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.clock import VehicleClock, wait_for
from icsrl_mav.link.mavlink import connect, local_port
from sim_vehicle.testing import VehicleProcess, stop_process

SPEEDUP = 5.0
GUIDED = mav.COPTER_MODE_GUIDED
TAKEOFF_ALT_M = 30.0
CLIMB_S = 15.0  # 30 m at the 5 m/s climb limit is 6 s
REACT_S = 100.0
"""Vehicle seconds MAVProxy may take to act on a stdin line. MAVProxy reads its stdin on wall
time, so this is generous (20 s of wall time at x5); it usually acts within a second."""
WALL_CAP_S = 60.0
"""Safety cap on each wait (a vehicle or MAVProxy that stopped); the limits are vehicle time."""
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")


def _say(proc: subprocess.Popen, line: str) -> None:
    assert proc.stdin is not None
    proc.stdin.write(line + "\n")
    proc.stdin.flush()


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_mavproxy_sets_guided_arms_and_takes_off_and_telemetry_shows_it(tmp_path: Path) -> None:
    gcs = connect("udpin:127.0.0.1:0", source_system=254, wait_heartbeat_s=None)
    gcs_port = local_port(gcs)
    clock = VehicleClock()
    mavproxy_log = tmp_path / "mavproxy.out"
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--speedup", str(SPEEDUP)) as vehicle:
        with mavproxy_log.open("w") as log:
            proxy = subprocess.Popen(
                [
                    MAVPROXY,
                    "--master",
                    f"tcp:127.0.0.1:{vehicle.port}",
                    "--out",
                    f"udp:127.0.0.1:{gcs_port}",
                    "--no-state",
                    "--state-basedir",
                    str(tmp_path),
                ],
                stdin=subprocess.PIPE,
                stdout=log,
                stderr=subprocess.STDOUT,
                text=True,
                cwd=tmp_path,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        try:
            hb = wait_for(gcs, clock, lambda m: m.get_type() == "HEARTBEAT", within_vehicle_s=60, wall_cap_s=WALL_CAP_S)
            assert hb is not None, f"no HEARTBEAT forwarded by MAVProxy; its output:\n{mavproxy_log.read_text()}"
            ready = wait_for(
                gcs,
                clock,
                lambda m: (
                    m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
                ),
                within_vehicle_s=10,
                wall_cap_s=WALL_CAP_S,
            )
            assert ready is not None, "pre-arm checks not reported as passed within 10 s of vehicle time"

            _say(proxy, "mode GUIDED")
            guided = wait_for(
                gcs,
                clock,
                lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == GUIDED,
                within_vehicle_s=REACT_S,
                wall_cap_s=WALL_CAP_S,
            )
            assert guided is not None, f"mode not GUIDED within {REACT_S} s:\n{mavproxy_log.read_text()}"

            _say(proxy, "arm throttle")
            armed = wait_for(
                gcs,
                clock,
                lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED,
                within_vehicle_s=REACT_S,
                wall_cap_s=WALL_CAP_S,
            )
            assert armed is not None, f"not armed within {REACT_S} s:\n{mavproxy_log.read_text()}"

            _say(proxy, f"takeoff {TAKEOFF_ALT_M:g}")
            climbed = wait_for(
                gcs,
                clock,
                lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt >= (TAKEOFF_ALT_M - 1) * 1000,
                within_vehicle_s=REACT_S + CLIMB_S,
                wall_cap_s=WALL_CAP_S,
            )
            last = gcs.messages.get("GLOBAL_POSITION_INT")
            alt_m = last.relative_alt / 1000 if last is not None else float("nan")
            assert climbed is not None, (
                f"altitude {alt_m:.1f} m after {REACT_S + CLIMB_S} s (expected >= {TAKEOFF_ALT_M - 1:g} m)"
            )
            in_air = wait_for(
                gcs,
                clock,
                lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == mav.MAV_LANDED_STATE_IN_AIR,
                within_vehicle_s=5,
                wall_cap_s=WALL_CAP_S,
            )
            assert in_air is not None, "EXTENDED_SYS_STATE does not report IN_AIR after the climb"
            stop_process(proxy)
            out = mavproxy_log.read_text()
            for expected in ("DO_SET_MODE: ACCEPTED", "COMPONENT_ARM_DISARM: ACCEPTED", "NAV_TAKEOFF: ACCEPTED"):
                assert expected in out, f"MAVProxy did not print {expected!r}:\n{out}"
            assert "fence breach" not in out, "MAVProxy reports a fence breach (SYS_STATUS geofence bit)"
        finally:
            stop_process(proxy)
            gcs.close()
