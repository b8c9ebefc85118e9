"""ArduCopter's GCS failsafe (FS_GCS_ENABLE / FS_GCS_TIMEOUT), off by default as in ArduCopter:
once a ground station's HEARTBEAT was seen, losing it for longer than the timeout while armed
switches to RTL, LAND or BRAKE; a HEARTBEAT clears it. Driven message by message, in vehicle time."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.config import VehicleConfig
from sim_vehicle.vehicle import BRAKE, GUIDED, LAND, RTL, Vehicle

TIMEOUT_S = 3.0


class Gcs:
    def __init__(self, config: VehicleConfig, sysid: int = 255) -> None:
        self.v = Vehicle(config, lockstep=True)
        self.enc = mav.MAVLink(None, sysid, 190)

    def send(self, msg: mav.MAVLink_message) -> None:
        self.v.handle(self.enc.decode(bytearray(msg.pack(self.enc))))

    def heartbeat(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def command(self, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p))

    def fly(self, seconds: float, heartbeat_every_s: float | None = None) -> None:
        """Fly ``seconds`` of vehicle time, sending our HEARTBEAT every ``heartbeat_every_s`` (None: never)."""
        step = heartbeat_every_s or seconds
        flown = 0.0
        while flown < seconds - 1e-9:
            self.v.advance(step)
            flown += step
            if heartbeat_every_s is not None:
                self.heartbeat()

    def texts(self) -> list[str]:
        return [m.text for m in self.v.outbox if m.get_type() == "STATUSTEXT"]

    def airborne(self) -> None:
        self.heartbeat()
        self.fly(1.5, heartbeat_every_s=0.5)
        self.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
        self.fly(6.0, heartbeat_every_s=0.5)
        assert self.v.armed and self.v.mode == GUIDED and -self.v.state.down_m > 9.0, "takeoff failed"


@pytest.mark.parametrize(("action", "mode"), [(1, RTL), (3, RTL), (4, LAND), (5, LAND), (7, BRAKE)])
def test_losing_the_ground_station_heartbeat_while_flying_switches_to_rtl_or_land(action: int, mode: int) -> None:
    g = Gcs(VehicleConfig(gcs_failsafe=action, gcs_timeout_s=TIMEOUT_S))
    g.airborne()
    g.fly(TIMEOUT_S - 0.5)
    assert g.v.mode == GUIDED, f"failsafe after {TIMEOUT_S - 0.5} s, before its {TIMEOUT_S} s timeout"
    g.fly(1.0)
    assert g.v.mode == mode, f"mode {g.v.mode} {TIMEOUT_S + 0.5} s after the last GCS HEARTBEAT, expected {mode}"
    assert any("GCS Failsafe" in t for t in g.texts()), g.texts()
    g.heartbeat()
    assert any("GCS Failsafe Cleared" in t for t in g.texts()), g.texts()
    assert g.v.mode == mode, "the mode must stay what the failsafe chose after the link returns (ArduCopter)"


def test_the_gcs_failsafe_is_off_by_default_as_in_arducopter() -> None:
    g = Gcs(VehicleConfig())
    assert g.v.params["FS_GCS_ENABLE"] == 0 and g.v.params["FS_GCS_TIMEOUT"] == 5.0
    g.airborne()
    g.fly(30.0)
    assert g.v.mode == GUIDED and g.v.armed, "the vehicle left GUIDED without FS_GCS_ENABLE"


def test_heartbeats_from_another_system_do_not_keep_the_link_alive() -> None:
    g = Gcs(VehicleConfig(gcs_failsafe=1, gcs_timeout_s=TIMEOUT_S))
    g.airborne()
    stranger = mav.MAVLink(None, 42, 190)  # not SYSID_MYGCS (255)
    for _ in range(10):
        g.v.advance(0.5)
        msg = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        g.v.handle(stranger.decode(bytearray(msg.pack(stranger))))
    assert g.v.mode == RTL, "another system's HEARTBEATs held off the GCS failsafe"


def test_no_failsafe_before_a_ground_station_was_ever_seen() -> None:
    """As ArduCopter: a vehicle flown without a ground station (a script over a radio that sends
    no HEARTBEAT) is not sent home for it."""
    g = Gcs(VehicleConfig(gcs_failsafe=1, gcs_timeout_s=TIMEOUT_S))
    g.v.advance(1.5)
    g.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    g.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    g.v.advance(20.0)
    assert g.v.mode == GUIDED, "GCS failsafe without any ground-station HEARTBEAT ever seen"


def test_fs_gcs_enable_can_be_set_as_a_parameter() -> None:
    g = Gcs(VehicleConfig(gcs_timeout_s=TIMEOUT_S))
    g.airborne()
    g.send(mav.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 5.0, mav.MAV_PARAM_TYPE_REAL32))
    g.fly(TIMEOUT_S + 1.0)
    assert g.v.mode == LAND, "FS_GCS_ENABLE = 5 set by PARAM_SET did not land on losing the link"
