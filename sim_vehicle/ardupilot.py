"""The ArduPilot personality: ArduCopter's mode numbers, take-off and parameters (every value REAL32).

The vehicle's internal modes are ArduCopter's (:mod:`sim_vehicle.vehicle`), so this personality
passes them through; see :mod:`sim_vehicle.personality` for what the PX4 one does instead.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.params import SPECS, ParamSpec
from sim_vehicle.personality import Airframe
from sim_vehicle.setpoints import Decoded

MAX_TAKEOFF_ALT_M = 1000.0


class ArduPilot:
    """ArduCopter on the wire (an :class:`~sim_vehicle.personality.Autopilot`)."""

    param_specs: tuple[ParamSpec, ...] = SPECS
    setpoint_timeout_param = "GUID_TIMEOUT"

    def __init__(self, vehicle: Airframe) -> None:
        self.vehicle = vehicle

    def heartbeat_mode(self) -> tuple[int, int]:
        return self.vehicle.mode, mav.MAV_AUTOPILOT_ARDUPILOTMEGA

    def set_custom_mode(self, custom_mode: int) -> int:
        return mav.MAV_RESULT_ACCEPTED if self.vehicle.set_mode(custom_mode) else mav.MAV_RESULT_FAILED

    def set_mode_command(self, p: tuple[float, ...]) -> int:
        return self.set_custom_mode(int(p[1]))

    def admits_setpoint(self, decoded: Decoded) -> bool:
        return True  # the vehicle ignores it unless flying in GUIDED, as ArduCopter

    def setpoint_lost(self) -> None:
        self.vehicle.text(mav.MAV_SEVERITY_WARNING, "Guided: setpoint timeout, holding position")

    def takeoff(self, p: tuple[float, ...]) -> int:
        """NAV_TAKEOFF: param7 m above home, in GUIDED, armed and on the ground."""
        v, alt = self.vehicle, p[6]
        if v.mode != mav.COPTER_MODE_GUIDED or not v.armed:
            v.text(mav.MAV_SEVERITY_WARNING, "Takeoff: needs GUIDED and armed")
            return mav.MAV_RESULT_FAILED
        if not math.isfinite(alt) or alt <= 0.0 or alt > MAX_TAKEOFF_ALT_M:
            return mav.MAV_RESULT_DENIED
        if not v.landed:
            return mav.MAV_RESULT_FAILED  # ArduCopter refuses a takeoff when already flying
        return v.begin_takeoff(alt)

    def takeoff_reached(self) -> None:
        pass  # ArduCopter stays in GUIDED, holding the take-off altitude

    def param_field(self, param_type: int, value: float) -> float:
        return value

    def param_set_value(self, name: str, spec: ParamSpec | None, msg: mav.MAVLink_message) -> float | None:
        return float(msg.param_value)
