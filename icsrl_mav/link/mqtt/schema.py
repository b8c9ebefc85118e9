"""The MQTT track schema: one JSON message per hostile report, checked and typed here (pure).

No sockets, no clock of its own (``now_unix_s`` is passed in), no asyncio: the MQTT feed
(:mod:`icsrl_mav.link.mqtt.feed`) hands every received message to :func:`parse_track`, which answers
a typed :class:`TrackReport` or a :class:`Rejection` with its reason; :class:`TrackOrder` then
drops duplicates and late (reordered) reports by sequence number and timestamp, and
:class:`FeedStats` counts what was kept and why the rest was not. A bad message is never an
exception: the feed keeps running.

A track message (topic ``PREFIX/tracks/<ICAO as 6 hex digits>``), modelled on MAVLink's
ADSB_VEHICLE, in SI units (ADSB_VEHICLE's degE7, mm, cm/s and cdeg are refused with a hint)::

    {"icao_address": 12698880, "seq": 17, "time_unix_s": 1765801234.25,
     "lat_deg": 47.3977, "lon_deg": 8.5456, "altitude_m": 588.0,
     "heading_deg": 271.5, "hor_velocity_m_s": 18.0, "callsign": "HOST0"}

- ``icao_address``: 0..0xFFFFFF (an integer, or a string of hex digits); the track's id. It
  must equal the topic's last level.
- ``seq``: 0..2**32-1, increasing per track: a repeated ``seq`` is a duplicate, a smaller one
  with an older time a reordered message (a smaller one with a newer time: the publisher
  restarted).
- ``time_unix_s``: when the report was measured, UNIX time in seconds (UTC, wall clock).
- position: ``lat_deg`` + ``lon_deg`` (WGS-84), or ``north_m`` + ``east_m`` (local NED from the
  vehicle's home); ``altitude_m`` (metres, as ADSB_VEHICLE's ``altitude`` but not mm).
- velocity: ``heading_deg`` (course over ground, from north, clockwise, [0, 360)) +
  ``hor_velocity_m_s`` (as ADSB_VEHICLE), or ``vn_m_s`` + ``ve_m_s``.
- optional: ``ver_velocity_m_s``, ``callsign``. Unknown fields are ignored.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from icsrl_mav.errors import ConfigError

ICAO_MAX = 0xFFFFFF
SEQ_MAX = 2**32 - 1
MAX_PAYLOAD_BYTES = 4096
MAX_JSON_DEPTH = 16
"""Deepest nesting of ``[``/``{`` read: a track message is 1 deep. Deeper input is refused before
:func:`json.loads`, whose C scanner recurses once per level (4,000 ``[`` ended fly with RecursionError)."""
TRACKS_LEVEL = "tracks"
REJECTION_KINDS = (
    "topic",
    "too_large",
    "not_json",
    "not_object",
    "too_deep",
    "missing_field",
    "wrong_type",
    "not_finite",
    "wrong_units",
    "out_of_range",
    "time_far_from_now",
    "duplicate",
    "out_of_order",
    "not_placeable",
    "too_many_tracks",
    "command",
)
"""Every :attr:`Rejection.kind`, the keys :class:`FeedStats` counts under."""


@dataclass(frozen=True)
class FeedLimits:
    """What a track message may say; beyond these it is rejected with the reason."""

    max_age_s: float = 5.0
    """A report measured longer ago than this (wall clock) is too far from now."""
    max_future_s: float = 1.0
    """A report stamped further ahead of our clock than this is too far from now (clock skew)."""
    max_speed_m_s: float = 150.0
    """Faster is taken as a unit error (cm/s sent as m/s): hostiles are UAVs."""
    min_altitude_m: float = -500.0
    max_altitude_m: float = 20_000.0
    """Outside [min, max] the altitude is taken as a unit error (ADSB_VEHICLE's mm)."""
    max_distance_m: float = 200_000.0
    """A local ``north_m``/``east_m`` farther from home than this is refused."""
    max_tracks: int = 256
    """ICAO addresses kept at once; a report of a new one while this many are live is refused
    (``too_many_tracks``): the tracks already kept are never pushed out by a flood of new ones."""

    @property
    def track_ttl_s(self) -> float:
        """A track not received for this long (wall s) is forgotten: ``max_age_s + max_future_s``,
        after which no report it could still refuse as a duplicate or late passes the time check."""
        return self.max_age_s + self.max_future_s

    def __post_init__(self) -> None:
        for name in ("max_age_s", "max_future_s", "max_speed_m_s", "max_distance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"FeedLimits: {name} must be a positive number, got {value}")
        if isinstance(self.max_tracks, bool) or not isinstance(self.max_tracks, int) or self.max_tracks < 1:
            raise ConfigError(f"FeedLimits: max_tracks must be a positive integer, got {self.max_tracks!r}")
        if not self.min_altitude_m < self.max_altitude_m:
            raise ConfigError(
                f"FeedLimits: min_altitude_m {self.min_altitude_m} must be below max_altitude_m {self.max_altitude_m}"
            )


@dataclass(frozen=True)
class TrackReport:
    """One hostile report as the feed sent it, checked: SI units, exactly one position form."""

    icao: int
    seq: int
    time_unix_s: float
    altitude_m: float
    vn_m_s: float
    ve_m_s: float
    lat_deg: float | None = None
    lon_deg: float | None = None
    north_m: float | None = None
    east_m: float | None = None
    ver_velocity_m_s: float = 0.0
    callsign: str = ""

    @property
    def geodetic(self) -> bool:
        return self.lat_deg is not None


@dataclass(frozen=True)
class Rejection:
    """A message the feed did not use: where it came from, a kind to count, and why."""

    topic: str
    kind: str
    reason: str

    def __str__(self) -> str:
        return f"{self.topic}: {self.reason}"


def track_topic(prefix: str, icao: int) -> str:
    """``PREFIX/tracks/C1C500``: one topic per track."""
    return f"{prefix}/{TRACKS_LEVEL}/{icao:06X}"


def tracks_filter(prefix: str) -> str:
    """The subscription for every track under ``prefix``."""
    return f"{prefix}/{TRACKS_LEVEL}/+"


def encode_track(report: TrackReport) -> bytes:
    """The JSON message of ``report`` (what :func:`parse_track` reads back)."""
    out: dict[str, Any] = {"icao_address": report.icao, "seq": report.seq, "time_unix_s": report.time_unix_s}
    if report.geodetic:
        out |= {"lat_deg": report.lat_deg, "lon_deg": report.lon_deg}
    else:
        out |= {"north_m": report.north_m, "east_m": report.east_m}
    out |= {
        "altitude_m": report.altitude_m,
        "vn_m_s": report.vn_m_s,
        "ve_m_s": report.ve_m_s,
        "ver_velocity_m_s": report.ver_velocity_m_s,
    }
    if report.callsign:
        out["callsign"] = report.callsign
    return json.dumps(out).encode()


class _Bad(Exception):
    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind
        self.reason = reason


_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')
_BRACKETS_ONLY = bytes.maketrans(b"{}", b"[]")
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def _too_deep(payload: bytes) -> bool:
    """Whether ``payload`` nests ``[``/``{`` deeper than :data:`MAX_JSON_DEPTH` (strings skipped).

    Without recursion and in C-speed passes: keep the brackets alone (``{}`` as ``[]``: depth is
    the same), then each pass deletes every innermost ``[]``; balanced brackets of depth d are
    gone after d passes, so a pair left after MAX_JSON_DEPTH passes is a deeper nest. Unbalanced
    brackets (not JSON) count as too deep when more than MAX_JSON_DEPTH stay open, as
    :func:`json.loads` would recurse into them.
    """
    if payload.count(b"[") + payload.count(b"{") <= MAX_JSON_DEPTH:
        return False  # every well-formed track message: no scan
    brackets = _JSON_STRING.sub(b"", payload).translate(_BRACKETS_ONLY, _NOT_BRACKETS)
    for _ in range(MAX_JSON_DEPTH):
        inner = brackets.replace(b"[]", b"")
        if inner == brackets:
            break
        brackets = inner
    return b"[]" in brackets or brackets.count(b"[") > MAX_JSON_DEPTH


def load_json(payload: bytes) -> Any:
    """``payload`` as JSON; :class:`_Bad` ``too_deep`` (over :data:`MAX_JSON_DEPTH` levels) or
    ``not_json``. Never a RecursionError."""
    if _too_deep(payload):
        raise _Bad("too_deep", f"brackets nested over {MAX_JSON_DEPTH} deep")
    try:
        return json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _Bad("not_json", f"not JSON ({exc})") from None
    except RecursionError:  # a scan that missed a level (it cannot, but fly must never end on input)
        raise _Bad("too_deep", f"nested too deep to read (limit {MAX_JSON_DEPTH})") from None


def read_json(topic: str, payload: bytes) -> Any | Rejection:
    """``payload`` as JSON (any value), or the :class:`Rejection` saying why not (``too_large``,
    ``too_deep``, ``not_json``): for messages other than tracks, e.g. ``PREFIX/command``."""
    try:
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise _Bad("too_large", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
        return load_json(payload)
    except _Bad as bad:
        return Rejection(topic, bad.kind, bad.reason)


def _number(data: dict[str, Any], name: str, required: bool = True) -> float | None:
    if name not in data or data[name] is None:
        if required:
            raise _Bad("missing_field", f"missing field {name!r}")
        return None
    value = data[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Bad("wrong_type", f"{name} must be a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise _Bad("not_finite", f"{name} is {value}")
    return value


def _integer(data: dict[str, Any], name: str, top: int) -> int:
    if name not in data:
        raise _Bad("missing_field", f"missing field {name!r}")
    value = data[name]
    if name == "icao_address" and isinstance(value, str):
        try:
            value = int(value, 16)
        except ValueError:
            raise _Bad("wrong_type", f"icao_address {value!r} is not hex digits") from None
    if isinstance(value, bool) or not isinstance(value, int):
        raise _Bad("wrong_type", f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if not 0 <= value <= top:
        raise _Bad("out_of_range", f"{name} {value} is outside [0, {top}]")
    return value


def _pair(data: dict[str, Any], a: str, b: str) -> tuple[float, float] | None:
    """Both fields, or None when neither is there; one of the two alone is an error."""
    x, y = _number(data, a, required=False), _number(data, b, required=False)
    if x is None and y is None:
        return None
    if x is None or y is None:
        missing = a if x is None else b
        raise _Bad("missing_field", f"missing field {missing!r} (it goes with {b if x is None else a!r})")
    return x, y


def _check_time(t: float, now_unix_s: float, limits: FeedLimits) -> None:
    if t > 1e11:
        raise _Bad("wrong_units", f"time_unix_s {t:.0f} looks like milliseconds: send seconds")
    ahead = t - now_unix_s
    if ahead > limits.max_future_s:
        raise _Bad("time_far_from_now", f"time_unix_s is {ahead:.1f} s ahead of now (limit {limits.max_future_s} s)")
    if -ahead > limits.max_age_s:
        raise _Bad("time_far_from_now", f"time_unix_s is {-ahead:.1f} s old (limit {limits.max_age_s} s)")


def _position(data: dict[str, Any], limits: FeedLimits) -> dict[str, float]:
    geo, ned = _pair(data, "lat_deg", "lon_deg"), _pair(data, "north_m", "east_m")
    if geo is None and ned is None:
        raise _Bad("missing_field", "no position: give lat_deg + lon_deg or north_m + east_m")
    if geo is not None and ned is not None:
        raise _Bad("wrong_type", "two positions: give lat_deg + lon_deg or north_m + east_m, not both")
    if geo is not None:
        lat, lon = geo
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            hint = ": degE7 (ADSB_VEHICLE's unit)? send degrees" if abs(lat) <= 90e7 and abs(lon) <= 180e7 else ""
            raise _Bad("wrong_units", f"lat_deg {lat:g}, lon_deg {lon:g} outside [-90, 90] x [-180, 180]{hint}")
        return {"lat_deg": lat, "lon_deg": lon}
    assert ned is not None
    if math.hypot(*ned) > limits.max_distance_m:
        raise _Bad("out_of_range", f"north_m, east_m {ned} farther than {limits.max_distance_m:g} m from home")
    return {"north_m": ned[0], "east_m": ned[1]}


def _velocity(data: dict[str, Any], limits: FeedLimits) -> tuple[float, float]:
    ned, polar = _pair(data, "vn_m_s", "ve_m_s"), _pair(data, "heading_deg", "hor_velocity_m_s")
    if ned is None and polar is None:
        raise _Bad("missing_field", "no velocity: give heading_deg + hor_velocity_m_s or vn_m_s + ve_m_s")
    if ned is not None and polar is not None:
        raise _Bad("wrong_type", "two velocities: give heading_deg + hor_velocity_m_s or vn_m_s + ve_m_s, not both")
    if polar is not None:
        heading, speed = polar
        if not 0.0 <= heading < 360.0:
            hint = ": centidegrees (ADSB_VEHICLE's unit)? send degrees" if 0.0 <= heading < 36000.0 else ""
            raise _Bad("wrong_units", f"heading_deg {heading:g} outside [0, 360){hint}")
        if speed < 0:
            raise _Bad("out_of_range", f"hor_velocity_m_s {speed:g} is negative")
        vn, ve = speed * math.cos(math.radians(heading)), speed * math.sin(math.radians(heading))
    else:
        assert ned is not None
        vn, ve = ned
    speed = math.hypot(vn, ve)
    if speed > limits.max_speed_m_s:
        raise _Bad(
            "wrong_units", f"speed {speed:g} m/s > {limits.max_speed_m_s:g} m/s: cm/s (ADSB_VEHICLE's unit)? send m/s"
        )
    return vn, ve


def parse_track(
    topic: str, payload: bytes, now_unix_s: float, limits: FeedLimits | None = None
) -> TrackReport | Rejection:
    """One received message -> a checked :class:`TrackReport`, or a :class:`Rejection` saying why.

    ``topic`` must end in ``tracks/<ICAO hex>`` equal to the message's ``icao_address``;
    ``now_unix_s`` is our wall clock (UNIX seconds), against which ``time_unix_s`` is judged.
    """
    limits = limits or FeedLimits()
    try:
        *_, level, topic_id = ["", "", *topic.split("/")]
        if level != TRACKS_LEVEL:
            raise _Bad("topic", f"not a track topic (expected .../{TRACKS_LEVEL}/<ICAO hex>)")
        try:
            icao_from_topic = int(topic_id, 16)
        except ValueError:
            raise _Bad("topic", f"topic id {topic_id!r} is not an ICAO address in hex") from None
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise _Bad("too_large", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
        data = load_json(payload)
        if not isinstance(data, dict):
            raise _Bad("not_object", f"a JSON {type(data).__name__}, expected an object")
        icao = _integer(data, "icao_address", ICAO_MAX)
        if icao != icao_from_topic:
            raise _Bad("topic", f"icao_address {icao:06X} differs from the topic's {topic_id}")
        seq = _integer(data, "seq", SEQ_MAX)
        t = _number(data, "time_unix_s")
        assert t is not None
        _check_time(t, now_unix_s, limits)
        position = _position(data, limits)
        altitude = _number(data, "altitude_m")
        assert altitude is not None
        if not limits.min_altitude_m <= altitude <= limits.max_altitude_m:
            raise _Bad(
                "wrong_units",
                f"altitude_m {altitude:g} outside [{limits.min_altitude_m:g}, {limits.max_altitude_m:g}]: "
                "mm (ADSB_VEHICLE's unit)? send metres",
            )
        vn, ve = _velocity(data, limits)
        climb = _number(data, "ver_velocity_m_s", required=False) or 0.0
        callsign = data.get("callsign", "")
        if not isinstance(callsign, str):
            raise _Bad("wrong_type", f"callsign must be a string, got {type(callsign).__name__}")
    except _Bad as bad:
        return Rejection(topic, bad.kind, bad.reason)
    return TrackReport(icao, seq, t, altitude, vn, ve, ver_velocity_m_s=climb, callsign=callsign[:16], **position)


@dataclass
class TrackOrder:
    """Per track (ICAO address): keep only reports newer than the last one kept.

    A repeated ``seq`` is a duplicate; a smaller ``seq`` is a reordered (late) message unless its
    time is newer, which means the publisher restarted its count; a larger ``seq`` with an older
    time is refused too (its clock went back, or the message was delayed and renumbered).

    Bounded: at most ``max_tracks`` addresses are kept (a new one beyond is refused,
    ``too_many_tracks``), and :meth:`expire` forgets those not received for a while.
    """

    max_tracks: int = FeedLimits.max_tracks
    last: dict[int, tuple[int, float]] = field(default_factory=dict)
    """icao -> (seq, time_unix_s) of the last report kept."""
    received: dict[int, float] = field(default_factory=dict)
    """icao -> wall time its last report was kept, oldest first (each admit moves it to the end)."""

    def admit(self, topic: str, report: TrackReport, now_unix_s: float | None = None) -> Rejection | None:
        """None when ``report`` is kept (and becomes the track's last), else why not.

        ``now_unix_s``: when it was received (default: its own time), for :meth:`expire`.
        """
        previous = self.last.get(report.icao)
        if previous is None and len(self.last) >= self.max_tracks:
            return Rejection(
                topic, "too_many_tracks", f"a new track while {len(self.last)} are kept (limit {self.max_tracks})"
            )
        if previous is not None:
            seq, t = previous
            if report.seq == seq:
                return Rejection(topic, "duplicate", f"duplicate seq {report.seq}")
            if report.seq < seq and report.time_unix_s <= t:
                return Rejection(topic, "out_of_order", f"seq {report.seq} after seq {seq}: a late message")
            if report.seq > seq and report.time_unix_s < t:
                return Rejection(
                    topic,
                    "out_of_order",
                    f"seq {report.seq} is newer than {seq} but its time is {t - report.time_unix_s:.3f} s older",
                )
        self.last[report.icao] = (report.seq, report.time_unix_s)
        self.received.pop(report.icao, None)
        self.received[report.icao] = report.time_unix_s if now_unix_s is None else now_unix_s
        return None

    def expire(self, now_unix_s: float, ttl_s: float) -> list[int]:
        """Forget the tracks last kept more than ``ttl_s`` before ``now_unix_s``; their addresses.

        Oldest first, so the cost is the number forgotten (plus one look).
        """
        gone = []
        for icao, t in self.received.items():
            if now_unix_s - t <= ttl_s:
                break
            gone.append(icao)
        for icao in gone:
            del self.received[icao], self.last[icao]
        return gone


@dataclass
class FeedStats:
    """What the feed did with every message: kept, or rejected (by kind, with the last reason)."""

    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    last_reason: dict[str, str] = field(default_factory=dict)
    expired: int = 0
    """Tracks forgotten after :attr:`FeedLimits.track_ttl_s` without a report."""

    def reject(self, rejection: Rejection) -> None:
        self.rejected[rejection.kind] += 1
        self.last_reason[rejection.kind] = str(rejection)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def summary(self) -> dict[str, Any]:
        return {
            "accepted": self.accepted,
            "rejected": self.rejected_total,
            "rejected_by_kind": dict(sorted(self.rejected.items())),
            "last_reason": dict(sorted(self.last_reason.items())),
            "expired": self.expired,
        }
