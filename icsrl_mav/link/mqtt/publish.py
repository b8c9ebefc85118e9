"""Decisions and vehicle state out: :class:`MqttPublisher` is ``--publish mqtt://...`` and the
publishing half of ``icsrl bridge``, whose ADSB_VEHICLE frames :class:`AdsbRelay` turns into track
reports; :func:`vehicle_state` is the ``PREFIX/vehicle`` message. See docs/mqtt.md.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from icsrl_mav.geo import NedFrame
from icsrl_mav.link.mqtt.client import MqttLink
from icsrl_mav.link.mqtt.config import QOS_STREAM, MqttConfig
from icsrl_mav.link.mqtt.schema import TrackReport, encode_track, track_topic
from icsrl_mav.pipeline import DecisionRecord

if TYPE_CHECKING:  # types only: fly hands in its session
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from icsrl_mav.link.session import Session
    from icsrl_mav.link.telemetry import Telemetry

VEHICLE_PERIOD_S = 0.2
"""Vehicle state is published at most every 0.2 s (wall time)."""


def vehicle_state(telemetry: Telemetry, now_unix_s: float) -> dict[str, Any] | None:
    """The vehicle as JSON (``PREFIX/vehicle``): local NED from home, lat/lon when home is known."""
    own = telemetry.own
    if own is None:
        return None
    out: dict[str, Any] = {
        "time_unix_s": now_unix_s,
        "time_boot_s": own.t_s,
        "north_m": own.north_m,
        "east_m": own.east_m,
        "down_m": telemetry.down_m,
        "vn_m_s": own.vn_m_s,
        "ve_m_s": own.ve_m_s,
        "yaw_deg": math.degrees(own.yaw_rad),
    }
    if telemetry.home is not None:
        lat, lon, alt = NedFrame(telemetry.home).to_geodetic(own.north_m, own.east_m, telemetry.down_m)
        out |= {"lat_deg": lat, "lon_deg": lon, "altitude_m": alt}
    v = telemetry.vehicle
    if v is not None:
        out |= {"system_id": v.system_id, "armed": v.armed, "custom_mode": v.custom_mode}
    return out


class MqttPublisher:
    """``--publish mqtt://...``: decisions on ``PREFIX/decisions``, vehicle state on ``PREFIX/vehicle``."""

    def __init__(self, link: MqttLink, clock: Callable[[], float] = time.time) -> None:
        self.link = link
        self.clock = clock
        self.prefix = link.config.prefix
        self._next_vehicle_s = 0.0
        self.published = 0

    @classmethod
    def open(cls, config: MqttConfig, role: str = "fly", wait_s: float = 10.0) -> MqttPublisher:
        return cls(MqttLink(config, role=role).start(wait_s))

    def decision(self, record: DecisionRecord) -> None:
        self._send(f"{self.prefix}/decisions", {"time_unix_s": self.clock(), **record.to_json()})

    def vehicle(self, session: Session) -> None:
        """The vehicle state, at most every :data:`VEHICLE_PERIOD_S` of wall time."""
        now = self.clock()
        if now < self._next_vehicle_s:
            return
        state = vehicle_state(session.telemetry, now)
        if state is not None:
            self._next_vehicle_s = now + VEHICLE_PERIOD_S
            self._send(f"{self.prefix}/vehicle", state)

    def track(self, report: TrackReport) -> None:
        self.link.publish(track_topic(self.prefix, report.icao), encode_track(report), QOS_STREAM)
        self.published += 1

    def _send(self, topic: str, data: dict[str, Any]) -> None:
        self.link.publish(topic, json.dumps(data).encode(), QOS_STREAM)
        self.published += 1

    def close(self) -> None:
        self.link.close()


@dataclass
class AdsbRelay:
    """ADSB_VEHICLE frames -> track reports (``icsrl bridge``), one ``seq`` counter per ICAO."""

    seq: dict[int, int] = field(default_factory=dict)

    def report(self, msg: mav.MAVLink_message, now_unix_s: float) -> TrackReport | None:
        """The track report of one ADSB_VEHICLE, stamped ``now_unix_s`` (ADSB carries no time);
        None when it has no valid coordinates."""
        from pymavlink.dialects.v20 import ardupilotmega as mav

        from icsrl_mav.link.telemetry import ADSB_HEADING_INVALID

        if msg.flags & mav.ADSB_FLAGS_VALID_COORDS == 0:
            return None
        icao = int(msg.ICAO_address)
        seq = self.seq.get(icao, -1) + 1
        self.seq[icao] = seq
        speed = msg.hor_velocity / 100.0
        heading = math.radians(msg.heading / 100.0) if msg.heading != ADSB_HEADING_INVALID else 0.0
        callsign = msg.callsign.decode(errors="replace") if isinstance(msg.callsign, bytes) else msg.callsign
        return TrackReport(
            icao,
            seq,
            now_unix_s,
            msg.altitude / 1000.0,
            speed * math.cos(heading),
            speed * math.sin(heading),
            lat_deg=msg.lat * 1e-7,
            lon_deg=msg.lon * 1e-7,
            ver_velocity_m_s=msg.ver_velocity / 100.0,
            callsign=callsign.rstrip("\x00").strip(),
        )
