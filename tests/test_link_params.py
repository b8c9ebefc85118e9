"""Parameter values on the wire: PX4's byte-wise integers and ArduPilot's C cast (link/params.py)."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError
from icsrl_mav.link.params import decode_value, encode_value, type_name, uses_bytewise

INT32, INT8, UINT16, REAL32 = (
    mav.MAV_PARAM_TYPE_INT32,
    mav.MAV_PARAM_TYPE_INT8,
    mav.MAV_PARAM_TYPE_UINT16,
    mav.MAV_PARAM_TYPE_REAL32,
)


@pytest.mark.parametrize("value", [0, 1, 5, -1, 921_600, 2**31 - 1, -(2**31)])
def test_a_px4_int32_travels_as_its_own_bytes_and_comes_back_whole(value: int) -> None:
    field = encode_value("P", value, INT32, bytewise=True)
    assert struct.pack("<f", field) == struct.pack("<i", value)
    assert decode_value(field, INT32, bytewise=True) == value


def test_small_integer_types_sit_in_the_low_bytes() -> None:
    field = encode_value("P", -3, INT8, bytewise=True)
    assert struct.pack("<f", field) == struct.pack("<b", -3) + b"\0\0\0"
    assert decode_value(field, INT8, bytewise=True) == -3
    assert decode_value(encode_value("P", 40_000, UINT16, bytewise=True), UINT16, bytewise=True) == 40_000


def test_ardupilot_casts_and_floats_pass_through_either_way() -> None:
    assert encode_value("P", 4, INT32, bytewise=False) == 4.0
    assert decode_value(4.0, INT32, bytewise=False) == 4.0
    assert encode_value("P", 2.5, REAL32, bytewise=True) == 2.5 == decode_value(2.5, REAL32, bytewise=True)


def test_values_an_integer_type_cannot_hold_are_refused_by_name() -> None:
    with pytest.raises(ConfigError, match=r"COM_OBL_RC_ACT is an INT32 parameter: 4.5 is not a whole number"):
        encode_value("COM_OBL_RC_ACT", 4.5, INT32, bytewise=True)
    with pytest.raises(ConfigError, match=r"in -128..127"):
        encode_value("P", 200, INT8, bytewise=False)
    with pytest.raises(ConfigError, match="not a whole number"):
        encode_value("P", float("inf"), INT32, bytewise=True)
    with pytest.raises(ConfigError, match="do not survive the float field"):  # a signalling-NaN bit pattern
        encode_value("P", -5_000_000, INT32, bytewise=True)


def test_px4_is_bytewise_and_ardupilot_is_not() -> None:
    assert uses_bytewise(mav.MAV_AUTOPILOT_PX4) and not uses_bytewise(mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert type_name(INT32) == "INT32" and type_name(REAL32) == "REAL32"
