"""PX4 flight logs (``.ulg``, ULog): the log as the telemetry the vehicle sent.

A ULog is a 16-byte header (``ULog\\x01\\x12\\x35``, version, start time) followed by messages of a
3-byte header (``uint16`` size, ``uint8`` type) and a body; the topics' layouts come from the log's
own format messages. :mod:`pyulog` (PX4's own reader) parses it; :func:`ulog_frames` turns the
topics a replay needs into the MAVLink frames a PX4 vehicle streams (system 1, component 1), so a
``.ulg`` replays through the same :class:`~icsrl_mav.link.telemetry.Telemetry` as a ``.tlog``:

| ULog topic | MAVLink |
| --- | --- |
| ``vehicle_local_position`` (``x y z vx vy vz``, NED from the estimator's origin) | LOCAL_POSITION_NED |
| ``vehicle_attitude`` (quaternion ``q``) | ATTITUDE (roll, pitch, yaw) |
| ``vehicle_global_position`` (``lat lon alt``) | GLOBAL_POSITION_INT |
| ``home_position`` (``lat lon alt``) | HOME_POSITION |
| ``vehicle_status`` (``nav_state``, ``arming_state``) | HEARTBEAT (PX4 custom mode, armed), 1 Hz and at changes |
| ``trajectory_setpoint`` (``velocity``, ``yawspeed``) | POSITION_TARGET_LOCAL_NED |
| logged messages (``PX4 log``) | STATUSTEXT |

``time_boot_ms`` is the topic's ``timestamp`` (PX4's boot clock in microseconds, the clock its
MAVLink stream uses), and each frame is stamped with it as its record time. Only those topics
are read (pyulog's filter): memory grows with their samples (about 120 bytes per sample of
``vehicle_local_position``, a few MB for an hour), not with the file. A file cut inside a
message is read up to the message before and reported with that message's byte offset
(:class:`UlogTruncated`), found by walking the message headers.
"""

from __future__ import annotations

import heapq
import math
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.tlog import TlogRecord

MAGIC = b"ULog\x01\x12\x35"
HEADER_SIZE = 16
VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID = 1, 1
HEARTBEAT_PERIOD_US = 1_000_000
TOPICS = (
    "vehicle_local_position",
    "vehicle_attitude",
    "vehicle_global_position",
    "home_position",
    "vehicle_status",
    "trajectory_setpoint",
)
ARMING_STATE_ARMED = 2
NAV_STATE_TO_MODE = {
    0: (1, 0),  # MANUAL
    1: (2, 0),  # ALTCTL
    2: (3, 0),  # POSCTL
    3: (4, 4),  # AUTO.MISSION
    4: (4, 3),  # AUTO.LOITER
    5: (4, 5),  # AUTO.RTL
    10: (5, 0),  # ACRO
    14: (6, 0),  # OFFBOARD
    15: (7, 0),  # STABILIZED
    17: (4, 2),  # AUTO.TAKEOFF
    18: (4, 6),  # AUTO.LAND
    19: (4, 8),  # AUTO.FOLLOW_TARGET
    20: (4, 9),  # AUTO.PRECLAND
}
"""PX4's ``vehicle_status.nav_state`` -> (main, sub) of its MAVLink custom mode
(``px4_custom_mode.h``); a state not listed is reported as main mode 0."""
VEHICLE_TYPES = {1: mav.MAV_TYPE_QUADROTOR, 2: mav.MAV_TYPE_FIXED_WING, 3: mav.MAV_TYPE_GROUND_ROVER}
"""``vehicle_status.vehicle_type`` (PX4: 1 rotary wing, 2 fixed wing, 3 rover) -> MAV_TYPE."""


