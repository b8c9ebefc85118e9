"""MQTT: hostile tracks in, decisions and vehicle state out, over a broker (the edge).

Built on aiomqtt (the maintained successor of asyncio-mqtt; asyncio-mqtt 0.16 fails against
paho-mqtt 2.x: ``'Client' object has no attribute 'message_retry_set'``). The fly loop is
synchronous, so :class:`MqttLink` runs the client in a background thread with its own asyncio
loop and hands messages over through thread-safe queues:

- received messages (topic, payload, wall time) wait in a bounded inbox for :meth:`MqttLink.drain`,
  which drops its oldest message when full (counted in :attr:`MqttLink.dropped_incoming`);
- :meth:`MqttLink.publish` queues a message (from any thread: the outbox is behind a lock); QoS 0
  streams drop their oldest message when the outbox is full (a broker that is away must not grow
  our memory);
- a retained status topic ``PREFIX/status/<client id>`` says ``online`` on every connect; the
  broker publishes the Last Will, ``offline`` (retained), when we vanish, and :meth:`MqttLink.close`
  says ``offline`` itself; QoS 1 for it, QoS 0 for tracks, decisions and vehicle state;
- a lost broker is retried with backoff (0.5 s, doubling up to 8 s) until it is back, the
  subscriptions renewed; a refused login or subscription is a :class:`LinkError` on the first
  connect (later ones retry, as the broker's password file or ACL may be fixed meanwhile).

:class:`MqttThreats` is ``icsrl fly --threats mqtt://...``: tracks parsed by
:mod:`icsrl_mav.link.mqtt.schema` become :class:`~icsrl_mav.pipeline.HostileMeasurement` in the
vehicle's local frame and time. :class:`MqttPublisher` is ``--publish mqtt://...`` and the
publishing half of ``icsrl bridge``. See docs/mqtt.md.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import math
import os
import ssl
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from icsrl_mav.errors import ConfigError, LinkError
from icsrl_mav.geo import NedFrame
from icsrl_mav.link.mqtt.schema import (
    TRACKS_LEVEL,
    FeedLimits,
    FeedStats,
    Rejection,
    TrackOrder,
    TrackReport,
    encode_track,
    parse_track,
    read_json,
    track_topic,
    tracks_filter,
)
from icsrl_mav.pipeline import DecisionRecord, HostileMeasurement

QOS_STREAM = 0
"""Tracks, decisions, vehicle state: a lost message is superseded by the next one."""
QOS_STATUS = 1
"""The retained status and its Last Will, and commands: must arrive."""
COMMANDS = ("stop",)
"""What ``PREFIX/command`` may say: ``{"command": "stop"}`` ends the mission as SIGTERM does."""
PASSWORD_ENV = "ICSRL_MQTT_PASSWORD"
"""Where the password is read from when the URL names a user but no password (keeps it off ``ps``)."""
AUTH_REFUSED_CODES = frozenset({4, 5, 134, 135})
"""CONNACK codes of a refused login: MQTT 3.1.1 bad user/password and not authorised, and v5's."""
CLOCK_TOLERANCE_S = 0.2
"""A report up to this far after a decision (our clock against the feed's, plus one loop tick) counts
as measured at the decision time rather than from its future."""
VEHICLE_PERIOD_S = 0.2
"""Vehicle state is published at most every 0.2 s (wall time)."""
MAX_MESSAGES_PER_TICK = 250
"""Messages :meth:`MqttThreats.report` parses per fly loop tick at most (5,000 msg/s at 20 Hz);
the rest wait in the inbox, whose oldest go when it is full."""
MAX_PARSE_S_PER_TICK = 0.02
"""Wall time :meth:`MqttThreats.report` spends parsing per tick at most (checked every
:data:`PARSE_BATCH` messages): a flood of costly messages cannot starve the setpoint stream."""
PARSE_BATCH = 25
PRIORITY_INBOX_SIZE = 100
"""Messages of :attr:`MqttLink.priority_topics` (commands) waiting at most, in their own inbox."""
FLUSH_BATCH = 200
"""QoS 0 messages sent at once by the MQTT thread (their writes shared; see :meth:`MqttLink._take_batch`)."""
LOGGER = logging.getLogger(__package__)  # icsrl_mav.link.mqtt, as before the split
"""paho's and aiomqtt's log (silent unless configured): what matters is said through :meth:`MqttLink.events`."""
LOGGER.addHandler(logging.NullHandler())


