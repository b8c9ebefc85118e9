"""Typed decoding: sim_vehicle's own encoders, decoded by link/telemetry, give back the values."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import NedFrame
from icsrl_mav.link.telemetry import SIM_ICAO_BASE, Telemetry
from icsrl_mav.referee import HostileReport
from sim_vehicle import telemetry as tm
from sim_vehicle.config import DEFAULT_HOME
from sim_vehicle.dynamics import KinematicState


def wire(msg: mav.MAVLink_message, system: int = 1) -> mav.MAVLink_message:
    """``msg`` as received: packed by ``system`` and decoded from its bytes."""
    encoder = mav.MAVLink(None, srcSystem=system, srcComponent=1)
    return mav.MAVLink(None).decode(bytearray(msg.pack(encoder)))


def vehicle_heartbeat() -> mav.MAVLink_message:
    return tm.heartbeat(mav.COPTER_MODE_GUIDED, True, True, mav.MAV_STATE_ACTIVE)


def test_adsb_hostiles_decode_to_local_ned_within_the_wire_quantisation() -> None:
    frame = NedFrame(DEFAULT_HOME)
    tel = Telemetry()
    tel.update(wire(vehicle_heartbeat()))
    tel.update(wire(tm.home_position(frame, 0.0)))
    tel.update(wire(tm.local_position_ned(KinematicState(north_m=10.0), 12_000)))
    h = HostileReport(3, 1523.25, -812.5, -11.0, 9.5)
    tel.update(wire(tm.adsb_vehicle(frame, h, 100.0)))
    got = tel.hostiles[SIM_ICAO_BASE + 3]
    assert got.t_s == 12.0, "stamped with the telemetry before it"
    assert got.north_m == pytest.approx(h.north_m, abs=0.02) and got.east_m == pytest.approx(h.east_m, abs=0.02)
    assert math.hypot(got.vn_m_s - h.vn_m_s, got.ve_m_s - h.ve_m_s) < 0.01


def test_own_state_from_local_position_and_from_global_position_about_home() -> None:
    frame = NedFrame(DEFAULT_HOME)
    s = KinematicState(north_m=250.0, east_m=-40.0, down_m=-30.0, vn_m_s=12.0, ve_m_s=-5.0, yaw_rad=0.4)
    local = Telemetry()
    local.update(wire(vehicle_heartbeat()))
    local.update(wire(tm.local_position_ned(s, 5_000)))
    local.update(wire(tm.attitude(s, 5_000)))
    assert local.own is not None and local.own.t_s == 5.0
    assert (local.own.north_m, local.own.east_m, local.own.yaw_rad) == pytest.approx((250.0, -40.0, 0.4), abs=1e-4)
    assert local.down_m == pytest.approx(-30.0, abs=1e-4)
    glob = Telemetry()
    glob.update(wire(vehicle_heartbeat()))
    glob.update(wire(tm.home_position(frame, 0.0)))
    glob.update(wire(tm.global_position_int(frame, s, 5_000)))
    assert glob.own is not None
    assert (glob.own.north_m, glob.own.east_m) == pytest.approx((250.0, -40.0), abs=0.02)
    assert (glob.own.vn_m_s, glob.own.ve_m_s) == pytest.approx((12.0, -5.0), abs=0.01)


def test_ground_stations_and_other_systems_are_not_the_vehicle() -> None:
    tel = Telemetry()
    gcs = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    tel.update(wire(gcs, system=255))
    assert tel.vehicle is None and tel.target_system is None
    tel.update(wire(vehicle_heartbeat(), system=1))
    tel.update(wire(tm.local_position_ned(KinematicState(north_m=5.0), 1_000), system=2))  # another vehicle
    assert tel.vehicle is not None and tel.vehicle.armed and tel.own is None
    named = mav.MAVLink_named_value_float_message(1_000, b"tgt_n_m", 1234.5)
    tel.update(wire(named, system=255))
    assert "tgt_n_m" not in tel.scenario  # only with scenario_sources (fly --threats sim)
    tel.scenario_sources = frozenset({255})
    tel.update(wire(named, system=255))
    assert tel.scenario["tgt_n_m"] == 1234.5