def is_ulog(path: Path | str) -> bool:
    """True if the file starts with the ULog magic."""
    try:
        with Path(path).open("rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


class UlogTruncated(LinkError):
    """The log ends inside a message: ``offset`` is the byte where the cut message starts."""

    def __init__(self, path: Path, offset: int, size: int) -> None:
        super().__init__(f"ULog {path} is truncated: the message at byte {offset} is cut short (file has {size} bytes)")
        self.path, self.offset, self.size = path, offset, size


def cut_at(path: Path) -> int | None:
    """The byte offset of a message the file ends inside, or None if it ends on a message boundary.
    Walks the 3-byte message headers only (a seek per message)."""
    size = path.stat().st_size
    with path.open("rb") as f:
        offset = HEADER_SIZE
        f.seek(offset)
        while offset < size:
            head = f.read(3)
            if len(head) < 3:
                return offset
            (msg_size,) = struct.unpack_from("<H", head)
            end = offset + 3 + msg_size
            if end > size:
                return offset
            f.seek(end)
            offset = end
    return None


def _yaw(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _f(v: Any) -> float:
    x = float(v)
    return x if math.isfinite(x) else 0.0


class _FrameMaker:
    """ULog samples -> the MAVLink frames a PX4 vehicle streams (module docstring)."""

    def __init__(self) -> None:
        self.encoder = mav.MAVLink(None, srcSystem=VEHICLE_SYSTEM_ID, srcComponent=VEHICLE_COMPONENT_ID)
        self.custom_mode: int | None = None
        self.armed = False
        self.vehicle_type = mav.MAV_TYPE_QUADROTOR
        self.velocity = (0.0, 0.0, 0.0)
        self.next_heartbeat_us = 0

    def frames(self, topic: str, t_us: int, s: dict[str, Any]) -> list[mav.MAVLink_message]:
        t_ms = t_us // 1000
        out: list[mav.MAVLink_message] = []
        changed = False
        if topic == "vehicle_local_position":
            self.velocity = (_f(s["vx"]), _f(s["vy"]), _f(s["vz"]))
            out.append(mav.MAVLink_local_position_ned_message(t_ms, _f(s["x"]), _f(s["y"]), _f(s["z"]), *self.velocity))
        elif topic == "vehicle_attitude":
            roll, pitch, yaw = _yaw(tuple(_f(s[f"q[{i}]"]) for i in range(4)))  # type: ignore[arg-type]
            out.append(mav.MAVLink_attitude_message(t_ms, roll, pitch, yaw, 0.0, 0.0, 0.0))
        elif topic == "vehicle_global_position":
            vn, ve, vd = self.velocity
            heading = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000
            out.append(
                mav.MAVLink_global_position_int_message(
                    t_ms,
                    round(_f(s["lat"]) * 1e7),
                    round(_f(s["lon"]) * 1e7),
                    round(_f(s["alt"]) * 1000),
                    0,
                    round(vn * 100),
                    round(ve * 100),
                    round(vd * 100),
                    heading,
                )
            )
        elif topic == "home_position":
            lat, lon, alt = round(_f(s["lat"]) * 1e7), round(_f(s["lon"]) * 1e7), round(_f(s["alt"]) * 1000)
            x, y, z = _f(s.get("x", 0.0)), _f(s.get("y", 0.0)), _f(s.get("z", 0.0))
            out.append(mav.MAVLink_home_position_message(lat, lon, alt, x, y, z, [1, 0, 0, 0], 0, 0, 0, t_us))
        elif topic == "vehicle_status":
            main, sub = NAV_STATE_TO_MODE.get(int(s["nav_state"]), (0, 0))
            mode, armed = main << 16 | sub << 24, int(s["arming_state"]) == ARMING_STATE_ARMED
            self.vehicle_type = VEHICLE_TYPES.get(int(s.get("vehicle_type", 1)), mav.MAV_TYPE_GENERIC)
            changed = mode != self.custom_mode or armed != self.armed
            self.custom_mode, self.armed = mode, armed
        elif topic == "trajectory_setpoint":
            vx, vy, vz = (_f(s.get(f"velocity[{i}]", math.nan)) for i in range(3))
            out.append(
                mav.MAVLink_position_target_local_ned_message(
                    t_ms, mav.MAV_FRAME_LOCAL_NED, 0b0000_0111_1100_0111, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0,
                    _f(s.get("yawspeed", 0.0)),
                )
            )  # fmt: skip
        if self.custom_mode is not None and (changed or t_us >= self.next_heartbeat_us):
            self.next_heartbeat_us = t_us + HEARTBEAT_PERIOD_US
            out.insert(0, self._heartbeat())
        return out

    def text(self, message: str) -> mav.MAVLink_message:
        return mav.MAVLink_statustext_message(mav.MAV_SEVERITY_INFO, message[:50].encode(), 0, 0)

    def _heartbeat(self) -> mav.MAVLink_message:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        state = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            self.vehicle_type, mav.MAV_AUTOPILOT_PX4, base, self.custom_mode or 0, state, 3
        )


def _samples(ulog: Any) -> Iterator[tuple[int, int, str, dict[str, Any] | str]]:
    """(timestamp us, order, topic, sample) of every sample of :data:`TOPICS` (instance 0) and every
    logged message, merged in time order."""
    streams: list[Iterator[tuple[int, int, str, dict[str, Any] | str]]] = []
    for order, d in enumerate(ulog.data_list):
        if d.multi_id != 0 or d.name not in TOPICS:
            continue
        fields = list(d.data)

        def rows(d: Any = d, fields: list[str] = fields, order: int = order) -> Iterator[Any]:
            columns = [d.data[k] for k in fields]
            for i, t in enumerate(d.data["timestamp"]):
                yield int(t), order, d.name, {k: c[i] for k, c in zip(fields, columns, strict=True)}

        streams.append(rows())
    texts = [(int(m.timestamp), -1, "", m.message) for m in ulog.logged_messages]
    streams.append(iter(texts))
    yield from heapq.merge(*streams, key=lambda r: (r[0], r[1]))


def ulog_frames(path: Path | str) -> Iterator[tuple[int, TlogRecord]]:
    """``(0, record)`` for every frame the log makes (module docstring; ULog samples carry no
    byte offset once parsed), then :class:`UlogTruncated` if the file ends inside a message."""
    from pyulog import ULog  # PX4's own ULog parser, a dependency for this reader only

    path = Path(path)
    if not is_ulog(path):
        raise LinkError(f"{path} is not a ULog (it does not start with the ULog magic bytes)")
    try:
        ulog = ULog(str(path), message_name_filter_list=list(TOPICS), disable_str_exceptions=True)
    except Exception as exc:  # pyulog raises its own and struct errors on a broken header
        raise LinkError(f"cannot read ULog {path}: {exc}") from None
    maker = _FrameMaker()
    for t_us, _, topic, sample in _samples(ulog):
        msgs = [maker.text(sample)] if isinstance(sample, str) else maker.frames(topic, t_us, sample)
        for msg in msgs:
            yield 0, TlogRecord(t_us, bytes(msg.pack(maker.encoder)))
    cut = cut_at(path)
    if cut is not None:
        raise UlogTruncated(path, cut, path.stat().st_size)