@dataclass(frozen=True)
class MqttConfig:
    """One broker connection (``mqtt://[USER[:PASS]@]HOST[:PORT]/PREFIX[?ca=...]`` maps onto it)."""

    host: str
    port: int = 1883
    prefix: str = "icsrl"
    """Topic prefix: ``PREFIX/tracks/<ICAO>``, ``PREFIX/decisions``, ``PREFIX/vehicle``, ``PREFIX/status/<id>``."""
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: bool = False
    """TLS (``mqtts://``, default port 8883), verified against ``ca_file`` or the system's CAs."""
    ca_file: str | None = None
    cert_file: str | None = None
    """Client certificate (with ``key_file``) for brokers that require one."""
    key_file: str | None = None
    tls_insecure: bool = False
    """Skip the broker's host name check (self-signed test brokers only)."""
    client_id: str = ""
    """Empty: ``icsrl-<role>-<random>``."""
    keepalive_s: int = 10
    connect_timeout_s: float = 5.0
    backoff_first_s: float = 0.5
    backoff_max_s: float = 8.0
    inbox_size: int = 1_000
    """Received messages waiting for the fly loop; full, the oldest goes (0.2 s of a 5,000 msg/s flood)."""
    outbox_size: int = 1_000

    def __post_init__(self) -> None:
        if not self.host:
            raise ConfigError("MqttConfig: host is empty")
        if not 0 < self.port < 65536:
            raise ConfigError(f"MqttConfig: port must be in 1..65535, got {self.port}")
        if not self.prefix or any(c in self.prefix for c in "+#") or self.prefix.startswith("/"):
            raise ConfigError(f"MqttConfig: prefix {self.prefix!r} must be a topic path without + or #")
        if self.inbox_size < 1 or self.outbox_size < 1:
            raise ConfigError(
                f"MqttConfig: inbox_size and outbox_size must be >= 1, got {self.inbox_size}, {self.outbox_size}"
            )
        if self.keepalive_s < 1:
            raise ConfigError(f"MqttConfig: keepalive_s must be >= 1, got {self.keepalive_s}")
        if not 0 < self.backoff_first_s <= self.backoff_max_s:
            raise ConfigError(
                "MqttConfig: need 0 < backoff_first_s <= backoff_max_s, "
                f"got {self.backoff_first_s}, {self.backoff_max_s}"
            )
        if (self.cert_file is None) != (self.key_file is None):
            raise ConfigError("MqttConfig: cert_file and key_file go together")

    @classmethod
    def from_url(cls, url: str, **overrides: Any) -> MqttConfig:
        """Parse ``mqtt://`` or ``mqtts://[USER[:PASS]@]HOST[:PORT]/PREFIX[?ca=F&cert=F&key=F&insecure=1&client_id=X]``.

        A user without a password in the URL takes it from ``$ICSRL_MQTT_PASSWORD``.
        """
        parts = urlsplit(url)
        if parts.scheme not in ("mqtt", "mqtts"):
            raise ConfigError(f"{url!r}: expected mqtt://[USER:PASS@]HOST:PORT/PREFIX (or mqtts:// for TLS)")
        try:
            port = parts.port
        except ValueError as exc:
            raise ConfigError(f"{redact(url)}: bad port ({exc})") from None
        tls = parts.scheme == "mqtts"
        query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        unknown = set(query) - {"ca", "cert", "key", "insecure", "client_id"}
        if unknown:
            raise ConfigError(
                f"{redact(url)}: unknown option(s) {sorted(unknown)}; known: ca, cert, key, insecure, client_id"
            )
        if not tls and query.keys() & {"ca", "cert", "key", "insecure"}:
            raise ConfigError(f"{redact(url)}: TLS options need mqtts://")
        username = unquote(parts.username) if parts.username else None
        password = unquote(parts.password) if parts.password is not None else None
        if username is not None and password is None:
            password = os.environ.get(PASSWORD_ENV)
        values: dict[str, Any] = {
            "host": parts.hostname or "",
            "port": port or (8883 if tls else 1883),
            "prefix": parts.path.strip("/") or "icsrl",
            "username": username,
            "password": password,
            "tls": tls,
            "ca_file": query.get("ca"),
            "cert_file": query.get("cert"),
            "key_file": query.get("key"),
            "tls_insecure": query.get("insecure", "0") in ("1", "true", "yes"),
            "client_id": query.get("client_id", ""),
        }
        return cls(**(values | overrides))

    @property
    def address(self) -> str:
        """``mqtt://USER@HOST:PORT/PREFIX``, never with the password (for messages)."""
        user = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{self.host}:{self.port}/{self.prefix}"

    def tls_context(self) -> ssl.SSLContext | None:
        if not self.tls:
            return None
        try:
            context = ssl.create_default_context(cafile=self.ca_file)
            if self.cert_file is not None:
                context.load_cert_chain(self.cert_file, self.key_file)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigError(f"{self.address}: TLS files: {exc}") from None
        if self.tls_insecure:
            context.check_hostname = False
        return context


