"""Hostile MQTT input that used to break ``icsrl fly --threats mqtt://`` (issue 24), bounded now.

- deeply nested JSON (4,000 ``[`` ended fly with RecursionError): refused by kind, ``too_deep``
  on a track topic, ``command`` on ``PREFIX/command``;
- a flood of distinct ICAO addresses (state grew without bound): at most ``FeedLimits.max_tracks``
  tracks kept, each forgotten ``track_ttl_s`` after its last report, newcomers beyond the cap
  refused (``too_many_tracks``), the parsing per loop tick bounded, the inbox dropping its oldest;
- publishing from several threads while the MQTT thread drains (issue 26: the outbox raised
  "deque mutated during iteration"): the outbox is behind a lock, nothing lost or raised.

The pure cases first, then the same through a real Mosquitto (tests/mosquitto.py, loopback).
"""

from __future__ import annotations

import asyncio
import json
import random
import sys
import threading
import time
from collections.abc import AsyncIterator
from types import SimpleNamespace

import pytest
from mosquitto import Mosquitto  # tests/mosquitto.py
from mqtt_raw import RawPublisher  # tests/mqtt_raw.py

from icsrl_mav.link.mqtt import MAX_MESSAGES_PER_TICK, MqttConfig, MqttLink, MqttThreats
from icsrl_mav.link.mqtt.schema import (
    MAX_JSON_DEPTH,
    REJECTION_KINDS,
    FeedLimits,
    Rejection,
    TrackOrder,
    TrackReport,
    encode_track,
    parse_track,
    track_topic,
)
from icsrl_mav.link.telemetry import Telemetry

NOW = 1_765_801_234.0
NESTED = (b"[" * 4000, b"{" * 4000, b'{"a":' * 800, b"[{" * 2000, b"[[]," * 1000)
"""Each under the 4 KiB limit and thousands of levels deep (the probe's was the first)."""


def report(icao: int, seq: int, t: float) -> TrackReport:
    return TrackReport(icao, seq, t, 100.0, 1.0, 2.0, north_m=300.0, east_m=400.0)


# --- pure -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("payload", NESTED, ids=["list", "object", "keys", "mixed", "siblings"])
def test_deeply_nested_json_is_rejected_by_kind_not_raised(payload: bytes) -> None:
    assert len(payload) <= 4096
    r = parse_track("icsrl/tracks/000001", payload, NOW)
    assert isinstance(r, Rejection) and r.kind == "too_deep", r
    feed = MqttThreats(None)
    assert "rejected" in feed.command(payload) and feed.stop_reason is None
    assert feed.stats.rejected["command"] == 1 and "nested" in feed.stats.last_reason["command"]


