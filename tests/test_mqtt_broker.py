"""MQTT against a real Mosquitto (tests/mosquitto.py): logins, the ACL, bad input, a whole flight.

The flight: ``sim_vehicle`` (real time x 5, seed 1) plays the scenario; ``icsrl bridge``
publishes its ADSB_VEHICLE hostiles to the broker; ``icsrl fly --threats mqtt://`` on the same
vehicle takes its hostiles only from the broker and publishes its decisions there; the broker
is restarted mid-flight. Waits are on messages and process output, with wall caps.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from mosquitto import Mosquitto, mosquitto_binary  # tests/mosquitto.py

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mqtt import MqttConfig, MqttLink, MqttThreats
from icsrl_mav.link.mqtt.schema import TrackReport, encode_track, track_topic
from icsrl_mav.link.telemetry import SIM_ICAO_BASE, Telemetry
from sim_vehicle.testing import VehicleProcess, stop_process

ICSRL = [sys.executable, "-m", "icsrl_mav"]
SIM = [sys.executable, "-m", "sim_vehicle"]
WALL_CAP_S = 90.0
JUNK_TOPIC = "icsrl/tracks/000001"


def wait_for(what: str, done: Callable[[], bool], wall_s: float = 20.0) -> None:
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        if done():
            return
        time.sleep(0.02)
    raise AssertionError(f"{what}: not within {wall_s} s")


def link(broker: Mosquitto, user: str, subscriptions: tuple[str, ...] = (), **kw: Any) -> MqttLink:
    config = MqttConfig.from_url(broker.url(user), **kw)
    return MqttLink(config, [(s, 0) for s in subscriptions], role=f"test-{user}").start()


def test_a_wrong_password_is_refused_by_the_broker_and_by_the_commands(broker: Mosquitto) -> None:
    with pytest.raises(LinkError, match="login refused for user 'icsrl'"):
        MqttLink(MqttConfig.from_url(broker.url("icsrl", "wrong"))).start()
    with pytest.raises(LinkError, match="login refused for user 'nobody'"):
        MqttLink(MqttConfig.from_url(f"mqtt://nobody:x@127.0.0.1:{broker.port}/icsrl")).start()
    fly = subprocess.run(
        [
            *ICSRL,
            "fly",
            "--connect",
            "tcp:127.0.0.1:1",
            "--method",
            "straight",
            "--threats",
            broker.url("icsrl", "s3cr3t"),
        ],
        capture_output=True,
        text=True,
        timeout=WALL_CAP_S,
    )
    assert fly.returncode == 3, fly.stdout + fly.stderr
    assert "login refused for user 'icsrl'" in fly.stderr and "s3cr3t" not in fly.stderr, fly.stderr
    assert "Traceback" not in fly.stderr
    bridge = subprocess.run(
        [*ICSRL, "bridge", "--connect", "tcp:127.0.0.1:1", "--broker", broker.url("observer", "nope")],
        capture_output=True,
        text=True,
        timeout=WALL_CAP_S,
    )
    assert bridge.returncode == 3 and "login refused for user 'observer'" in bridge.stderr, bridge.stderr


def test_tls_with_the_brokers_ca_connects_and_without_it_is_refused() -> None:
    if mosquitto_binary() is None or shutil.which("openssl") is None:
        pytest.skip("mosquitto or openssl is not installed (scripts/setup.sh installs mosquitto as root)")
    with Mosquitto(tls=True) as tls_broker:
        listener = link(tls_broker, "icsrl", ("icsrl/#",))
        try:
            listener.publish("icsrl/check", b"over TLS")
            wait_for("a message over TLS", lambda: any(p == b"over TLS" for _, p, _ in listener.drain()))
        finally:
            listener.close()
        no_ca = tls_broker.url().split("?")[0]  # the system's CAs do not know our throw-away CA
        with pytest.raises(LinkError, match="CERTIFICATE_VERIFY_FAILED"):
            MqttLink(MqttConfig.from_url(no_ca)).start()
        with pytest.raises(LinkError, match="a TLS listener needs mqtts://"):
            MqttLink(MqttConfig.from_url(no_ca.replace("mqtts://", "mqtt://"))).start(wait_s=2.0)


def test_topics_outside_the_acl_are_refused(broker: Mosquitto) -> None:
    observer = link(broker, "observer", ("icsrl/#",))
    feeder = link(broker, "feeder")
    reader = link(broker, "observer")
    try:
        reader.publish("icsrl/tracks/ABCDEF", b'{"forged": 1}', qos=1)  # observer may only read
        reader.close()  # QoS 1 flushed before the goodbye: the broker has handled it
        feeder.publish("icsrl/decisions", b'{"forged": 2}', qos=1)  # feeder may only write tracks
        feeder.publish("icsrl/tracks/ABCDEF", b'{"marker": true}', qos=1)  # allowed; the broker keeps order
        got: list[tuple[str, bytes]] = []

        def marker_arrived() -> bool:
            got.extend((t, p) for t, p, _ in observer.drain())
            return any(p == b'{"marker": true}' for _, p in got)

        wait_for("the allowed message", marker_arrived)
        assert not [p for t, p in got if b"forged" in p], f"the broker delivered a message its ACL forbids: {got}"
    finally:
        for each in (observer, feeder):
            each.close()


def test_malformed_messages_are_counted_and_skipped_and_the_feed_goes_on(broker: Mosquitto) -> None:
    feed = MqttThreats.open(MqttConfig.from_url(broker.url("icsrl")))
    feeder = link(broker, "feeder")
    session = SimpleNamespace(telemetry=Telemetry())
    try:
        topic = track_topic("icsrl", 0xABCDEF)
        now = time.time()
        good = TrackReport(0xABCDEF, 1, now, 100.0, 1.0, 2.0, north_m=300.0, east_m=400.0)
        bad = [
            b"not json at all",
            b'{"icao_address": 11259375, "seq": 2',
            json.dumps({"icao_address": 0xABCDEF, "seq": 2, "time_unix_s": now}).encode(),  # no position
            encode_track(TrackReport(0xABCDEF, 3, now, math.nan, 1.0, 2.0, north_m=1.0, east_m=2.0)),
            encode_track(TrackReport(0xABCDEF, 4, now, 100_000.0, 1.0, 2.0, north_m=1.0, east_m=2.0)),  # mm
            encode_track(TrackReport(0xABCDEF, 5, now - 3600.0, 100.0, 1.0, 2.0, north_m=1.0, east_m=2.0)),
        ]
        for payload in [*bad, encode_track(good), encode_track(good)]:  # the good one twice: a duplicate
            feeder.publish(topic, payload, qos=1)
        later = TrackReport(0xABCDEF, 9, now + 0.1, 100.0, 1.0, 2.0, north_m=310.0, east_m=420.0)
        feeder.publish(topic, encode_track(later), qos=1)
        texts: list[str] = []
        wait_for("every message", lambda: texts.extend(feed.report(session)) or feed.stats.accepted >= 2)
        wait_for("every rejection", lambda: texts.extend(feed.report(session)) or feed.stats.rejected_total >= 7)
        s = feed.stats.summary()
        assert s["accepted"] == 2 and s["rejected"] == 7, s
        assert s["rejected_by_kind"] == {
            "duplicate": 1,
            "missing_field": 1,
            "not_finite": 1,
            "not_json": 2,
            "time_far_from_now": 1,
            "wrong_units": 1,
        }, s
        (h,) = feed.hostiles_at(session.telemetry.t_s)
        assert (h.icao, h.north_m, h.east_m) == (0xABCDEF, 310.0, 420.0)  # the loop went on to the last good one
        assert any("rejected" in t and "not JSON" in t for t in texts), texts
    finally:
        feed.close()
        feeder.close()


def _retained_status(broker: Mosquitto) -> dict[str, dict[str, Any]]:
    reader = link(broker, "icsrl", ("icsrl/status/#",))  # icsrl may write its own status
    try:
        seen: dict[str, dict[str, Any]] = {}

        def mine_said_offline() -> bool:
            for topic, payload, _ in reader.drain():
                seen[topic.rsplit("/", 1)[1]] = json.loads(payload)
            return seen.get(reader.client_id, {}).get("state") == "online"  # ours comes after the retained ones

        wait_for("retained status messages", mine_said_offline, 10.0)
        return seen
    finally:
        reader.close()


def test_tracks_in_decisions_out_through_the_broker_restarted_mid_flight(broker: Mosquitto, tmp_path: Path) -> None:
    observer = link(broker, "observer", ("icsrl/#",))
    feeder = link(broker, "feeder")
    url = broker.url("icsrl")
    with VehicleProcess(SIM, "--speedup", "5", "--seed", "1") as vehicle:
        bridge = subprocess.Popen(
            [*ICSRL, "bridge", "--connect", vehicle.address, "--broker", url],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        fly = subprocess.Popen(
            [
                *ICSRL,
                "fly",
                "--connect",
                vehicle.address,
                "--method",
                "straight",
                "--threats",
                url,
                "--publish",
                url,
                "--json",
                str(tmp_path / "s.json"),
                "--log",
                str(tmp_path),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        decisions: list[dict[str, Any]] = []
        tracks: list[tuple[str, bytes]] = []
        vehicle_states: list[dict[str, Any]] = []
        status: dict[str, str] = {}
        """client id -> its last status (online, offline)."""

        def take() -> None:
            for topic, payload, _ in observer.drain():
                if topic == "icsrl/decisions":
                    decisions.append(json.loads(payload))
                elif topic.startswith("icsrl/tracks/") and topic != JUNK_TOPIC:
                    tracks.append((topic, payload))  # the bridge's
                elif topic == "icsrl/vehicle":
                    vehicle_states.append(json.loads(payload))
                elif topic.startswith("icsrl/status/"):
                    status[topic.rsplit("/", 1)[1]] = json.loads(payload)["state"]

        def with_hostiles(since: int = 0) -> int:
            take()
            return sum(bool(d["hostiles"]) for d in decisions[since:])

        def online(role: str) -> str | None:
            take()
            return next((k for k, v in status.items() if k.startswith(f"icsrl-{role}") and v == "online"), None)

        try:
            wait_for("fly and bridge online", lambda: bool(online("fly") and online("bridge")), WALL_CAP_S)
            fly_id, bridge_id = online("fly"), online("bridge")
            for payload in (b"{oops", json.dumps({"icao_address": 1}).encode()):  # during the flight
                feeder.publish(JUNK_TOPIC, payload, qos=1)
            feeder.publish("icsrl/command", b'{"command": "stop"}', qos=1)  # not the feeder's to say: dropped
            wait_for("a hostile track from the bridge", lambda: take() or bool(tracks), WALL_CAP_S)
            feeder.publish(*tracks[0], qos=1)  # the bridge's message again: a duplicate (or a late one)
            wait_for("3 decisions on hostiles from the broker", lambda: with_hostiles() >= 3, WALL_CAP_S)
            before = len(decisions)
            t0 = time.monotonic()
            broker.restart()
            restart_s = time.monotonic() - t0
            wait_for(
                "3 more decisions on hostiles after the restart",
                lambda: with_hostiles(before) >= 3,
                WALL_CAP_S,
            )
            operator = link(broker, "icsrl")
            operator.publish("icsrl/command", b'{"command": "stop"}', qos=1)  # QoS 1: the fly ends its mission
            fly_out, _ = fly.communicate(timeout=60)
            operator.close()
            bridge.kill()  # no goodbye: the broker publishes its Last Will
            bridge.wait(timeout=10)
        finally:
            stop_process(fly)
            stop_process(bridge)
            observer.close()
            feeder.close()
    assert fly.returncode == 1 and "outcome: interrupted" in fly_out, fly_out
    assert "mqtt: command stop on icsrl/command" in fly_out and "vehicle left in HOLD" in fly_out, fly_out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["reason"] == "MQTT command stop on icsrl/command", summary
    threats = summary["mqtt"]["threats"]
    assert threats["connects"] == 2 and summary["mqtt"]["publish"]["connects"] == 2, summary["mqtt"]
    kinds = threats["rejected_by_kind"]
    assert kinds.get("not_json") == 1 and kinds.get("missing_field") == 1, kinds
    assert kinds.get("duplicate", 0) + kinds.get("out_of_order", 0) >= 1, kinds
    assert threats["accepted"] >= 6, threats
    # The client came back within its backoff (0.5, 1, 2, ... s after the loss) once the broker was up
    (line,) = [x for x in fly_out.splitlines() if "mqtt: broker back after" in x]
    outage_s = float(line.split("broker back after ")[1].split(" s")[0])
    first_retry_after_restart = next(c for c in (0.5, 1.5, 3.5, 7.5, 15.5) if c >= restart_s)
    assert outage_s <= first_retry_after_restart + 2.0, (
        f"back after {outage_s} s; broker restart took {restart_s:.2f} s"
    )
    # The decisions used the scenario's hostiles as they came through the broker
    seen = [h for d in decisions for h in d["hostiles"]]
    assert {h["icao"] for h in seen} <= {SIM_ICAO_BASE + k for k in range(8)}, seen
    assert all(0.0 <= h["age_s"] < 1.0 for h in seen), seen
    logged = [json.loads(x) for x in (tmp_path / "decisions.jsonl").read_text().splitlines()]
    assert sum(bool(r["hostiles"]) for r in logged) >= 6 and len(logged) >= len(decisions)
    assert vehicle_states and {"lat_deg", "lon_deg", "north_m", "armed"} <= set(vehicle_states[-1])
    final = _retained_status(broker)
    assert final[fly_id]["state"] == "offline", final  # said on the way out
    assert final[bridge_id]["state"] == "offline", final  # the Last Will of a killed bridge
