"""The MQTT client: one broker connection in a background thread, thread-safe in and out.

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

See docs/mqtt.md.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import ssl
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mqtt.config import QOS_STATUS, QOS_STREAM, MqttConfig

AUTH_REFUSED_CODES = frozenset({4, 5, 134, 135})
"""CONNACK codes of a refused login: MQTT 3.1.1 bad user/password and not authorised, and v5's."""
PRIORITY_INBOX_SIZE = 100
"""Messages of :attr:`MqttLink.priority_topics` (commands) waiting at most, in their own inbox."""
FLUSH_BATCH = 200
"""QoS 0 messages sent at once by the MQTT thread (their writes shared; see :meth:`MqttLink._take_batch`)."""
LOGGER = logging.getLogger(__package__)  # icsrl_mav.link.mqtt, as before the split
"""paho's and aiomqtt's log (silent unless configured): what matters is said through :meth:`MqttLink.events`."""
LOGGER.addHandler(logging.NullHandler())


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