def test_nesting_up_to_the_limit_and_brackets_in_strings_are_read() -> None:
    base = json.loads(encode_track(report(0xC1C500, 1, NOW)))
    deep = json.loads("[" * (MAX_JSON_DEPTH - 1) + "]" * (MAX_JSON_DEPTH - 1))  # + the message: the limit
    for extra in (deep, "[" * 3000, "{" * 3000):
        r = parse_track("icsrl/tracks/C1C500", json.dumps(base | {"extra": extra}).encode(), NOW)
        assert isinstance(r, TrackReport), r
    too_deep = json.loads("[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH)
    r = parse_track("icsrl/tracks/C1C500", json.dumps(base | {"extra": too_deep}).encode(), NOW)
    assert isinstance(r, Rejection) and r.kind == "too_deep", r
    assert "too_deep" in REJECTION_KINDS and "too_many_tracks" in REJECTION_KINDS
    unbalanced = parse_track("icsrl/tracks/C1C500", b'{"a": [[[1', NOW)
    assert isinstance(unbalanced, Rejection) and unbalanced.kind == "not_json", unbalanced


def test_track_order_caps_the_tracks_and_forgets_the_stale_ones() -> None:
    order = TrackOrder(max_tracks=3)
    for icao in (1, 2, 3):
        assert order.admit("t", report(icao, 0, NOW), NOW) is None
    full = order.admit("t", report(4, 0, NOW), NOW)
    assert isinstance(full, Rejection) and full.kind == "too_many_tracks", full
    assert order.admit("t", report(1, 1, NOW + 1.0), NOW + 1.0) is None  # a kept track goes on
    assert order.expire(NOW + 2.5, ttl_s=2.0) == [2, 3]  # 1 was received at NOW + 1
    assert sorted(order.last) == [1] and list(order.received) == [1]
    assert order.admit("t", report(4, 0, NOW + 2.5), NOW + 2.5) is None  # room again


def test_the_feed_expires_tracks_after_the_ttl_and_refuses_newcomers_beyond_the_cap() -> None:
    limits = FeedLimits(max_tracks=4)
    clock = SimpleNamespace(now=NOW)
    feed = MqttThreats(None, limits, clock=lambda: clock.now)
    tel = SimpleNamespace(home=None, t_s=100.0)
    for icao in range(10):
        feed.take(track_topic("icsrl", icao), encode_track(report(icao, 0, NOW)), NOW, tel)
    assert len(feed.reports) == len(feed.order.last) == 4 and feed.stats.rejected["too_many_tracks"] == 6
    clock.now = NOW + limits.track_ttl_s + 0.1
    feed.report(SimpleNamespace(telemetry=tel))
    assert not feed.reports and not feed.order.last and feed.stats.expired == 4
    assert feed.hostiles_at(tel.t_s) == []


def test_the_inbox_drops_its_oldest_counted_and_keeps_commands_apart() -> None:
    link = MqttLink(MqttConfig("127.0.0.1", inbox_size=3), priority_topics=["icsrl/command"])
    topics = [f"icsrl/tracks/{i:06X}" for i in range(5)]
    topics.insert(2, "icsrl/command")

    async def messages() -> AsyncIterator[SimpleNamespace]:
        for topic in topics:
            yield SimpleNamespace(topic=SimpleNamespace(value=topic), payload=b"{}")

    asyncio.run(link._receive(SimpleNamespace(messages=messages())))
    assert link.dropped_incoming == 2
    assert [t for t, _, _ in link.drain(2)] == ["icsrl/command", "icsrl/tracks/000002"]  # the command first
    assert [t for t, _, _ in link.drain()] == ["icsrl/tracks/000003", "icsrl/tracks/000004"]


# --- through a real broker ------------------------------------------------------------------------
def _link(broker: Mosquitto, user: str) -> MqttLink:
    return MqttLink(MqttConfig.from_url(broker.url(user)), role=f"test-{user}").start()


def _poll(feed: MqttThreats, session: SimpleNamespace, done: object, wall_s: float = 20.0) -> None:
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        feed.report(session)
        if callable(done) and done():
            return
        time.sleep(0.02)
    raise AssertionError(f"not within {wall_s} s: {feed.stats.summary()}")


def test_nested_json_through_the_broker_is_counted_and_the_feed_goes_on(broker: Mosquitto) -> None:
    feed = MqttThreats.open(MqttConfig.from_url(broker.url("icsrl")))
    operator = _link(broker, "icsrl")
    session = SimpleNamespace(telemetry=Telemetry())
    try:
        topic = track_topic("icsrl", 0xABCDEF)
        for payload in NESTED:
            operator.publish(topic, payload, qos=1)
            operator.publish("icsrl/command", payload, qos=1)
        operator.publish(topic, encode_track(report(0xABCDEF, 1, time.time())), qos=1)
        _poll(feed, session, lambda: feed.stats.accepted >= 1 and feed.stats.rejected_total >= 2 * len(NESTED))
        kinds = feed.stats.summary()["rejected_by_kind"]
        assert kinds == {"too_deep": len(NESTED), "command": len(NESTED)}, kinds
        assert feed.stop_reason is None
        (h,) = feed.hostiles_at(session.telemetry.t_s)
        assert (h.icao, h.north_m, h.east_m) == (0xABCDEF, 300.0, 400.0)
    finally:
        feed.close()
        operator.close()


FLOOD_RATE_HZ = 2000.0
FLOOD_S = 4.0
REAL_ICAOS = (0xC1C500, 0xC1C501, 0xC1C502)
REAL_PERIOD_S = 0.1


def _flood(feeder: RawPublisher, seed: int, stop: threading.Event, sent: list[int]) -> None:
    """Distinct random ICAO addresses at FLOOD_RATE_HZ, in 10 ms bursts, until ``stop``; written by a
    bare MQTT publisher (tests/mqtt_raw.py): a paho one in this process could not hand the broker
    2,000 msg/s on a loaded 2-core machine (its outbox dropped most), and the test measured that."""
    rng = random.Random(seed)
    start = time.monotonic()
    n = 0
    while not stop.is_set():
        due = int((time.monotonic() - start) * FLOOD_RATE_HZ)
        for _ in range(due - n):
            icao = rng.randrange(0x100000, 0xC00000)  # never one of REAL_ICAOS
            feeder.publish(track_topic("icsrl", icao), encode_track(report(icao, 0, time.time())))
        n = max(n, due)
        time.sleep(0.01)
    sent.append(n)


class _FlyLoop:
    """What ``icsrl fly`` does with the feed at 20 Hz, measured: real tracks every 0.1 s, one
    :meth:`MqttThreats.report` per tick (timed), the sizes of the feed's state (largest seen)."""

    def __init__(self, feed: MqttThreats, real: MqttLink) -> None:
        self.feed, self.real = feed, real
        self.session = SimpleNamespace(telemetry=Telemetry())
        self.seq, self.next_real = 0, time.monotonic()
        self.report_s: list[float] = []
        self.real_age_s: list[float] = []
        self.most = {"tracks": 0, "reports": 0, "received": 0, "inbox": 0}

    def tick(self) -> None:
        if time.monotonic() >= self.next_real:
            self.seq, self.next_real = self.seq + 1, self.next_real + REAL_PERIOD_S
            for icao in REAL_ICAOS:
                self.real.publish(track_topic("icsrl", icao), encode_track(report(icao, self.seq, time.time())))
        feed = self.feed
        inbox = len(feed.link._inbox)
        t0 = time.perf_counter()
        feed.report(self.session)
        self.report_s.append(time.perf_counter() - t0)
        sizes = (len(feed.order.last), len(feed.reports), len(feed.order.received), inbox)
        for key, size in zip(self.most, sizes, strict=True):
            self.most[key] = max(self.most[key], size)
        time.sleep(0.05)

    def sample_real_ages(self) -> None:
        now = time.time()
        self.real_age_s.extend(now - self.feed.reports[i][0].time_unix_s for i in REAL_ICAOS if i in self.feed.reports)


def test_a_flood_of_distinct_icaos_stays_bounded_and_real_tracks_come_through(broker: Mosquitto) -> None:
    limits = FeedLimits(max_age_s=1.0, max_future_s=0.5)  # a short TTL (1.5 s), so the flood sees expiry
    feed = MqttThreats.open(MqttConfig.from_url(broker.url("icsrl")), limits=limits)
    feeder, real, operator = RawPublisher(broker.url("feeder")), _link(broker, "feeder"), _link(broker, "icsrl")
    loop = _FlyLoop(feed, real)
    stop, sent = threading.Event(), []
    flooder = threading.Thread(target=_flood, args=(feeder, 24, stop, sent), daemon=True)
    try:
        while not all(i in feed.reports for i in REAL_ICAOS):  # the real tracks are known first
            loop.tick()
            assert loop.seq < 100, feed.stats.summary()
        flooder.start()
        end, said_stop = time.monotonic() + FLOOD_S, False
        while time.monotonic() < end:
            loop.tick()
            loop.sample_real_ages()
            if not said_stop and time.monotonic() > end - FLOOD_S / 2:  # the operator's stop amid the flood
                operator.publish("icsrl/command", b'{"command": "stop"}', qos=1)
                said_stop = True
    finally:
        stop.set()
        flooder.join(5.0)
        feeder.flush()
        feed.close()
        for other in (feeder, real, operator):
            other.close()
    s = feed.stats.summary()
    received = s["accepted"] + s["rejected"] + feed.link.dropped_incoming
    ticks, ages, most = sorted(loop.report_s), sorted(loop.real_age_s), loop.most
    p99_ms, max_ms = 1e3 * ticks[int(0.99 * (len(ticks) - 1))], 1e3 * ticks[-1]
    print(
        f"flood: {sent[0]} sent ({sent[0] / FLOOD_S:.0f}/s), {received} received, {feed.link.dropped_incoming} "
        f"dropped unread; most kept {most}; report() p99 {p99_ms:.1f} ms, max {max_ms:.1f} ms; real report age "
        f"p50 {ages[len(ages) // 2]:.3f} s, max {ages[-1]:.3f} s; {s}"
    )
    assert sent[0] >= 0.5 * FLOOD_RATE_HZ * FLOOD_S, f"the flood sent only {sent[0]} messages"
    assert received >= 0.5 * sent[0], f"{received} of {sent[0]} flood messages reached the feed"
    assert most["tracks"] <= limits.max_tracks and most["reports"] <= limits.max_tracks, most
    assert most["received"] <= limits.max_tracks and most["inbox"] <= feed.link.config.inbox_size, most
    assert len(s["last_reason"]) <= len(REJECTION_KINDS)
    assert s["rejected_by_kind"].get("too_many_tracks", 0) > 0 and s["expired"] > 0, s
    assert all(i in feed.reports for i in REAL_ICAOS), "a real track was lost in the flood"
    assert feed.stop_reason == "MQTT command stop on icsrl/command", "the operator's stop was lost in the flood"
    assert ages[-1] < 1.0, f"a real track's latest report was {ages[-1]:.2f} s old (limit 1 s)"
    assert max_ms < 150.0, f"report() took {max_ms:.0f} ms in one tick (limit 150 ms; budget 20 ms)"
    assert MAX_MESSAGES_PER_TICK * 20 >= FLOOD_RATE_HZ  # the loop can parse the flood's rate


HAMMER_THREADS = 4
HAMMER_EACH = 3_000


def _hammer(link: MqttLink, qos: int, n: int, errors: list[BaseException]) -> None:
    try:
        for i in range(n):
            link.publish(f"icsrl/tracks/{i % 0x1000:06X}", b"{}", qos=qos)
    except BaseException as exc:  # what the old outbox raised on the caller's thread
        errors.append(exc)


def test_publish_from_threads_while_the_loop_drains_loses_nothing_and_raises_nothing(broker: Mosquitto) -> None:
    """Issue 26: ``publish()`` scanned and deleted from the outbox by index on the caller's thread
    while the MQTT thread popped from it ("deque mutated during iteration"). QoS 1 messages at the
    head make the scan long; a short switch interval lets the threads cut into each other often."""
    link = MqttLink(MqttConfig.from_url(broker.url("icsrl"), outbox_size=200), role="test-hammer").start()
    errors: list[BaseException] = []
    threads = [threading.Thread(target=_hammer, args=(link, 1, HAMMER_EACH // 10, errors))]
    threads += [threading.Thread(target=_hammer, args=(link, 0, HAMMER_EACH, errors)) for _ in range(HAMMER_THREADS)]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(60.0)
    finally:
        sys.setswitchinterval(interval)
        link.close()
    queued = HAMMER_EACH // 10 + HAMMER_THREADS * HAMMER_EACH
    assert not errors, f"publish() raised on its caller's thread: {errors[0]!r} ({len(errors)} threads)"
    assert link.sent + link.dropped_outgoing + len(link._outbox) == queued, (
        f"{link.sent} sent + {link.dropped_outgoing} dropped + {len(link._outbox)} left != {queued} queued"
    )
    assert link.dropped_outgoing > 0, "the outbox never filled: the test did not race publish() against the loop"
