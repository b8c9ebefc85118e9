"""ArduPilot dataflash logs (``.bin``): the reader, and the log as the telemetry the vehicle sent.

A dataflash log is a stream of messages ``0xA3 0x95 TYPE BODY``; the body's length and layout
come from the log's own FMT messages (type 0x80, 89 bytes), so the reader learns each type from
the file itself. Field scaling (``L`` = 1e-7 degrees, ``c`` = 0.01, ...) is pymavlink's
(:class:`pymavlink.DFReader.DFFormat`); unlike pymavlink's ``DFReader``, which prints and skips
bytes it cannot read, :func:`read_dataflash` stops with an error naming the byte offset.

:func:`dataflash_frames` turns the messages a replay needs into the MAVLink frames an ArduPilot
vehicle streams (system 1, component 1), so a ``.bin`` replays (and publishes) through the
same :class:`~icsrl_mav.link.telemetry.Telemetry` as a ``.tlog``:

| dataflash | MAVLink |
| --- | --- |
| ``XKF1`` core 0 (``PN PE PD VN VE VD``, EKF origin NED) | LOCAL_POSITION_NED |
| ``ATT`` (``Roll Pitch Yaw``, degrees) | ATTITUDE (radians) |
| ``POS`` (``Lat Lng Alt RelHomeAlt``) | GLOBAL_POSITION_INT (velocity from the last XKF1) |
| ``ORGN`` type 0 (the EKF origin, where LOCAL_POSITION_NED is zero) | HOME_POSITION |
| ``MODE``, ``EV`` armed/disarmed, the vehicle from the first ``MSG`` | HEARTBEAT (once per second and at each change) |
| ``MSG`` | STATUSTEXT |

``time_boot_ms`` is the log's ``TimeUS`` (the same boot clock as the vehicle's MAVLink stream),
and each frame is stamped with it (microseconds) as its record time.

The reader streams: it reads the file :data:`CHUNK_BYTES` at a time and holds at most one chunk,
one message more and the formats (at most 256), about 2 MiB whatever the size of the log.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.DFReader import DFFormat, null_term
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.tlog import TlogRecord

HEAD = b"\xa3\x95"
FMT_TYPE = 0x80
FMT_LENGTH = 89
FMT_STRUCT = struct.Struct("<BB4s16s64s")
VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID = 1, 1
EV_ARMED, EV_DISARMED = 10, 11
"""ArduPilot's LogEvent ids for arming and disarming."""
HEARTBEAT_PERIOD_US = 1_000_000
VEHICLE_TYPES = {
    "ArduCopter": mav.MAV_TYPE_QUADROTOR,
    "ArduPlane": mav.MAV_TYPE_FIXED_WING,
    "ArduRover": mav.MAV_TYPE_GROUND_ROVER,
    "ArduSub": mav.MAV_TYPE_SUBMARINE,
}
"""The vehicle type from the firmware name in the log's first MSG (``ArduCopter V4.7.0``)."""
REPLAYED_TYPES = frozenset({"XKF1", "ATT", "POS", "ORGN", "MODE", "EV", "MSG"})
CHUNK_BYTES = 1 << 20
"""The reader reads the file this many bytes at a time."""
MAX_MESSAGE_BYTES = 255
"""The longest message a FMT can declare (its length is one byte)."""


def is_dataflash(path: Path | str) -> bool:
    """True if the file starts like a dataflash log (an FMT message)."""
    try:
        with Path(path).open("rb") as f:
            return f.read(3) == HEAD + bytes([FMT_TYPE])
    except OSError:
        return False


class DataflashTruncated(LinkError):
    """The log ends inside a message: ``offset`` is the byte where the cut message starts."""

    def __init__(self, path: Path, offset: int, size: int) -> None:
        super().__init__(
            f"dataflash log {path} is truncated: the message at byte {offset} is cut short (file has {size} bytes)"
        )
        self.path, self.offset, self.size = path, offset, size


@dataclass(frozen=True)
class DataflashMessage:
    """One decoded message: its type name, its fields (scaled, strings decoded), where it starts."""

    offset: int
    name: str
    fields: dict[str, Any]

    @property
    def time_us(self) -> int | None:
        value = self.fields.get("TimeUS")
        return None if value is None else int(value)