def redact(url: str) -> str:
    """``url`` with any password replaced by ``***``."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
    return parts._replace(netloc=netloc).geturl()


def status_payload(state: str, client_id: str, role: str) -> bytes:
    return json.dumps({"state": state, "client_id": client_id, "role": role, "time_unix_s": time.time()}).encode()


class _Refused(Exception):
    """The broker said no (login or subscription): fatal on the first connect."""


@dataclass
class _Outgoing:
    topic: str
    payload: bytes
    qos: int
    retain: bool


class MqttLink:
    """An MQTT client in a daemon thread with its own asyncio loop; thread-safe in and out.

    ``subscriptions`` are ``(topic filter, QoS)`` pairs renewed on every connect. Start with
    :meth:`start` (raises :class:`LinkError` when the broker refuses or cannot be reached),
    end with :meth:`close`.
    """

    def __init__(
        self,
        config: MqttConfig,
        subscriptions: Sequence[tuple[str, int]] = (),
        role: str = "fly",
        priority_topics: Sequence[str] = (),
    ) -> None:
        self.config = config
        self.priority_topics = frozenset(priority_topics)
        """Topics (e.g. ``PREFIX/command``) whose messages wait in their own inbox, read first:
        a flood on the others cannot push them out."""
        self.role = role
        self.client_id = config.client_id or f"icsrl-{role}-{uuid.uuid4().hex[:8]}"
        self.status_topic = f"{config.prefix}/status/{self.client_id}"
        self.subscriptions = tuple(subscriptions)
        self.connects = 0
        """Successful connections so far (1 after :meth:`start`; more after each reconnect)."""
        self.drops = 0
        self.dropped_outgoing = 0
        self.dropped_incoming = 0
        """Received messages the inbox dropped (its oldest, when full) before the loop read them."""
        self.connected = threading.Event()
        self._inbox: collections.deque[tuple[str, bytes, float]] = collections.deque(maxlen=config.inbox_size)
        self._priority: collections.deque[tuple[str, bytes, float]] = collections.deque(maxlen=PRIORITY_INBOX_SIZE)
        self._outbox: collections.deque[_Outgoing] = collections.deque()
        self._outbox_lock = threading.Lock()
        """Guards :attr:`_outbox`: :meth:`publish` (any thread) scans and deletes in it while the
        MQTT thread takes from its head (issue 26: "deque mutated during iteration")."""
        self.sent = 0
        """Messages handed to the broker connection (each counted once, after its send)."""
        self._events: collections.deque[str] = collections.deque(maxlen=100)
        self._error: str | None = None
        self._fatal = threading.Event()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._tls: ssl.SSLContext | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._stopping: asyncio.Event | None = None
        self._lost_at: float | None = None
        self.last_outage_s: float | None = None
        """How long the last broker outage lasted (wall s, from the loss to the next connect)."""

    # --- the synchronous side -----------------------------------------------------------------
    def start(self, wait_s: float = 10.0) -> MqttLink:
        """Connect (in the background thread) and wait for the first connection."""
        self._tls = self.config.tls_context()  # bad TLS files: a ConfigError here, not in the thread
        self._thread = threading.Thread(target=self._thread_main, name=f"mqtt-{self.role}", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not self.connected.is_set() and not self._fatal.is_set():
            self.connected.wait(0.05)
        if self._fatal.is_set() or not self.connected.is_set():
            why = self._error or "no CONNACK from the broker; a TLS listener needs mqtts://"
            self.close(wait_s=1.0)
            if not self._fatal.is_set():
                why = f"not connected within {wait_s:g} s ({why})"
            raise LinkError(f"MQTT broker {self.config.address}: {why}")
        return self

    def publish(self, topic: str, payload: bytes, qos: int = QOS_STREAM, retain: bool = False) -> None:
        """Queue a message (never blocks for long; safe from any thread); the oldest queued QoS 0
        message goes when the outbox is full."""
        item = _Outgoing(topic, payload, qos, retain)
        with self._outbox_lock:
            if len(self._outbox) >= self.config.outbox_size:
                self._drop_oldest_stream_message()
            was_empty = not self._outbox
            self._outbox.append(item)
        if was_empty:  # else the MQTT thread has not taken the earlier ones yet: it will take this too
            self._call(lambda: self._wake.set() if self._wake is not None else None)

    def _drop_oldest_stream_message(self) -> None:
        """With :attr:`_outbox_lock` held: drop the oldest QoS 0 message queued, if any."""
        for i, queued in enumerate(self._outbox):
            if queued.qos == QOS_STREAM:
                del self._outbox[i]
                self.dropped_outgoing += 1
                return

    def drain(self, max_messages: int | None = None) -> list[tuple[str, bytes, float]]:
        """The messages received since the last call, oldest first, at most ``max_messages``:
        (topic, payload, wall time of receipt)."""
        out = []
        for inbox in (self._priority, self._inbox):
            while inbox and (max_messages is None or len(out) < max_messages):
                out.append(inbox.popleft())
        return out

    def events(self) -> list[str]:
        """What happened to the connection since the last call (connected, lost, back), as text."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def close(self, wait_s: float = 5.0) -> None:
        """Say ``offline`` (retained), disconnect and end the thread."""
        self._closing.set()  # seen by the thread even before its loop runs
        self._call(lambda: self._stopping.set() if self._stopping is not None else None)
        if self._thread is not None:
            self._thread.join(timeout=wait_s)

    def _call(self, fn: Callable[[], None]) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed in between
                loop.call_soon_threadsafe(fn)

    # --- the asyncio side ---------------------------------------------------------------------
    def _thread_main(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        import aiomqtt
        from aiomqtt.exceptions import MqttConnectError

        self._loop = asyncio.get_running_loop()
        self._wake, self._stopping = asyncio.Event(), asyncio.Event()
        if self._outbox:
            self._wake.set()
        c = self.config
        backoff = c.backoff_first_s
        will = aiomqtt.Will(self.status_topic, status_payload("offline", self.client_id, self.role), QOS_STATUS, True)
        while not (self._stopping.is_set() or self._closing.is_set()):
            client = aiomqtt.Client(
                c.host,
                c.port,
                username=c.username,
                password=c.password,
                identifier=self.client_id,
                logger=LOGGER,
                will=will,
                keepalive=c.keepalive_s,
                timeout=c.connect_timeout_s,
                tls_context=self._tls,
                tls_insecure=c.tls_insecure if c.tls else None,
            )
            try:
                async with client:
                    await self._connected(client)
                    backoff = c.backoff_first_s
                    if await self._serve(client):
                        return
            except aiomqtt.MqttCodeError as exc:
                refused = isinstance(exc, MqttConnectError) and _code(exc.rc) in AUTH_REFUSED_CODES
                self._lost(f"login refused for user {c.username!r}: {exc}" if refused else str(exc), fatal=refused)
            except _Refused as exc:
                self._lost(str(exc), fatal=True)
            except aiomqtt.MqttError as exc:
                why = str(exc) or type(exc).__name__
                self._lost(f"TLS: {why}" if why.startswith("[SSL") else why, fatal=why.startswith("[SSL"))
            if self._fatal.is_set() or self._closing.is_set():
                return
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), timeout=backoff)
            backoff = min(2.0 * backoff, c.backoff_max_s)

    async def _connected(self, client: Any) -> None:
        for topic, qos in self.subscriptions:  # before saying online: online means listening
            granted = await client.subscribe(topic, qos)
            if any(_code(g) >= 0x80 for g in granted):
                raise _Refused(f"subscription to {topic!r} refused by the broker (not allowed by its ACL?)")
        await client.publish(
            self.status_topic, status_payload("online", self.client_id, self.role), qos=QOS_STATUS, retain=True
        )
        self.connects += 1
        if self._lost_at is not None:
            self.last_outage_s = time.monotonic() - self._lost_at
            self._events.append(f"broker back after {self.last_outage_s:.1f} s (connection {self.connects})")
            self._lost_at = None
        else:
            self._events.append(f"connected to {self.config.address} as {self.client_id}")
        self.connected.set()

    async def _serve(self, client: Any) -> bool:
        """Receive and send until the broker goes (MqttError) or :meth:`close` (True)."""
        assert self._stopping is not None
        tasks = {
            asyncio.create_task(self._receive(client)),
            asyncio.create_task(self._send(client)),
        }
        stop = asyncio.create_task(self._stopping.wait())
        try:
            done, _ = await asyncio.wait({*tasks, stop}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (*tasks, stop):
                task.cancel()
            await asyncio.gather(*tasks, stop, return_exceptions=True)
        if stop in done:
            await self._flush(client)
            await client.publish(
                self.status_topic, status_payload("offline", self.client_id, self.role), qos=QOS_STATUS, retain=True
            )
            return True
        for task in done & tasks:
            task.result()  # the MqttError that ended it
        return False

    async def _receive(self, client: Any) -> None:
        async for message in client.messages:
            payload = message.payload if isinstance(message.payload, bytes) else str(message.payload).encode()
            topic = message.topic.value
            inbox = self._priority if topic in self.priority_topics else self._inbox
            if len(inbox) == inbox.maxlen:
                self.dropped_incoming += 1  # the append below drops the oldest
            inbox.append((topic, payload, time.time()))

    async def _send(self, client: Any) -> None:
        assert self._wake is not None
        while True:  # first what waited for this connection; then on each wake (publish() into an empty outbox)
            self._wake.clear()
            await self._flush(client)
            await self._wake.wait()

    async def _flush(self, client: Any) -> None:
        """Send the outbox, oldest first, in batches (:meth:`_take_batch`). Messages in flight are
        out of the outbox (no other thread can drop them meanwhile); those not yet handed to the
        connection when the send fails or is cancelled go back to its head, in order."""
        while batch := self._take_batch():
            handed = [False] * len(batch)
            try:
                results = await asyncio.gather(
                    *(_hand_over(client, m, handed, i) for i, m in enumerate(batch)), return_exceptions=True
                )
            except BaseException:  # cancelled: close() (its flush sends the rest), or the receiver's error
                stream = batch[0].qos == QOS_STREAM  # a QoS 1 message goes back even when handed: it must arrive
                self._put_back([m for m, h in zip(batch, handed, strict=True) if not (h and stream)])
                self.sent += sum(handed) if stream else 0
                raise
            failed = [m for m, r in zip(batch, results, strict=True) if isinstance(r, BaseException)]
            self.sent += len(batch) - len(failed)
            if failed:  # a lost broker: sent after the reconnect
                self._put_back(failed)
                raise next(r for r in results if isinstance(r, BaseException))

    def _take_batch(self) -> list[_Outgoing]:
        """The outbox's head: up to :data:`FLUSH_BATCH` QoS 0 messages in a row, or one QoS 1.

        Awaited one at a time, each send waits for its own socket write: an MqttLink published
        ~900 msg/s on a loaded 2-core machine, below a 2,000 msg/s feed; together they share writes."""
        with self._outbox_lock:
            if not self._outbox:
                return []
            if self._outbox[0].qos != QOS_STREAM:
                return [self._outbox.popleft()]
            batch = []
            while self._outbox and self._outbox[0].qos == QOS_STREAM and len(batch) < FLUSH_BATCH:
                batch.append(self._outbox.popleft())
            return batch

    def _put_back(self, items: list[_Outgoing]) -> None:
        with self._outbox_lock:
            self._outbox.extendleft(reversed(items))

    def _lost(self, why: str, fatal: bool = False) -> None:
        self.connected.clear()
        if self.connects == 0:
            self._error = why
            if fatal:
                self._fatal.set()
            return
        if self._lost_at is None:
            self._lost_at = time.monotonic()
            self.drops += 1
            self._events.append(f"broker connection lost ({why}); retrying with backoff")


async def _hand_over(client: Any, item: _Outgoing, handed: list[bool], i: int) -> None:
    """Publish ``item``, marking ``handed[i]``: ``client.publish`` hands the message to the
    connection before its first await, so a marked message is on its way even if cancelled."""
    handed[i] = True
    await client.publish(item.topic, item.payload, qos=item.qos, retain=item.retain)


def _code(rc: Any) -> int:
    value = getattr(rc, "value", rc)
    return int(value) if isinstance(value, int) else -1


# --- tracks in ------------------------------------------------------------------------------------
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

    def report(self, session: Any) -> list[str]:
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

    def take(self, topic: str, payload: bytes, now_unix_s: float, telemetry: Any) -> Rejection | None:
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


# --- decisions and vehicle state out --------------------------------------------------------------
def vehicle_state(telemetry: Any, now_unix_s: float) -> dict[str, Any] | None:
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

    def vehicle(self, session: Any) -> None:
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

    def report(self, msg: Any, now_unix_s: float) -> TrackReport | None:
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


# --- icsrl fly's MQTT side ----------------------------------------------------------------------
def is_mqtt_url(text: str | None) -> bool:
    return text is not None and text.startswith(("mqtt://", "mqtts://"))


@dataclass
class FlyMqtt:
    """What ``icsrl fly --threats mqtt://... --publish mqtt://...`` opened (either may be None)."""

    feed: MqttThreats | None = None
    publisher: MqttPublisher | None = None

    @property
    def active(self) -> bool:
        return self.feed is not None or self.publisher is not None

    def summary(self) -> dict[str, Any]:
        """For the mission summary (``--json``): the feed's counts, each link's connects and drops."""
        out: dict[str, Any] = {}
        if self.feed is not None and self.feed.link is not None:
            link = self.feed.link
            out["threats"] = {
                "broker": link.config.address,
                "connects": link.connects,
                "dropped": link.dropped_incoming,
                **self.feed.stats.summary(),
            }
        if self.publisher is not None:
            link = self.publisher.link
            out["publish"] = {
                "broker": link.config.address,
                "connects": link.connects,
                "published": self.publisher.published,
                "dropped": link.dropped_outgoing,
            }
        return out

    def close(self) -> None:
        for part in (self.feed, self.publisher):
            if part is not None:
                part.close()


def open_mqtt(threats: str | None, publish: str | None, wait_s: float = 10.0) -> FlyMqtt:
    """Connect what ``--threats`` (when an MQTT URL) and ``--publish`` name; ConfigError or LinkError."""
    threats_config = MqttConfig.from_url(threats) if is_mqtt_url(threats) else None
    publish_config = MqttConfig.from_url(publish) if publish is not None else None
    out = FlyMqtt()
    try:
        if threats_config is not None:
            out.feed = MqttThreats.open(threats_config, wait_s)
        if publish_config is not None:
            out.publisher = MqttPublisher.open(publish_config, "fly", wait_s)
    except BaseException:
        out.close()
        raise
    return out
