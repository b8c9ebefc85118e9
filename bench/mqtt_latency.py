"""MQTT track feed: broker round trip (publish -> MqttThreats) and the parser's cost, p50 / p99.

A real Mosquitto (tests/mosquitto.py: its own config, passwords, ACL) on loopback; a ``feeder``
:class:`~icsrl_mav.link.mqtt.MqttLink` publishes track messages at ``--rate-hz`` for 8 tracks
(QoS 0); an :class:`~icsrl_mav.link.mqtt.MqttThreats` drains them every 5 ms as the fly loop
would. Latency = wall time of receipt in the client thread - ``time_unix_s`` stamped just before
publishing; the parser (``parse_track`` + ``TrackOrder``) is timed on its own.

Usage: ``python bench/mqtt_latency.py [--messages 2000] [--rate-hz 200] [--json bench/results/mqtt_latency.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from icsrl_mav.link.mqtt import MqttConfig, MqttLink, MqttThreats
from icsrl_mav.link.mqtt.schema import TrackOrder, TrackReport, encode_track, parse_track, track_topic
from icsrl_mav.link.telemetry import Telemetry

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from mosquitto import Mosquitto  # tests/mosquitto.py


def parser_cost(n: int) -> np.ndarray:
    now = time.time()
    payloads = [
        encode_track(TrackReport(0xC1C500 + i % 8, i, now, 100.0, 3.0, 4.0, lat_deg=-35.36, lon_deg=149.16))
        for i in range(n)
    ]
    order, out = TrackOrder(), []
    for i, p in enumerate(payloads):
        topic = track_topic("icsrl", 0xC1C500 + i % 8)
        t0 = time.perf_counter()
        r = parse_track(topic, p, now)
        assert isinstance(r, TrackReport)
        order.admit(topic, r)
        out.append(time.perf_counter() - t0)
    return np.array(out)


def round_trip(broker: Mosquitto, n: int, rate_hz: float) -> tuple[np.ndarray, int]:
    feed = MqttThreats.open(MqttConfig.from_url(broker.url("icsrl")))
    feeder = MqttLink(MqttConfig.from_url(broker.url("feeder")), role="bench").start()
    latencies: list[float] = []
    session = SimpleNamespace(telemetry=Telemetry())
    try:
        period = 1.0 / rate_hz
        next_t = time.monotonic()
        for i in range(n):
            icao = 0xC1C500 + i % 8
            r = TrackReport(icao, i, time.time(), 100.0, 3.0, 4.0, north_m=float(i), east_m=0.0)
            feeder.publish(track_topic("icsrl", icao), encode_track(r))
            next_t += period
            while time.monotonic() < next_t:
                for _topic, payload, rx in feed.link.drain() if feed.link is not None else []:
                    latencies.append(rx - json.loads(payload)["time_unix_s"])
                    feed.take(_topic, payload, time.time(), session.telemetry)
                time.sleep(0.005)
        deadline = time.monotonic() + 5.0
        while len(latencies) < n and time.monotonic() < deadline:
            for _topic, payload, rx in feed.link.drain() if feed.link is not None else []:
                latencies.append(rx - json.loads(payload)["time_unix_s"])
                feed.take(_topic, payload, time.time(), session.telemetry)
            time.sleep(0.005)
        return np.array(latencies), feed.stats.accepted
    finally:
        feeder.close()
        feed.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=2000)
    ap.add_argument("--rate-hz", type=float, default=200.0)
    ap.add_argument("--json", type=Path, default=Path("bench/results/mqtt_latency.json"))
    args = ap.parse_args()
    parse_s = parser_cost(args.messages)
    with Mosquitto() as broker:
        rtt_s, accepted = round_trip(broker, args.messages, args.rate_hz)
    rows = {
        "parse_track + TrackOrder (us)": (np.percentile(parse_s, 50) * 1e6, np.percentile(parse_s, 99) * 1e6),
        "publish -> client thread (ms)": (np.percentile(rtt_s, 50) * 1e3, np.percentile(rtt_s, 99) * 1e3),
    }
    print(f"{'what':34s} {'p50':>9s} {'p99':>9s}")
    for name, (p50, p99) in rows.items():
        print(f"{name:34s} {p50:9.2f} {p99:9.2f}")
    print(f"received {len(rtt_s)} / {args.messages} at {args.rate_hz:g} Hz (QoS 0), accepted {accepted}")
    result = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "messages": args.messages,
        "rate_hz": args.rate_hz,
        "received": len(rtt_s),
        "accepted": accepted,
        "parse_us": {"p50": rows["parse_track + TrackOrder (us)"][0], "p99": rows["parse_track + TrackOrder (us)"][1]},
        "round_trip_ms": {
            "p50": rows["publish -> client thread (ms)"][0],
            "p99": rows["publish -> client thread (ms)"][1],
        },
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