class _Format:
    """One message type as its FMT declares it."""

    def __init__(self, type_id: int, name: str, length: int, fmt: str, columns: str) -> None:
        df = DFFormat(type_id, name, length, fmt, columns)
        self.name, self.length, self.columns = df.name, length, df.columns
        self.unpack = struct.Struct(df.msg_struct).unpack
        self.mults = df.msg_mults
        body = struct.calcsize(df.msg_struct)
        if body != length - 3:
            raise ValueError(f"FMT {name}: format {fmt!r} is {body} bytes, declared {length - 3}")

    def decode(self, body: bytes) -> dict[str, Any]:
        values = list(self.unpack(body))
        out: dict[str, Any] = {}
        for column, value, mult in zip(self.columns, values, self.mults, strict=False):
            if isinstance(value, bytes):
                value = null_term(value.decode(errors="replace"))
            elif mult is not None:
                value = value * mult
            out[column] = value
        return out


def read_dataflash(path: Path | str, names: frozenset[str] | None = None) -> Iterator[DataflashMessage]:
    """Every message of the log (only ``names`` if given), in file order.

    Raises, after every readable message has been yielded, :class:`DataflashTruncated` if the
    file ends inside a message, and :class:`LinkError` naming the byte offset where no message
    starts (corruption) or a message type no FMT declared. Streamed: at most
    :data:`CHUNK_BYTES` + :data:`MAX_MESSAGE_BYTES` of the file in memory.
    """
    path = Path(path)
    try:
        f = path.open("rb")
    except OSError as exc:
        raise LinkError(f"cannot read dataflash log {path}: {exc}") from exc
    formats: dict[int, _Format | None] = {FMT_TYPE: None}
    lengths = {FMT_TYPE: FMT_LENGTH}
    with f:
        buf, base, pos, eof = b"", 0, 0, False  # buf[pos] is byte base + pos of the file
        while True:
            if not eof and len(buf) - pos < MAX_MESSAGE_BYTES:
                try:
                    chunk = f.read(CHUNK_BYTES)
                except OSError as exc:
                    raise LinkError(f"cannot read dataflash log {path}: {exc}") from exc
                eof = not chunk
                buf, base, pos = buf[pos:] + chunk, base + pos, 0
                continue
            size = len(buf)
            if pos >= size:
                return
            while pos < size and (eof or size - pos >= MAX_MESSAGE_BYTES):
                offset = base + pos
                if size - pos < 3:
                    raise DataflashTruncated(path, offset, base + size)
                if buf[pos] != 0xA3 or buf[pos + 1] != 0x95:
                    raise LinkError(
                        f"dataflash log {path}: byte {offset}: 0x{buf[pos]:02x} 0x{buf[pos + 1]:02x} starts no "
                        "message (expected 0xa3 0x95)"
                    )
                type_id = buf[pos + 2]
                length = lengths.get(type_id)
                if length is None:
                    raise LinkError(f"dataflash log {path}: byte {offset}: message type {type_id} has no FMT before it")
                if pos + length > size:
                    raise DataflashTruncated(path, offset, base + size)
                if type_id == FMT_TYPE:
                    new_type, new_length, name, fmt, columns = FMT_STRUCT.unpack_from(buf, pos + 3)
                    if new_type == FMT_TYPE and new_length != FMT_LENGTH:
                        raise LinkError(
                            f"dataflash log {path}: byte {offset}: unusable FMT: it redeclares FMT as "
                            f"{new_length} bytes (FMT is {FMT_LENGTH})"
                        )
                    try:
                        formats[new_type] = _Format(
                            new_type, name.decode(errors="replace"), new_length, _text(fmt), _text(columns)
                        )
                    except Exception as exc:  # DFFormat raises a bare Exception on a format char it does not know
                        raise LinkError(f"dataflash log {path}: byte {offset}: unusable FMT: {exc}") from None
                    lengths[new_type] = new_length
                    if names is None or "FMT" in names:
                        yield DataflashMessage(
                            offset, "FMT", {"Type": new_type, "Length": new_length, "Name": _text(name)}
                        )
                else:
                    fmt_of = formats[type_id]
                    assert fmt_of is not None
                    if names is None or fmt_of.name in names:
                        yield DataflashMessage(offset, fmt_of.name, fmt_of.decode(buf[pos + 3 : pos + length]))
                pos += length


