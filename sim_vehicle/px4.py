"""The PX4 personality: PX4's autopilot id and custom-mode encoding over the same vehicle.

PX4 packs its mode into HEARTBEAT ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``
(``px4_custom_mode.h``); DO_SET_MODE carries the main mode in param2 and the sub mode in param3.
The vehicle keeps flying its ArduCopter-like internal modes; this module maps them
(:class:`Px4`, the personality, an :class:`~sim_vehicle.personality.Autopilot`):

| PX4 mode | main / sub | internal |
| --- | --- | --- |
| POSCTL | 3 / 0 | STABILIZE (start mode: holds where it stops) |
| AUTO.TAKEOFF | 4 / 2 | GUIDED with a take-off target, then AUTO.LOITER |
| AUTO.LOITER | 4 / 3 | LOITER |
| AUTO.RTL | 4 / 5 | RTL |
| AUTO.LAND | 4 / 6 | LAND |
| OFFBOARD | 6 / 0 | GUIDED |

OFFBOARD is refused unless setpoints have been streaming above 2 Hz for at least 1 s
(``OFFBOARD_STREAM_S``), as PX4 requires; setpoints outside OFFBOARD only feed that stream.
In OFFBOARD, no setpoint for ``COM_OF_LOSS_T`` is PX4's offboard loss: the vehicle switches to
the mode ``COM_OBL_RC_ACT`` names (:data:`OBL_RC_ACT_MODES`).

Parameters as PX4's MAVLink parameter server has them (``mavlink_parameters.cpp``): an INT32
parameter travels *byte-wise*, its four bytes copied into the float ``param_value`` field
(:func:`int32_to_field`, :func:`field_to_int32`), and a PARAM_SET whose ``param_type`` is not the
parameter's own is refused with ``[pm] param types mismatch param: NAME`` and no PARAM_VALUE.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.params import PX4_SPECS, ParamSpec
from sim_vehicle.personality import Airframe
from sim_vehicle.setpoints import Decoded

POSCTL, AUTO, OFFBOARD = 3, 4, 6
SUB_NONE, SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND = 0, 2, 3, 5, 6
OFFBOARD_STREAM_S = 1.0
"""How long setpoints must have been streaming before OFFBOARD is accepted."""
OFFBOARD_MAX_GAP_S = 0.5
"""A longer gap between setpoints restarts the stream (PX4 wants more than 2 Hz)."""

TO_INTERNAL = {
    (POSCTL, SUB_NONE): mav.COPTER_MODE_STABILIZE,
    (AUTO, SUB_LOITER): mav.COPTER_MODE_LOITER,
    (AUTO, SUB_RTL): mav.COPTER_MODE_RTL,
    (AUTO, SUB_LAND): mav.COPTER_MODE_LAND,
    (OFFBOARD, SUB_NONE): mav.COPTER_MODE_GUIDED,
}
FROM_INTERNAL = {v: k for k, v in TO_INTERNAL.items()} | {mav.COPTER_MODE_BRAKE: (AUTO, SUB_LOITER)}
NAMES = {
    (POSCTL, SUB_NONE): "POSCTL",
    (AUTO, SUB_TAKEOFF): "AUTO.TAKEOFF",
    (AUTO, SUB_LOITER): "AUTO.LOITER",
    (AUTO, SUB_RTL): "AUTO.RTL",
    (AUTO, SUB_LAND): "AUTO.LAND",
    (OFFBOARD, SUB_NONE): "OFFBOARD",
}


def encode(main: int, sub: int) -> int:
    """HEARTBEAT ``custom_mode`` of a PX4 mode."""
    return (main << 16) | (sub << 24)


def decode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


OBL_RC_ACT_MODES = {
    0: (POSCTL, SUB_NONE),  # Position mode
    1: (POSCTL, SUB_NONE),  # Altitude mode: without sticks, this vehicle holds where it stops
    2: (POSCTL, SUB_NONE),  # Stabilized: likewise
    3: (AUTO, SUB_RTL),
    4: (AUTO, SUB_LAND),
    5: (AUTO, SUB_LOITER),  # Hold
}
"""The mode each COM_OBL_RC_ACT value switches to on offboard loss."""


def int32_to_field(value: int) -> float:
    """The float ``param_value`` whose four bytes are the int32 ``value`` (PX4's byte-wise encoding)."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def field_to_int32(field: float) -> int:
    """The int32 whose bytes a byte-wise ``param_value`` carries."""
    return struct.unpack("<i", struct.pack("<f", field))[0]


TAKEOFF_DEFAULT_ALT_M = 2.5
"""NAV_TAKEOFF without an altitude (NaN param7) climbs this far above home (PX4's MIS_TAKEOFF_ALT)."""
MAX_TAKEOFF_ALT_M = 1000.0


class Px4:
    """PX4 on the wire over the vehicle's internal modes: the OFFBOARD setpoint stream, AUTO.TAKEOFF,
    offboard loss and byte-wise INT32 parameters."""

    param_specs: tuple[ParamSpec, ...] = PX4_SPECS
    setpoint_timeout_param = "COM_OF_LOSS_T"

    def __init__(self, vehicle: Airframe) -> None:
        self.vehicle = vehicle
        self.taking_off = False
        """In AUTO.TAKEOFF (internally GUIDED with a take-off target); it ends in AUTO.LOITER."""
        self._stream_start_s: float | None = None
        self._last_setpoint_rx_s = -math.inf
        self._pending_setpoint: Decoded | None = None
        """The last setpoint received: flown at once when OFFBOARD is entered."""

    def mode(self) -> tuple[int, int]:
        """The PX4 (main, sub) mode the vehicle reports."""
        if self.taking_off:
            return (AUTO, SUB_TAKEOFF)
        return FROM_INTERNAL[self.vehicle.mode]

    def heartbeat_mode(self) -> tuple[int, int]:
        return encode(*self.mode()), mav.MAV_AUTOPILOT_PX4

    def offboard_stream_ok(self) -> bool:
        """Setpoints streaming above 2 Hz for at least 1 s, the last one fresh (PX4's condition)."""
        t_s, start = self.vehicle.t_s, self._stream_start_s
        fresh = t_s - self._last_setpoint_rx_s <= OFFBOARD_MAX_GAP_S
        return start is not None and fresh and t_s - start >= OFFBOARD_STREAM_S - 1e-9

    def set_custom_mode(self, custom_mode: int) -> int:
        return self.set_mode(*decode(custom_mode))

    def set_mode_command(self, p: tuple[float, ...]) -> int:
        return self.set_mode(int(p[1]), int(p[2]) if math.isfinite(p[2]) else 0)

    def set_mode(self, main: int, sub: int) -> int:
        """Switch to PX4 mode (main, sub); a MAV_RESULT. OFFBOARD flies the last setpoint at once."""
        v = self.vehicle
        internal = TO_INTERNAL.get((main, sub))
        if internal is None:
            v.text(mav.MAV_SEVERITY_WARNING, f"Mode change rejected: unsupported mode {main}/{sub}")
            return mav.MAV_RESULT_FAILED
        if main == OFFBOARD and not self.offboard_stream_ok():
            v.text(mav.MAV_SEVERITY_CRITICAL, "Switching to Offboard rejected: no setpoint stream (> 2 Hz for 1 s)")
            return mav.MAV_RESULT_FAILED
        self.taking_off = False
        v.set_mode(internal)
        if main == OFFBOARD and self._pending_setpoint is not None:
            v.accept_setpoint(self._pending_setpoint)
        return mav.MAV_RESULT_ACCEPTED

    def admits_setpoint(self, decoded: Decoded) -> bool:
        """Count a setpoint into the offboard stream; True if it is to be flown now (OFFBOARD).
        Outside OFFBOARD a setpoint only feeds the stream PX4 wants before OFFBOARD."""
        if decoded is self._pending_setpoint:
            return True  # entering OFFBOARD: the stream's last setpoint, already counted
        v = self.vehicle
        if v.t_s - self._last_setpoint_rx_s > OFFBOARD_MAX_GAP_S:
            self._stream_start_s = v.t_s
        self._last_setpoint_rx_s = v.t_s
        self._pending_setpoint = decoded
        return v.mode == mav.COPTER_MODE_GUIDED and not self.taking_off

    def setpoint_lost(self) -> None:
        """PX4's offboard loss: leave OFFBOARD for the mode COM_OBL_RC_ACT names."""
        v = self.vehicle
        if self.taking_off:
            v.text(mav.MAV_SEVERITY_WARNING, "Guided: setpoint timeout, holding position")
            return
        main, sub = OBL_RC_ACT_MODES[int(v.params["COM_OBL_RC_ACT"])]
        v.text(mav.MAV_SEVERITY_WARNING, f"Failsafe: offboard lost, {NAMES[(main, sub)]}")  # 50 characters at most
        v.set_mode(TO_INTERNAL[(main, sub)])

    def takeoff(self, p: tuple[float, ...]) -> int:
        """NAV_TAKEOFF on PX4: param7 is the altitude AMSL (NaN: 2.5 m above home); armed, landed."""
        v, alt_amsl = self.vehicle, p[6]
        alt = TAKEOFF_DEFAULT_ALT_M if not math.isfinite(alt_amsl) else alt_amsl - v.frame.home.alt_m
        if not v.armed or not v.landed or not 0.0 < alt <= MAX_TAKEOFF_ALT_M:
            v.text(mav.MAV_SEVERITY_WARNING, "Takeoff rejected: needs armed, landed, a valid altitude")
            return mav.MAV_RESULT_FAILED
        v.set_mode(mav.COPTER_MODE_GUIDED)
        self.taking_off = True
        return v.begin_takeoff(alt)

    def takeoff_reached(self) -> None:
        """AUTO.TAKEOFF ends in AUTO.LOITER."""
        if self.taking_off:
            self.taking_off = False
            self.vehicle.set_mode(mav.COPTER_MODE_LOITER)

    def param_field(self, param_type: int, value: float) -> float:
        if param_type == mav.MAV_PARAM_TYPE_INT32:
            return int32_to_field(int(value))  # the int's bytes in the float field
        return value

    def param_set_value(self, name: str, spec: ParamSpec | None, msg: mav.MAVLink_message) -> float | None:
        if spec is None:
            return float(msg.param_value)
        if msg.param_type != spec.param_type:  # PX4 answers a mismatch with a text, no PARAM_VALUE
            self.vehicle.text(mav.MAV_SEVERITY_INFO, f"[pm] param types mismatch param: {name}")
            return None
        if spec.param_type == mav.MAV_PARAM_TYPE_INT32:
            return float(field_to_int32(msg.param_value))
        return float(msg.param_value)
