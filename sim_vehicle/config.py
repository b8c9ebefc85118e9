"""Configuration of the simulated vehicle: one frozen dataclass, CLI flags map onto it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError
from icsrl_mav.geo import GeoPoint
from icsrl_mav.scenario import ScenarioConfig

LOCKSTEP_STEP_CMD = mav.MAV_CMD_USER_1
"""The lockstep step request (31010, see ``docs/sim_vehicle.md``)."""

DEFAULT_HOME = GeoPoint(lat_deg=-35.363262, lon_deg=149.165237, alt_m=584.0)
"""ArduPilot SITL's default home (CMAC, Canberra)."""

DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "GPS_RAW_INT": 5.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "ATTITUDE": 10.0,
    "VFR_HUD": 4.0,
    "HOME_POSITION": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "POSITION_TARGET_LOCAL_NED": 4.0,
    "ADSB_VEHICLE": 1.0,
    "NAMED_VALUE_FLOAT": 1.0,
}
"""Telemetry rates in vehicle time (Hz); ``ADSB_VEHICLE`` is per hostile, ``NAMED_VALUE_FLOAT`` is
the scenario state (one message per value). SET_MESSAGE_INTERVAL changes them."""


@dataclass(frozen=True)
class VehicleConfig:
    """Everything that shapes one simulated vehicle. Times are vehicle time."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    """The world the vehicle flies in (kinematic limits default from it)."""
    seed: int = 0
    """Scenario seed (spawn, hostiles, sensor noise); the ``SIM_SEED`` parameter."""
    home: GeoPoint = DEFAULT_HOME
    """Geodetic home; local NED (0, 0, 0) and the world's friendly start position."""
    system_id: int = 1
    component_id: int = 1
    physics_rate_hz: float = 20.0
    """Integration rate of the multicopter model and of the telemetry scheduler."""
    ready_after_s: float = 1.0
    """Pre-arm checks (GPS/EKF) pass after this much vehicle time."""
    setpoint_timeout_s: float = 1.0
    """``GUID_TIMEOUT``: a velocity/acceleration setpoint older than this means hold position (the PX4
    personality's ``COM_OF_LOSS_T``: offboard loss, then ``COM_OBL_RC_ACT``)."""
    speed_xy_max_m_s: float | None = None
    """Horizontal speed limit; None = the scenario's ``v_max_m_s``."""
    accel_xy_max_m_s2: float | None = None
    """Horizontal acceleration limit (vector norm); None = the scenario's ``lat_acc_max_m_s2``."""
    speed_up_max_m_s: float = 5.0
    speed_down_max_m_s: float = 3.0
    accel_z_max_m_s2: float = 4.0
    yaw_rate_max_deg_s: float = 90.0
    land_speed_m_s: float = 1.5
    rtl_alt_m: float = 15.0
    hostile_alt_m: float = 100.0
    """Altitude above home reported for hostiles in ADSB_VEHICLE (the world is 2-D)."""
    epoch_unix_s: float = 1_700_000_000.0
    """UTC time at vehicle time 0 (SYSTEM_TIME, GPS time); injected, so runs are reproducible."""
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    """Initial telemetry rates (Hz, vehicle time), by message name."""
    autopilot: str = "ardupilot"
    """Personality: ``ardupilot`` (ArduCopter modes) or ``px4`` (PX4 autopilot id and custom-mode
    encoding, OFFBOARD refused without a prior setpoint stream, NAV_TAKEOFF to AMSL altitude)."""
    seed_key: int | None = None
    """If given, the world is seeded with ``SeedSequence([seed, seed_key])``: episode ``seed_key``
    of ``run_episodes(..., seed, batch=1)``, so a lockstep evaluation meets the in-process worlds."""
    velocity_tc_s: float = 0.5
    """``SIM_VEL_TC_S``: time constant of the horizontal velocity loop; 0 flies a velocity setpoint
    at once, without the acceleration limit (the scenario's point mass, for lockstep evaluation)."""
    gcs_failsafe: int = 0
    """``FS_GCS_ENABLE``: 0 off (ArduCopter's default), 1 RTL, 5 LAND, 7 BRAKE when no ground-station
    HEARTBEAT arrived for ``gcs_timeout_s`` while armed (only once one was seen)."""
    gcs_timeout_s: float = 5.0
    """``FS_GCS_TIMEOUT`` (s of vehicle time; ArduCopter's default 5, range 2..120)."""
    airborne_alt_m: float | None = None
    """If given, the vehicle starts armed in GUIDED at this altitude above home, flying the world's
    start velocity (cruise speed along its start heading), with the episode clock running from
    vehicle time 0: the in-process world's start, for lockstep evaluation."""

    def __post_init__(self) -> None:
        checks = [
            (1 <= self.system_id <= 255, f"system_id must be in 1..255, got {self.system_id}"),
            (0 <= self.component_id <= 255, f"component_id must be in 0..255, got {self.component_id}"),
            (self.physics_rate_hz >= 5.0, f"physics_rate_hz must be >= 5, got {self.physics_rate_hz}"),
            (self.ready_after_s >= 0.0, f"ready_after_s must be >= 0, got {self.ready_after_s}"),
            (self.setpoint_timeout_s > 0.0, f"setpoint_timeout_s must be > 0, got {self.setpoint_timeout_s}"),
            (self.land_speed_m_s > 0.0, f"land_speed_m_s must be > 0, got {self.land_speed_m_s}"),
            (
                set(self.rates_hz) <= set(DEFAULT_RATES_HZ),
                f"unknown stream(s) {set(self.rates_hz) - set(DEFAULT_RATES_HZ)}",
            ),
        ]
        checks.append(
            (self.autopilot in ("ardupilot", "px4"), f"autopilot must be ardupilot or px4, got {self.autopilot}")
        )
        checks.append((0.0 <= self.velocity_tc_s <= 5.0, f"velocity_tc_s must be in [0, 5], got {self.velocity_tc_s}"))
        checks.append((self.gcs_failsafe in range(8), f"gcs_failsafe must be in 0..7, got {self.gcs_failsafe}"))
        checks.append(
            (
                math.isfinite(self.gcs_timeout_s) and 2.0 <= self.gcs_timeout_s <= 120.0,
                f"gcs_timeout_s must be in [2, 120], got {self.gcs_timeout_s}",
            )
        )
        alt = self.airborne_alt_m
        checks.append((alt is None or (math.isfinite(alt) and alt > 0), f"airborne_alt_m must be > 0, got {alt}"))
        for value in (self.speed_xy_max_m_s, self.accel_xy_max_m_s2):
            checks.append((value is None or (math.isfinite(value) and value > 0), f"limits must be > 0, got {value}"))
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"VehicleConfig: {message}")

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_rate_hz
