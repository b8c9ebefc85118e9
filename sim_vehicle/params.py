"""The vehicle's parameter set: a few real parameters that take effect when set.

Each personality has its own set (its ``param_specs``, :mod:`sim_vehicle.personality`): the
ArduPilot one (:data:`SPECS`, every value a MAVLink REAL32, as ArduPilot reports them) and the
PX4 one (:data:`PX4_SPECS`: the same but GUID_TIMEOUT, plus PX4's own offboard-loss pair
``COM_OF_LOSS_T`` (FLOAT) and ``COM_OBL_RC_ACT`` (INT32, sent byte-wise: ``sim_vehicle/px4.py``)).
Each parameter has a range; PARAM_SET outside it is clipped to the range (and the clipped value is
echoed in PARAM_VALUE, as ArduPilot does for bounded parameters). The vehicle reads its limits from
here on every physics tick, so a change acts at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.config import VehicleConfig


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAVLink id (<= 16 chars), range, unit and meaning."""

    name: str
    min_value: float
    max_value: float
    unit: str
    doc: str
    param_type: int = mav.MAV_PARAM_TYPE_REAL32
    """MAV_PARAM_TYPE the vehicle reports (and, as PX4, requires in a PARAM_SET)."""


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("ARMING_CHECK", 0.0, 1.0, "", "1: pre-arm checks (GPS/EKF ready, scenario running); 0: none"),
    ParamSpec("GUID_TIMEOUT", 0.1, 30.0, "s", "velocity/acceleration setpoint older than this: hold position"),
    ParamSpec("SIM_SPD_XY_MS", 0.5, 60.0, "m/s", "horizontal speed limit"),
    ParamSpec("SIM_SPD_UP_MS", 0.1, 20.0, "m/s", "climb rate limit"),
    ParamSpec("SIM_SPD_DN_MS", 0.1, 20.0, "m/s", "descent rate limit"),
    ParamSpec("SIM_ACC_XY_MSS", 0.1, 20.0, "m/s/s", "horizontal acceleration limit"),
    ParamSpec("SIM_YAWRATE_DPS", 1.0, 360.0, "deg/s", "yaw rate limit"),
    ParamSpec("SIM_LAND_SPD_MS", 0.1, 10.0, "m/s", "descent rate in LAND and at the end of RTL"),
    ParamSpec("SIM_RTL_ALT_M", 2.0, 500.0, "m", "RTL climbs to at least this altitude above home"),
    ParamSpec("SIM_ADSB_ALT_M", 0.0, 5000.0, "m", "altitude above home reported for hostiles"),
    ParamSpec("SIM_SEED", 0.0, 16_777_215.0, "", "scenario seed; setting it while disarmed starts a new episode"),
    ParamSpec("SIM_VEL_TC_S", 0.0, 5.0, "s", "velocity loop time constant; 0: velocity setpoints flown at once"),
    ParamSpec("FS_GCS_ENABLE", 0.0, 7.0, "", "GCS failsafe: 0 off, 4 and 5 LAND, 7 BRAKE, others RTL (ArduCopter's)"),
    ParamSpec("FS_GCS_TIMEOUT", 2.0, 120.0, "s", "GCS failsafe after this long without a ground-station HEARTBEAT"),
    ParamSpec("SYSID_MYGCS", 1.0, 255.0, "", "system id whose HEARTBEATs count as the ground station's"),
)
"""The ArduPilot personality's parameter set, in PARAM_VALUE index order."""

PX4_SPECS: tuple[ParamSpec, ...] = (
    *(spec for spec in SPECS if spec.name != "GUID_TIMEOUT"),
    ParamSpec("COM_OF_LOSS_T", 0.0, 60.0, "s", "OFFBOARD this long without a setpoint: run COM_OBL_RC_ACT"),
    ParamSpec(
        "COM_OBL_RC_ACT",
        0.0,
        5.0,
        "",
        "offboard loss action: 0 Position, 1 Altitude, 2 Stabilized (all three hold here: no sticks), "
        "3 Return, 4 Land, 5 Hold (PX4's 6 Terminate and 7 Disarm are not simulated)",
        mav.MAV_PARAM_TYPE_INT32,
    ),
)
"""The PX4 personality's parameter set: PX4's offboard-loss pair instead of ArduPilot's GUID_TIMEOUT."""

INTEGER_PARAMS = frozenset({"SIM_SEED", "ARMING_CHECK", "FS_GCS_ENABLE", "SYSID_MYGCS", "COM_OBL_RC_ACT"})
"""Parameters whose values are rounded to whole numbers when set."""


def initial_values(config: VehicleConfig) -> dict[str, float]:
    """Parameter values implied by a vehicle configuration."""
    sc = config.scenario
    return {
        "ARMING_CHECK": 1.0,
        "GUID_TIMEOUT": config.setpoint_timeout_s,
        "SIM_SPD_XY_MS": sc.v_max_m_s if config.speed_xy_max_m_s is None else config.speed_xy_max_m_s,
        "SIM_SPD_UP_MS": config.speed_up_max_m_s,
        "SIM_SPD_DN_MS": config.speed_down_max_m_s,
        "SIM_ACC_XY_MSS": sc.lat_acc_max_m_s2 if config.accel_xy_max_m_s2 is None else config.accel_xy_max_m_s2,
        "SIM_YAWRATE_DPS": config.yaw_rate_max_deg_s,
        "SIM_LAND_SPD_MS": config.land_speed_m_s,
        "SIM_RTL_ALT_M": config.rtl_alt_m,
        "SIM_ADSB_ALT_M": config.hostile_alt_m,
        "SIM_SEED": float(config.seed),
        "SIM_VEL_TC_S": config.velocity_tc_s,
        "FS_GCS_ENABLE": float(config.gcs_failsafe),
        "FS_GCS_TIMEOUT": config.gcs_timeout_s,
        "SYSID_MYGCS": 255.0,
        "COM_OF_LOSS_T": config.setpoint_timeout_s,
        "COM_OBL_RC_ACT": 0.0,
    }


class ParamStore:
    """Current parameter values of one personality's set, by name; values are floats (whole numbers
    for the integer parameters)."""

    def __init__(self, values: dict[str, float], specs: tuple[ParamSpec, ...] = SPECS) -> None:
        self.specs = specs
        self.values = {s.name: float(values[s.name]) for s in specs}
        self._by_name = {s.name: i for i, s in enumerate(specs)}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __len__(self) -> int:
        return len(self.specs)

    def index(self, name: str) -> int | None:
        return self._by_name.get(name)

    def spec(self, name: str) -> ParamSpec | None:
        i = self._by_name.get(name)
        return None if i is None else self.specs[i]

    def name_at(self, index: int) -> str | None:
        return self.specs[index].name if 0 <= index < len(self.specs) else None

    def clipped(self, name: str, value: float) -> float | None:
        """``value`` clipped to the parameter's range; None if ``name`` is unknown or ``value`` not finite."""
        spec = self.spec(name)
        if spec is None or not math.isfinite(value):
            return None
        value = min(max(value, spec.min_value), spec.max_value)
        return float(round(value)) if name in INTEGER_PARAMS else value
