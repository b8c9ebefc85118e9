"""A seeded fuzz of ``icsrl fly --threats mqtt://`` while it flies ``sim_vehicle`` (issue 24, item 6).

Real parts on loopback: a Mosquitto (tests/mosquitto.py), ``sim_vehicle`` (real time x 2, its own
process), ``icsrl fly --method ics --threats URL --publish URL`` (its own process). Five real
tracks (``SIM_ICAO_BASE + k``, 10 Hz) are known to the policy first; then the :class:`Fuzzer`:

1. every kind of hostile message once or more, at QoS 1 (counted exactly): malformed bytes,
   JSON nested thousands deep, messages over the 4 KiB limit, NaN and infinite fields, a
   duplicate, reports out of order and far from now, bad ``PREFIX/command`` payloads;
2. a flood of distinct ICAO addresses at 2,000 msg/s (QoS 0), one message in 20 a hostile one
   from step 1 or a repeat of an earlier flood message, and the operator's ``stop`` amid it.

fly must end as a stop ends (``outcome: interrupted``, exit code 1, no traceback), having
counted every rejection by kind, its memory bounded (RSS from ``/proc/PID/status``, sampled),
and the real tracks in the decisions published during the flood. Nothing here is timed.

:class:`Fuzzer` and :class:`RealTracks` also drive ``bench/mqtt_flood.py``.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mosquitto import Mosquitto  # tests/mosquitto.py
from mqtt_raw import RawPublisher  # tests/mqtt_raw.py

from icsrl_mav.link.mqtt import MqttConfig, MqttLink
from icsrl_mav.link.mqtt.schema import MAX_PAYLOAD_BYTES, FeedLimits, TrackReport, encode_track, track_topic
from icsrl_mav.link.telemetry import SIM_ICAO_BASE
from sim_vehicle.testing import VehicleProcess, stop_process

ICSRL = [sys.executable, "-m", "icsrl_mav"]
SIM = [sys.executable, "-m", "sim_vehicle"]
PREFIX = "icsrl"
COMMAND_TOPIC = f"{PREFIX}/command"
SEED = 2426
REAL_ICAOS = tuple(SIM_ICAO_BASE + k for k in range(5))
"""As many as the policy has slots (K = 5): the flood's tracks, kept by the feed, find no free slot."""
REAL_PERIOD_S = 0.1
FUZZ_ICAO = 0x0F0F0F
"""The address of the duplicate and out-of-order reports (never a flood or real one)."""
FLOOD_RATE_HZ = 2000.0
FLOOD_S = 10.0
MIX_EVERY = 20
"""One flood message in 20 is a hostile one instead."""
WALL_CAP_S = 90.0
STATELESS_KINDS = ("not_json", "too_deep", "too_large", "not_finite", "command")
"""The rejections a message earns on its own (not by what came before it)."""


def track(icao: int, seq: int, t_unix_s: float, north_m: float, east_m: float) -> bytes:
    return encode_track(TrackReport(icao, seq, t_unix_s, 100.0, 1.0, -1.0, north_m=north_m, east_m=east_m))


def _track_fields(icao: int, t_unix_s: float) -> dict[str, Any]:
    return json.loads(track(icao, 1, t_unix_s, 120_000.0, 0.0))