def _text(raw: bytes) -> str:
    return null_term(raw.decode(errors="replace"))


class _FrameMaker:
    """Dataflash messages -> the MAVLink frames an ArduPilot vehicle streams (module docstring)."""

    def __init__(self) -> None:
        self.encoder = mav.MAVLink(None, srcSystem=VEHICLE_SYSTEM_ID, srcComponent=VEHICLE_COMPONENT_ID)
        self.vehicle_type = mav.MAV_TYPE_GENERIC
        self.mode: int | None = None
        """None until the log's first MODE: no HEARTBEAT before it (it would claim a mode)."""
        self.armed = False
        self.velocity_ned = (0.0, 0.0, 0.0)
        self.next_heartbeat_us = 0

    def frames(self, m: DataflashMessage) -> Iterator[TlogRecord]:
        t_us = m.time_us
        if t_us is None:
            return
        f, t_ms = m.fields, t_us // 1000
        out: list[mav.MAVLink_message] = []
        changed = False
        if m.name == "XKF1" and int(f.get("C", 0)) == 0:
            self.velocity_ned = (f["VN"], f["VE"], f["VD"])
            out.append(mav.MAVLink_local_position_ned_message(t_ms, f["PN"], f["PE"], f["PD"], *self.velocity_ned))
        elif m.name == "ATT":
            roll, pitch, yaw = (math.radians(f[k]) for k in ("Roll", "Pitch", "Yaw"))
            out.append(mav.MAVLink_attitude_message(t_ms, roll, pitch, _wrap(yaw), 0.0, 0.0, 0.0))
        elif m.name == "POS":
            vn, ve, vd = self.velocity_ned
            heading = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000
            out.append(
                mav.MAVLink_global_position_int_message(
                    t_ms,
                    round(f["Lat"] * 1e7),
                    round(f["Lng"] * 1e7),
                    round(f["Alt"] * 1000),
                    round(f["RelHomeAlt"] * 1000),
                    round(vn * 100),
                    round(ve * 100),
                    round(vd * 100),
                    heading,
                )
            )
        elif m.name == "ORGN" and int(f["Type"]) == 0:
            lat, lon, alt = round(f["Lat"] * 1e7), round(f["Lng"] * 1e7), round(f["Alt"] * 1000)
            out.append(mav.MAVLink_home_position_message(lat, lon, alt, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, t_us))
        elif m.name == "MODE":
            self.mode, changed = int(f["Mode"]), True
        elif m.name == "EV" and int(f["Id"]) in (EV_ARMED, EV_DISARMED):
            self.armed, changed = int(f["Id"]) == EV_ARMED, True
        elif m.name == "MSG":
            text = str(f["Message"])
            if self.vehicle_type == mav.MAV_TYPE_GENERIC:
                self.vehicle_type = VEHICLE_TYPES.get(text.split(" ")[0], mav.MAV_TYPE_GENERIC)
            out.append(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_INFO, text[:50].encode(), 0, 0))
        if self.mode is not None and (changed or t_us >= self.next_heartbeat_us):
            self.next_heartbeat_us = t_us + HEARTBEAT_PERIOD_US
            out.insert(0, self._heartbeat())
        for msg in out:
            yield TlogRecord(t_us, bytes(msg.pack(self.encoder)))

    def _heartbeat(self) -> mav.MAVLink_message:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        state = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            self.vehicle_type, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode or 0, state, 3
        )


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


def dataflash_frames(path: Path | str) -> Iterator[tuple[int, TlogRecord]]:
    """``(byte offset of the dataflash message, record)`` for every frame the log makes
    (module docstring), then the reader's errors (:class:`DataflashTruncated`, :class:`LinkError`)."""
    maker = _FrameMaker()
    for m in read_dataflash(path, REPLAYED_TYPES):
        for record in maker.frames(m):
            yield m.offset, record
