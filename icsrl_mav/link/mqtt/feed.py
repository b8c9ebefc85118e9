"""Tracks in: :class:`MqttThreats` is ``icsrl fly --threats mqtt://...``.

Tracks parsed by :mod:`icsrl_mav.link.mqtt.schema` become :class:`~icsrl_mav.pipeline.HostileMeasurement`
in the vehicle's local frame and time, within a parsing budget per fly loop tick; a ``stop`` on
``PREFIX/command`` ends the mission. See docs/mqtt.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from icsrl_mav.geo import NedFrame
from icsrl_mav.link.mqtt.client import MqttLink
from icsrl_mav.link.mqtt.config import QOS_STATUS, QOS_STREAM, MqttConfig
from icsrl_mav.link.mqtt.schema import (
    TRACKS_LEVEL,
    FeedLimits,
    FeedStats,
    Rejection,
    TrackOrder,
    TrackReport,
    parse_track,
    read_json,
    tracks_filter,
)
from icsrl_mav.pipeline import HostileMeasurement

if TYPE_CHECKING:  # types only: fly hands in its session
    from icsrl_mav.link.session import Session
    from icsrl_mav.link.telemetry import Telemetry

COMMANDS = ("stop",)
"""What ``PREFIX/command`` may say: ``{"command": "stop"}`` ends the mission as SIGTERM does."""
CLOCK_TOLERANCE_S = 0.2
"""A report up to this far after a decision (our clock against the feed's, plus one loop tick) counts
as measured at the decision time rather than from its future."""
MAX_MESSAGES_PER_TICK = 250
"""Messages :meth:`MqttThreats.report` parses per fly loop tick at most (5,000 msg/s at 20 Hz);
the rest wait in the inbox, whose oldest go when it is full."""
MAX_PARSE_S_PER_TICK = 0.02
"""Wall time :meth:`MqttThreats.report` spends parsing per tick at most (checked every
:data:`PARSE_BATCH` messages): a flood of costly messages cannot starve the setpoint stream."""
PARSE_BATCH = 25


class MqttThreats:
    """``--threats mqtt://...``: hostile tracks from the broker; the scenario state from the vehicle.

    :meth:`report` (once per loop tick) drains the link, parses every message, drops duplicates
    and late ones and places the rest in the vehicle's local NED (lat/lon about its home) and
    vehicle time: a report measured ``age`` wall seconds ago is stamped ``t - age`` on the
    vehicle clock (the feed and this machine must share UTC, e.g. by NTP). Rejected messages are
    counted in :attr:`stats`; the first ones of each kind are said, the loop goes on.
    """

    SAY_FIRST = 3
    """Rejections said per kind (all are counted)."""

    def __init__(
        self, link: MqttLink, limits: FeedLimits | None = None, clock: Callable[[], float] = time.time
    ) -> None:
        self.link = link
        self.limits = limits or FeedLimits()
        self.clock = clock
        self.order = TrackOrder(self.limits.max_tracks)
        self.stats = FeedStats()
        self.reports: dict[int, tuple[TrackReport, float]] = {}
        """icao -> (latest report kept, its vehicle time)."""
        self.frame: NedFrame | None = None
        self.command_topic = f"{link.config.prefix}/command" if link is not None else "icsrl/command"
        self.stop_reason: str | None = None
        """Set by a ``stop`` command: the mission ends (the vehicle left in its exit mode)."""

    @classmethod
    def open(cls, config: MqttConfig, wait_s: float = 10.0, limits: FeedLimits | None = None) -> MqttThreats:
        command = f"{config.prefix}/command"
        subscriptions = [(tracks_filter(config.prefix), QOS_STREAM), (command, QOS_STATUS)]
        return cls(MqttLink(config, subscriptions, role="fly", priority_topics=[command]).start(wait_s), limits)

    def report(self, session: Session) -> list[str]:
        """Take what arrived, within this tick's budget; the texts to say (connection events, the
        first rejections).

        1. forget the tracks not received for :attr:`FeedLimits.track_ttl_s`;
        2. parse at most :data:`MAX_MESSAGES_PER_TICK` messages, for at most
           :data:`MAX_PARSE_S_PER_TICK` (the rest wait in the link's bounded inbox).
        """
        texts = [f"mqtt: {e}" for e in self.link.events()] if self.link is not None else []
        now = self.clock()
        self.expire(now)
        if self.link is None:
            return texts
        deadline, taken = time.monotonic() + MAX_PARSE_S_PER_TICK, 0
        while taken < MAX_MESSAGES_PER_TICK and time.monotonic() < deadline:
            batch = self.link.drain(min(PARSE_BATCH, MAX_MESSAGES_PER_TICK - taken))
            if not batch:
                break
            taken += len(batch)
            for topic, payload, _ in batch:
                if topic == self.command_topic:
                    texts.append(f"mqtt: {self.command(payload)}")
                    continue
                rejection = self.take(topic, payload, now, session.telemetry)
                if rejection is not None and self.stats.rejected[rejection.kind] <= self.SAY_FIRST:
                    texts.append(f"mqtt: rejected {rejection}")
        return texts

    def expire(self, now_unix_s: float) -> None:
        """Forget every track not received for :attr:`FeedLimits.track_ttl_s` (wall s)."""
        for icao in self.order.expire(now_unix_s, self.limits.track_ttl_s):
            self.reports.pop(icao, None)
            self.stats.expired += 1

    def command(self, payload: bytes) -> str:
        """A message on ``PREFIX/command``: ``{"command": "stop"}`` sets :attr:`stop_reason`; what it did."""
        data = read_json(self.command_topic, payload)
        name = data.get("command") if isinstance(data, dict) else None
        if name not in COMMANDS:
            why = data.reason if isinstance(data, Rejection) else f"unknown command {payload[:80]!r}"
            rejection = Rejection(self.command_topic, "command", f"{why}; known: {COMMANDS}")
            self.stats.reject(rejection)
            return f"rejected {rejection}"
        self.stop_reason = f"MQTT command stop on {self.command_topic}"
        return f"command stop on {self.command_topic}: ending the mission"

    def take(self, topic: str, payload: bytes, now_unix_s: float, telemetry: Telemetry) -> Rejection | None:
        """One message: kept as its track's latest report (None), or counted and returned as rejected."""
        if telemetry.home is not None and (self.frame is None or self.frame.home != telemetry.home):
            self.frame = NedFrame(telemetry.home)
        newcomer = self.refuse_newcomer(topic, now_unix_s)
        if newcomer is not None:
            self.stats.reject(newcomer)
            return newcomer
        item = parse_track(topic, payload, now_unix_s, self.limits)
        if isinstance(item, TrackReport) and item.geodetic and self.frame is None:
            item = Rejection(topic, "not_placeable", "lat/lon before the vehicle reported its home")
        if isinstance(item, TrackReport):
            if item.icao not in self.order.last and len(self.order.last) >= self.limits.max_tracks:
                self.expire(now_unix_s)  # full: make room from the stale ones before refusing
            refused = self.order.admit(topic, item, now_unix_s)
            if refused is None:
                self.stats.accepted += 1
                self.reports[item.icao] = (item, telemetry.t_s - (now_unix_s - item.time_unix_s))
                return None
            item = refused
        self.stats.reject(item)
        return item

    def refuse_newcomer(self, topic: str, now_unix_s: float) -> Rejection | None:
        """``too_many_tracks`` for a message on the topic of a new address while
        :attr:`FeedLimits.max_tracks` are kept (after forgetting the stale ones), judged from the
        topic alone: a flood of new addresses costs a topic split per message, not a JSON parse
        (70 us a message at load 11 on 2 cores, a third of fly's loop tick at 2,000 msg/s)."""
        kept = self.order.last
        if len(kept) < self.limits.max_tracks:
            return None
        icao = _topic_icao(topic)
        if icao is None or icao in kept:
            return None  # not a track topic (parse_track says why), or a kept track's report
        self.expire(now_unix_s)
        if len(kept) < self.limits.max_tracks:
            return None
        return Rejection(
            topic, "too_many_tracks", f"a new track while {len(kept)} are kept (limit {self.limits.max_tracks})"
        )

    def hostiles_at(self, t_s: float) -> list[HostileMeasurement]:
        """Every track's latest report, in local NED, stamped on the vehicle clock (decision time ``t_s``)."""
        out = []
        for report, t_report in self.reports.values():
            if t_s < t_report <= t_s + CLOCK_TOLERANCE_S:
                t_report = t_s
            if report.geodetic:
                assert self.frame is not None and report.lat_deg is not None and report.lon_deg is not None
                north, east, _ = self.frame.to_ned(report.lat_deg, report.lon_deg, report.altitude_m)
            else:
                assert report.north_m is not None and report.east_m is not None
                north, east = report.north_m, report.east_m
            out.append(HostileMeasurement(report.icao, t_report, north, east, report.vn_m_s, report.ve_m_s))
        return out

    def close(self) -> None:
        if self.link is not None:
            self.link.close()


def _topic_icao(topic: str) -> int | None:
    """The ICAO address of a ``.../tracks/<ICAO hex>`` topic, None for any other topic."""
    parts = topic.rsplit("/", 2)
    if len(parts) < 2 or parts[-2] != TRACKS_LEVEL:
        return None
    try:
        return int(parts[-1], 16)
    except ValueError:
        return None