class Fuzzer:
    """Hostile MQTT input from one seed, published through ``link`` (a user that may write
    ``PREFIX/tracks/#`` and ``PREFIX/command``)."""

    def __init__(self, link: MqttLink, seed: int = SEED) -> None:
        self.link = link
        self.rng = random.Random(seed)
        self.expected: Counter[str] = Counter()
        """Rejections by kind that the QoS 1 round (:meth:`publish_each_kind`) must cause."""
        self.flood_sent = 0
        self.mixed: Counter[str] = Counter()
        """Hostile messages mixed into the flood by kind (QoS 0: each may be dropped)."""
        self._flood_payloads: list[tuple[str, bytes]] = []

    def _random_topic(self) -> str:
        return track_topic(PREFIX, self.rng.randrange(0x100000, 0xC00000))

    def stateless_case(self, now: float) -> tuple[str, str, bytes]:
        """(kind fly must count, topic, payload): one hostile message judged alone."""
        rng = self.rng
        kind = rng.choice(STATELESS_KINDS)
        topic = self._random_topic()
        icao = int(topic.rsplit("/", 1)[1], 16)
        if kind == "not_json":
            good = track(icao, 1, now, 120_000.0, 0.0)
            payload = rng.choice(
                (
                    b"{oops",
                    good[: rng.randrange(1, len(good) - 1)],
                    bytes(rng.randrange(256) for _ in range(64)) + b"\xff",
                )
            )
        elif kind == "too_deep":
            depth = rng.randrange(17, 2000)
            payload = rng.choice((b"[" * depth, b"{" * depth, b'{"a":' * min(depth, 800), b"[{" * (depth // 2 + 9)))
        elif kind == "too_large":
            payload = json.dumps(_track_fields(icao, now) | {"pad": "x" * rng.randrange(MAX_PAYLOAD_BYTES, 200_000)})
            payload = payload.encode()
        elif kind == "not_finite":
            field = rng.choice(("time_unix_s", "altitude_m", "north_m", "east_m", "vn_m_s"))
            text = json.dumps(_track_fields(icao, now) | {field: 0.0}).replace(f'"{field}": 0.0', f'"{field}": __')
            payload = text.replace("__", rng.choice(("NaN", "Infinity", "-Infinity", "1e999"))).encode()
        else:
            topic = COMMAND_TOPIC
            payload = rng.choice(
                (b"{", b'{"command": "launch"}', b'"stop"', b'{"command": ["stop"]}', b"[" * 3000, b"\xff\xfe", b"")
            )
        return kind, topic, payload

    def publish_each_kind(self, rounds: int = 6) -> None:
        """Every kind at QoS 1, in order: ``rounds`` stateless cases of each kind drawn, then the
        ordering cases on :data:`FUZZ_ICAO` (kept, duplicate, late, renumbered, far from now)."""
        now = time.time()
        drawn: Counter[str] = Counter()
        while min(drawn[k] for k in STATELESS_KINDS) < rounds:
            kind, topic, payload = self.stateless_case(now)
            drawn[kind] += 1
            self.expected[kind] += 1
            self.link.publish(topic, payload, qos=1)
        topic = track_topic(PREFIX, FUZZ_ICAO)
        ordered = [
            (None, track(FUZZ_ICAO, 10, now, 120_000.0, 0.0)),  # kept
            ("duplicate", track(FUZZ_ICAO, 10, now, 120_000.0, 0.0)),
            ("out_of_order", track(FUZZ_ICAO, 9, now - 1.0, 120_000.0, 0.0)),  # a late one
            ("out_of_order", track(FUZZ_ICAO, 11, now - 0.5, 120_000.0, 0.0)),  # newer seq, older time
            ("time_far_from_now", track(FUZZ_ICAO, 12, now - 3600.0, 120_000.0, 0.0)),
            ("time_far_from_now", track(FUZZ_ICAO, 13, now + 3600.0, 120_000.0, 0.0)),
        ]
        for kind, payload in ordered:
            if kind is not None:
                self.expected[kind] += 1
            self.link.publish(topic, payload, qos=1)

    def flood(self, stop: threading.Event, rate_hz: float = FLOOD_RATE_HZ) -> None:
        """Distinct addresses at ``rate_hz`` (QoS 0, in 10 ms bursts) until ``stop``, far from home
        (100-150 km); one in :data:`MIX_EVERY` is a hostile case or a repeat of an earlier one."""
        rng, start, n = self.rng, time.monotonic(), 0
        while not stop.is_set():
            due = int((time.monotonic() - start) * rate_hz)
            now = time.time()
            for _ in range(due - n):
                n += 1
                if n % MIX_EVERY == 0 and self._flood_payloads and rng.random() < 0.3:
                    self.mixed["repeat"] += 1
                    self.link.publish(*rng.choice(self._flood_payloads))
                elif n % MIX_EVERY == 0:
                    kind, topic, payload = self.stateless_case(now)
                    self.mixed[kind] += 1
                    self.link.publish(topic, payload)
                else:
                    topic = self._random_topic()
                    icao = int(topic.rsplit("/", 1)[1], 16)
                    payload = track(icao, 0, now, rng.uniform(100_000.0, 150_000.0), rng.uniform(-1e3, 1e3))
                    if len(self._flood_payloads) < 1000:
                        self._flood_payloads.append((topic, payload))
                    self.link.publish(topic, payload)
            self.flood_sent = n
            time.sleep(0.01)


class RealTracks:
    """:data:`REAL_ICAOS`: hostiles 2-4 km from home, each reported every :data:`REAL_PERIOD_S` until :meth:`stop`."""

    def __init__(self, link: MqttLink) -> None:
        self.link = link
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="real-tracks", daemon=True)

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(REAL_PERIOD_S):
            seq += 1
            for k, icao in enumerate(REAL_ICAOS):
                self.link.publish(track_topic(PREFIX, icao), track(icao, seq, time.time(), -2000.0 - 500.0 * k, 2500.0))
                self.sent += 1

    def start(self) -> RealTracks:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def rss_kb(pid: int) -> int | None:
    """The resident set of process ``pid`` (kB, ``VmRSS``), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


class RssSampler:
    """``(monotonic s, RSS kB)`` of a process every ``period_s`` in a thread, until :meth:`stop`."""

    def __init__(self, pid: int, period_s: float = 0.2) -> None:
        self.pid, self.period_s = pid, period_s
        self.samples: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss", daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            kb = rss_kb(self.pid)
            if kb is None:
                return
            self.samples.append((time.monotonic(), kb))

    def start(self) -> RssSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def between(self, t0: float, t1: float) -> list[int]:
        return [kb for t, kb in self.samples if t0 <= t <= t1]


def mqtt_link(broker: Mosquitto, user: str, subscriptions: tuple[str, ...] = ()) -> MqttLink:
    return MqttLink(MqttConfig.from_url(broker.url(user)), [(s, 1) for s in subscriptions], role=f"fuzz-{user}").start()


class FloodProcess:
    """:meth:`Fuzzer.flood` in its own process (its own interpreter lock: the rate is not shared with
    the test's threads), ``python tests/test_mqtt_fuzz.py URL SEED RATE_HZ DURATION_S``; its counts
    as JSON on its last line of output."""

    def __init__(self, url: str, seed: int, rate_hz: float, duration_s: float) -> None:
        self.argv = [sys.executable, __file__, url, str(seed), f"{rate_hz:g}", f"{duration_s:g}"]
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> FloodProcess:
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        return self

    def result(self, wall_s: float = 60.0) -> dict[str, Any]:
        """End the flood (SIGTERM: it stops and says its counts) and read them: ``sent`` (publish
        calls), ``link_sent`` (handed to the broker), ``dropped`` (by its outbox), ``mixed``, ``wall_s``."""
        assert self.proc is not None
        self.proc.terminate()
        out, _ = self.proc.communicate(timeout=wall_s)
        assert self.proc.returncode == 0, out[-2000:]
        return json.loads(out.strip().splitlines()[-1])

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)


def flood_main(url: str, seed: int, rate_hz: float, duration_s: float) -> dict[str, Any]:
    link = RawPublisher(url)  # tests/mqtt_raw.py: the flood should cost the broker and fly, not this machine
    fuzzer, stop = Fuzzer(link, seed), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    timer = threading.Timer(duration_s, stop.set)
    timer.start()
    started = time.monotonic()
    try:
        fuzzer.flood(stop, rate_hz)
    finally:
        timer.cancel()
        link.close()
    return {
        "wall_s": round(time.monotonic() - started, 2),
        "sent": fuzzer.flood_sent,
        "link_sent": link.sent,
        "dropped": link.dropped_outgoing,
        "mixed": fuzzer.mixed,
    }


def wait_for(what: str, done: Callable[[], bool], wall_s: float = WALL_CAP_S) -> None:
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        if done():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {wall_s:g} s")


class Decisions:
    """The decisions fly publishes on ``PREFIX/decisions``, with the wall time (UNIX s) of their receipt."""

    def __init__(self, observer: MqttLink) -> None:
        self.observer = observer
        self.rows: list[tuple[float, dict[str, Any]]] = []

    def take(self) -> int:
        for topic, payload, received in self.observer.drain():
            if topic == f"{PREFIX}/decisions":
                self.rows.append((received, json.loads(payload)))
        return len(self.rows)

    def seeing_real(self, since: float = 0.0) -> int:
        self.take()
        return sum({h["icao"] for h in d["hostiles"]} >= set(REAL_ICAOS) for t, d in self.rows if t >= since)


def fly_command(vehicle: VehicleProcess, url: str, out: Path) -> list[str]:
    return [
        *ICSRL, "fly", "--connect", vehicle.address, "--method", "ics", "--threats", url, "--publish", url,
        "--log", str(out), "--json", str(out / "summary.json"),
    ]  # fmt: skip


@pytest.mark.timeout(240)
def test_fly_under_a_seeded_mqtt_fuzz_and_flood_ends_normally_counts_rejections_and_stays_bounded(
    broker: Mosquitto, tmp_path: Path
) -> None:
    fuzz_link, real_link = mqtt_link(broker, "icsrl"), mqtt_link(broker, "feeder")
    observer = mqtt_link(broker, "observer", (f"{PREFIX}/decisions",))
    fuzzer, real, decisions = Fuzzer(fuzz_link), RealTracks(real_link).start(), Decisions(observer)
    flood = FloodProcess(broker.url("icsrl"), SEED + 1, FLOOD_RATE_HZ, FLOOD_S)
    stdout_path, stderr_path = tmp_path / "fly.out", tmp_path / "fly.err"
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    with (
        VehicleProcess(SIM, "--speedup", "2", "--seed", "1") as vehicle,
        stdout_path.open("w") as stdout,
        stderr_path.open("w") as stderr,
    ):
        command = fly_command(vehicle, broker.url("icsrl"), tmp_path)
        fly = subprocess.Popen(command, stdout=stdout, stderr=stderr, env=env)
        rss = RssSampler(fly.pid).start()
        try:
            wait_for("3 decisions seeing the real tracks", lambda: decisions.seeing_real() >= 3)
            fuzzer.publish_each_kind()
            time.sleep(2.0)  # the QoS 1 round is read before the flood can push anything out
            flood_t0, flood_t0_unix = time.monotonic(), time.time()
            flood.start()
            time.sleep(FLOOD_S * 0.8)
            fuzz_link.publish(COMMAND_TOPIC, b'{"command": "stop"}', qos=1)  # amid the flood
            fly.wait(timeout=WALL_CAP_S)
            flood_t1, flood_t1_unix = time.monotonic(), time.time()
            flooded = flood.result()
        finally:
            flood.stop()
            stop_process(fly)
            rss.stop()
            real.stop()
            decisions.take()
            for link in (fuzz_link, real_link, observer):
                link.close()
    out, err = stdout_path.read_text(), stderr_path.read_text()
    assert "Traceback" not in err and "Traceback" not in out, err[-3000:]
    assert fly.returncode == 1 and "fly: outcome: interrupted" in out, (fly.returncode, out[-2000:], err[-2000:])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["reason"] == f"MQTT command stop on {COMMAND_TOPIC}", summary
    threats = summary["mqtt"]["threats"]
    kinds, mixed = threats["rejected_by_kind"], Counter(flooded["mixed"])
    received = threats["accepted"] + threats["rejected"] + threats["dropped"]
    print(f"\nflood: {flooded}; fly received {received}: {threats}")

    # every rejection counted by its kind: the QoS 1 round exactly, the flood's at most as sent
    for kind, n in fuzzer.expected.items():
        counted = kinds.get(kind, 0)
        assert counted >= n, f"{kind}: {counted} counted, {n} sent at QoS 1 (+ {mixed[kind]} in the flood)"
        if kind in STATELESS_KINDS:  # only the fuzzer sends these: never more counted than sent
            assert counted <= n + mixed[kind], f"{kind}: {counted} counted, {n + mixed[kind]} sent"
    assert set(kinds) <= set(fuzzer.expected) | {"too_many_tracks"}, kinds
    # a real flood reached fly (its rate depends on the machine's load: reported, not asserted)
    assert received >= 5 * FeedLimits().max_tracks, f"only {received} messages reached fly: {flooded}"
    assert kinds["too_many_tracks"] > 0 and threats["expired"] > 0, threats
    assert received <= flooded["link_sent"] + sum(fuzzer.expected.values()) + 2 + real.sent, (received, flooded)

    # memory bounded: the state is capped, so the RSS stops growing once the cap is reached
    before = rss.between(flood_t0 - 2.0, flood_t0)
    early = rss.between(flood_t0 + 2.0, flood_t0 + 3.0)
    during = rss.between(flood_t0, flood_t1)
    assert before and early and during, f"too few RSS samples: {rss.samples}"
    growth_mb, late_growth_mb = (max(during) - min(before)) / 1024, (max(during) - max(early)) / 1024
    print(f"fly RSS: {min(before) / 1024:.0f} MB before the flood, max {max(during) / 1024:.0f} MB during")
    assert growth_mb < 64.0, f"fly's RSS grew {growth_mb:.0f} MB in the flood (limit 64 MB)"
    assert late_growth_mb < 24.0, f"fly's RSS grew {late_growth_mb:.0f} MB after the flood's 3rd second (limit 24)"

    # the real tracks still reached the policy during the flood
    flood_decisions = [d for t, d in decisions.rows if flood_t0_unix + 1.0 <= t <= flood_t1_unix]
    seeing = [d for d in flood_decisions if {h["icao"] for h in d["hostiles"]} >= set(REAL_ICAOS)]
    assert len(flood_decisions) >= 5, f"only {len(flood_decisions)} decisions published during the flood"
    assert len(seeing) >= 0.8 * len(flood_decisions), (
        f"{len(seeing)} of {len(flood_decisions)} decisions in the flood saw all five real tracks"
    )


if __name__ == "__main__":  # the flood process of FloodProcess
    url, seed, rate_hz, duration_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
    print(json.dumps(flood_main(url, seed, rate_hz, duration_s)))
