"""The PX4 personality: PX4's autopilot id and custom-mode encoding over the same vehicle.

PX4 packs its mode into HEARTBEAT ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``
(``px4_custom_mode.h``); DO_SET_MODE carries the main mode in param2 and the sub mode in param3.
The vehicle keeps flying its ArduCopter-like internal modes; this module maps them:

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

import struct

from pymavlink.dialects.v20 import ardupilotmega as mav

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
