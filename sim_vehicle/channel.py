"""One link's view of the vehicle, like one of ArduPilot's ``GCS_MAVLINK`` channels.

Each channel has its own telemetry stream rates (SET_MESSAGE_INTERVAL on a link changes that
link's streams only) and its own queue of messages to send. Replies to a request go to the
channel it came in on; events (STATUSTEXT, a changed parameter) go to every channel
(:class:`Router`). No sockets here: the server drains :attr:`Channel.outbox` onto its link.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.config import DEFAULT_RATES_HZ

MAX_INTERVAL_US = 2_000_000_000.0
"""Longest stream interval (MESSAGE_INTERVAL.interval_us is an int32)."""


class Channel:
    """Stream schedule (vehicle time) and outgoing queue of one link."""

    def __init__(self, rates_hz: dict[str, float], t_s: float) -> None:
        self.outbox: list[mav.MAVLink_message] = []
        self.defaults_hz = rates_hz
        """The configured rates SET_MESSAGE_INTERVAL(id, 0) restores."""
        self.intervals_s: dict[str, float] = {}
        """Stream interval by message name (s of vehicle time; 0 = off)."""
        self.next_due_s: dict[str, float] = {}
        self._next_any_due_s = t_s
        for name in DEFAULT_RATES_HZ:
            self.set_rate(name, rates_hz.get(name, 0.0), t_s)

    def set_rate(self, name: str, rate_hz: float, t_s: float) -> None:
        """Stream ``name`` at ``rate_hz`` from now on (0 or less: off); the first one is due now."""
        self.intervals_s[name] = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.next_due_s[name] = t_s
        self._next_any_due_s = t_s

    def set_interval_us(self, name: str, interval_us: float, t_s: float, min_interval_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 the default rate, else the interval
        (clamped to one physics tick and the int32 range)."""
        if interval_us < 0:
            self.set_rate(name, 0.0, t_s)
        elif interval_us == 0:
            self.set_rate(name, self.defaults_hz.get(name, DEFAULT_RATES_HZ[name]), t_s)
        else:
            interval_us = min(max(interval_us, 1e6 * min_interval_s), MAX_INTERVAL_US)
            self.set_rate(name, 1e6 / interval_us, t_s)

    def due(self, t_s: float) -> list[str]:
        """Streams due at vehicle time ``t_s`` (each rescheduled one interval on, never in a burst)."""
        t = t_s + 1e-9
        if t < self._next_any_due_s:
            return []
        names = []
        for name, interval in self.intervals_s.items():
            if interval <= 0.0 or t < self.next_due_s[name]:
                continue
            next_due = self.next_due_s[name] + interval
            self.next_due_s[name] = next_due if next_due > t else t_s + interval
            names.append(name)
        active = [self.next_due_s[n] for n, i in self.intervals_s.items() if i > 0.0]
        self._next_any_due_s = min(active) - 1e-6 if active else math.inf
        return names


DEFAULT_CHANNEL = 0
"""The channel a router starts with (its queue is :attr:`Router.outbox`); a server replaces it
with one channel per link."""


class Router:
    """The vehicle's channels, and where each message goes: a reply to the channel that asked, an
    event to every channel (or, as :attr:`event_gate` decides, to its cause's channel only)."""

    def __init__(self, rates_hz: dict[str, float]) -> None:
        self.rates_hz = rates_hz
        self.channels: dict[int, Channel] = {DEFAULT_CHANNEL: Channel(rates_hz, 0.0)}
        """Per-link stream rates and queues, by channel id."""
        self._next_channel = DEFAULT_CHANNEL + 1
        self.reply_channel: int | None = None
        """The channel of the message being handled (replies go there); None: to every channel."""
        self.event_source: int | None = None
        """The channel whose message is being handled, outside physics ticks: the events it causes."""
        self.event_gate: Callable[[int], bool] | None = None
        """Asked before an event caused by a message from channel ``c`` goes to the other channels;
        False: it goes to ``c`` only (the server's per-link limit, :mod:`sim_vehicle.limits`)."""

    @property
    def outbox(self) -> list[mav.MAVLink_message]:
        """The queue of :data:`DEFAULT_CHANNEL` (a vehicle driven without a server)."""
        return self.channels[DEFAULT_CHANNEL].outbox

    def open_channel(self, t_s: float) -> int:
        """A new channel (a link connected at vehicle time ``t_s``) with the configured stream rates."""
        channel = self._next_channel
        self._next_channel += 1
        self.channels[channel] = Channel(self.rates_hz, t_s)
        return channel

    def close_channel(self, channel: int) -> None:
        self.channels.pop(channel, None)

    def send(self, msg: mav.MAVLink_message) -> None:
        """Queue ``msg`` on every channel (events, STATUSTEXT, a changed parameter); an event a
        message caused goes to the other channels only if :attr:`event_gate` allows it."""
        source = self.event_source
        if source is not None and self.event_gate is not None and not self.event_gate(source):
            self.send_to(source, [msg])
            return
        for ch in self.channels.values():
            ch.outbox.append(msg)

    def send_to(self, channel: int, msgs: list[mav.MAVLink_message]) -> None:
        ch = self.channels.get(channel)
        if ch is not None:
            ch.outbox.extend(msgs)

    def reply(self, msg: mav.MAVLink_message) -> None:
        """Queue ``msg`` on the channel that asked (every channel outside a handled message)."""
        if self.reply_channel is None:
            self.send(msg)
        else:
            self.send_to(self.reply_channel, [msg])

    def asking_channel(self) -> Channel | None:
        """The channel that asked (:data:`DEFAULT_CHANNEL` outside a handled message)."""
        return self.channels.get(DEFAULT_CHANNEL if self.reply_channel is None else self.reply_channel)

    @contextmanager
    def handling(self, channel: int) -> Iterator[None]:
        """While a message from ``channel`` is handled: replies and the events it causes are its."""
        self.reply_channel = self.event_source = channel
        try:
            yield
        finally:
            self.reply_channel = self.event_source = None

    @contextmanager
    def world_news(self) -> Iterator[None]:
        """While physics ticks run inside a handled message (a lockstep step): what they report is
        nobody's reply, so it goes to every channel."""
        source, self.event_source = self.event_source, None
        try:
            yield
        finally:
            self.event_source = source
