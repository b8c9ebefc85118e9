"""A parameter's value on the wire: ArduPilot's C cast and PX4's byte-wise copy.

PARAM_SET and PARAM_VALUE carry every value in one float32 field, ``param_value``, and say its
type in ``param_type``. ArduPilot casts: an integer parameter of 4 travels as 4.0, and a
PARAM_SET of any type is taken. PX4 copies an integer's bytes into the field (MAVLink's
byte-wise encoding, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``): INT32 4 travels as the
float whose bit pattern is ``0x00000004`` (5.6e-45), and a PARAM_SET whose ``param_type`` is not
the parameter's own is refused (``[pm] param types mismatch``, no PARAM_VALUE). So a value goes
back with the type the vehicle reported, encoded the vehicle's way.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError

REAL32 = mav.MAV_PARAM_TYPE_REAL32

INTEGER_FORMATS = {
    mav.MAV_PARAM_TYPE_UINT8: "<B",
    mav.MAV_PARAM_TYPE_INT8: "<b",
    mav.MAV_PARAM_TYPE_UINT16: "<H",
    mav.MAV_PARAM_TYPE_INT16: "<h",
    mav.MAV_PARAM_TYPE_UINT32: "<I",
    mav.MAV_PARAM_TYPE_INT32: "<i",
}
"""``struct`` format of each integer MAV_PARAM_TYPE that fits the 4-byte field (in its low bytes)."""


def uses_bytewise(autopilot: int) -> bool:
    """Whether a vehicle whose HEARTBEAT names ``autopilot`` packs integer parameters byte-wise (PX4)."""
    return autopilot == mav.MAV_AUTOPILOT_PX4


def type_name(param_type: int) -> str:
    """``INT32``, ``REAL32``, ... (the MAV_PARAM_TYPE without its prefix)."""
    entry = mav.enums["MAV_PARAM_TYPE"].get(param_type)
    return entry.name.removeprefix("MAV_PARAM_TYPE_") if entry is not None else str(param_type)


def decode_value(field: float, param_type: int, bytewise: bool) -> float:
    """The parameter's value from a PARAM_VALUE's ``param_value`` ``field`` of type ``param_type``."""
    fmt = INTEGER_FORMATS.get(param_type)
    if not bytewise or fmt is None:
        return float(field)
    return float(struct.unpack(fmt, struct.pack("<f", field)[: struct.calcsize(fmt)])[0])


def encode_value(name: str, value: float, param_type: int, bytewise: bool) -> float:
    """The ``param_value`` field that sets parameter ``name`` of type ``param_type`` to ``value``.

    Raises :class:`ConfigError` for a value an integer type cannot hold (a fraction, out of range)
    or one whose bytes would not survive pymavlink's float packing exactly (pymavlink carries the
    field as a Python float, which changes a signalling-NaN bit pattern: the INT32 values
    2,139,095,041..2,143,289,343 and -8,388,607..-4,194,305).
    """
    fmt = INTEGER_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    bits = 8 * struct.calcsize(fmt)
    lo, hi = (0, 2**bits - 1) if fmt[-1].isupper() else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)  # unsigned: B, H, I
    if not (math.isfinite(value) and value == int(value) and lo <= value <= hi):
        kind = type_name(param_type)
        raise ConfigError(f"{name} is an {kind} parameter: {value:g} is not a whole number in {lo}..{hi}")
    if not bytewise:
        return float(int(value))
    data = struct.pack(fmt, int(value)).ljust(4, b"\0")
    field = struct.unpack("<f", data)[0]
    if struct.pack("<f", field) != data:
        raise ConfigError(f"{name} = {int(value)}: its bytes do not survive the float field of PARAM_SET exactly")
    return field
