"""The MQTT track schema and its parser, ordering and placement: pure, no broker.

The broker tests (a real Mosquitto, sim_vehicle, ``icsrl fly`` and ``icsrl bridge``) are in
``tests/test_mqtt_broker.py``.
"""

from __future__ import annotations

import ast
import json
import math
from dataclasses import dataclass
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

import icsrl_mav.link.mqtt
from icsrl_mav.errors import ConfigError
from icsrl_mav.geo import GeoPoint, NedFrame
from icsrl_mav.link.mqtt import CLOCK_TOLERANCE_S, AdsbRelay, MqttConfig, MqttThreats, redact
from icsrl_mav.link.mqtt.schema import (
    FeedLimits,
    Rejection,
    TrackOrder,
    TrackReport,
    encode_track,
    parse_track,
    track_topic,
)
from icsrl_mav.link.telemetry import Telemetry
from icsrl_mav.referee import HostileReport
from sim_vehicle.telemetry import adsb_vehicle

NOW = 1_765_800_000.0
TOPIC = "icsrl/tracks/C1C500"
HOME = GeoPoint(-35.363262, 149.165237, 584.0)


def message(**changes: object) -> bytes:
    base: dict[str, object] = {
        "icao_address": 0xC1C500,
        "seq": 7,
        "time_unix_s": NOW - 0.2,
        "lat_deg": -35.36,
        "lon_deg": 149.17,
        "altitude_m": 684.0,
        "heading_deg": 90.0,
        "hor_velocity_m_s": 15.0,
    }
    for key, value in changes.items():
        if value is ...:
            base.pop(key)
        else:
            base[key] = value
    return json.dumps(base).encode()


def test_a_good_message_becomes_a_typed_report_in_si_units() -> None:
    r = parse_track(TOPIC, message(callsign="HOST0"), NOW)
    assert isinstance(r, TrackReport), r
    assert (r.icao, r.seq, r.lat_deg, r.lon_deg, r.altitude_m, r.callsign) == (
        0xC1C500,
        7,
        -35.36,
        149.17,
        684.0,
        "HOST0",
    )
    assert r.vn_m_s == pytest.approx(0.0, abs=1e-12) and r.ve_m_s == pytest.approx(15.0)  # heading 90: due east
    local = parse_track(TOPIC, message(lat_deg=..., lon_deg=..., north_m=100.0, east_m=-50.0), NOW)
    assert isinstance(local, TrackReport) and (local.north_m, local.east_m, local.geodetic) == (100.0, -50.0, False)
    hex_id = parse_track(
        TOPIC, message(icao_address="c1c500", heading_deg=..., hor_velocity_m_s=..., vn_m_s=3.0, ve_m_s=4.0), NOW
    )
    assert isinstance(hex_id, TrackReport) and (hex_id.icao, hex_id.vn_m_s, hex_id.ve_m_s) == (0xC1C500, 3.0, 4.0)


def test_encode_and_parse_round_trip() -> None:
    report = TrackReport(0x00ABCD, 3, NOW, 120.5, -2.0, 7.5, north_m=10.0, east_m=20.0, callsign="X1")
    assert parse_track(track_topic("a/b", 0x00ABCD), encode_track(report), NOW) == report
    assert track_topic("a/b", 0x00ABCD) == "a/b/tracks/00ABCD"


BAD = [
    ("not JSON", TOPIC, b"{lat: 1", "not_json", "not JSON"),
    ("not UTF-8", TOPIC, b"\xff\xfe", "not_json", "not JSON"),
    ("a list", TOPIC, b"[1, 2]", "not_object", "JSON list"),
    ("missing time", TOPIC, message(time_unix_s=...), "missing_field", "'time_unix_s'"),
    ("missing altitude", TOPIC, message(altitude_m=...), "missing_field", "'altitude_m'"),
    ("half a position", TOPIC, message(lon_deg=...), "missing_field", "'lon_deg'"),
    ("no velocity", TOPIC, message(heading_deg=..., hor_velocity_m_s=...), "missing_field", "no velocity"),
    ("NaN", TOPIC, message(altitude_m=float("nan")), "not_finite", "altitude_m is nan"),
    ("Infinity", TOPIC, message(hor_velocity_m_s=float("inf")), "not_finite", "hor_velocity_m_s is inf"),
    ("string number", TOPIC, message(altitude_m="684"), "wrong_type", "must be a number"),
    ("bool seq", TOPIC, message(seq=True), "wrong_type", "seq must be an integer"),
    ("degE7", TOPIC, message(lat_deg=-353600000, lon_deg=1491700000), "wrong_units", "degE7"),
    ("altitude in mm", TOPIC, message(altitude_m=684000), "wrong_units", "mm"),
    ("speed in cm/s", TOPIC, message(hor_velocity_m_s=1500), "wrong_units", "cm/s"),
    ("heading in cdeg", TOPIC, message(heading_deg=9000), "wrong_units", "centidegrees"),
    ("time in ms", TOPIC, message(time_unix_s=NOW * 1000), "wrong_units", "milliseconds"),
    ("an old time", TOPIC, message(time_unix_s=NOW - 60), "time_far_from_now", "60.0 s old"),
    ("a future time", TOPIC, message(time_unix_s=NOW + 30), "time_far_from_now", "30.0 s ahead"),
    ("icao out of range", "icsrl/tracks/1000000", message(icao_address=0x1000000), "out_of_range", "icao_address"),
    ("topic and id differ", "icsrl/tracks/C1C501", message(), "topic", "differs from the topic"),
    ("not a track topic", "icsrl/decisions", message(), "topic", "not a track topic"),
    ("two positions", TOPIC, message(north_m=1.0, east_m=2.0), "wrong_type", "two positions"),
    ("too large", TOPIC, b" " * 5000, "too_large", "5000 bytes"),
]


@pytest.mark.parametrize(("case", "topic", "payload", "kind", "words"), BAD, ids=[b[0] for b in BAD])
def test_bad_messages_are_rejected_with_a_kind_and_a_reason(
    case: str, topic: str, payload: bytes, kind: str, words: str
) -> None:
    r = parse_track(topic, payload, NOW)
    assert isinstance(r, Rejection), f"{case}: accepted {r}"
    assert r.kind == kind and words in r.reason, f"{case}: {r.kind}: {r.reason}"
    assert str(r).startswith(topic)


def test_limits_are_checked_and_applied() -> None:
    with pytest.raises(ConfigError, match="max_age_s"):
        FeedLimits(max_age_s=0.0)
    with pytest.raises(ConfigError, match="min_altitude_m"):
        FeedLimits(min_altitude_m=10.0, max_altitude_m=0.0)
    strict = FeedLimits(max_age_s=0.1)
    assert isinstance(parse_track(TOPIC, message(), NOW, strict), Rejection)
    assert isinstance(parse_track(TOPIC, message(), NOW), TrackReport)


def test_order_drops_duplicates_and_late_messages_and_follows_a_restarted_publisher() -> None:
    order = TrackOrder()

    def report(seq: int, t: float) -> TrackReport:
        r = parse_track(TOPIC, message(seq=seq, time_unix_s=t), NOW)
        assert isinstance(r, TrackReport)
        return r

    assert order.admit(TOPIC, report(5, NOW - 1.0)) is None
    dup = order.admit(TOPIC, report(5, NOW - 1.0))
    assert dup is not None and dup.kind == "duplicate"
    late = order.admit(TOPIC, report(4, NOW - 1.5))
    assert late is not None and late.kind == "out_of_order"
    assert order.admit(TOPIC, report(6, NOW - 0.8)) is None
    older_time = order.admit(TOPIC, report(7, NOW - 0.9))
    assert older_time is not None and older_time.kind == "out_of_order" and "older" in older_time.reason
    assert order.admit(TOPIC, report(0, NOW - 0.1)) is None  # the publisher restarted at seq 0, later in time
    assert order.last[0xC1C500] == (0, NOW - 0.1)


@dataclass
class _Tel:
    """The two things :meth:`MqttThreats.take` reads from the vehicle's telemetry."""

    home: GeoPoint | None
    t_s: float


def test_threats_place_reports_in_the_vehicle_frame_and_clock_and_count_rejections() -> None:
    feed = MqttThreats(None, clock=lambda: NOW)
    tel = _Tel(None, 100.0)
    early = feed.take(TOPIC, message(), NOW, tel)
    assert early is not None and early.kind == "not_placeable"  # lat/lon before home is known
    tel.home = HOME
    north, east = 1500.0, -700.0
    lat, lon, alt = NedFrame(HOME).to_geodetic(north, east, -100.0)
    assert feed.take(TOPIC, message(lat_deg=lat, lon_deg=lon, altitude_m=alt, time_unix_s=NOW - 0.5), NOW, tel) is None
    assert feed.take(TOPIC, b"nonsense", NOW, tel) is not None
    assert feed.take(TOPIC, message(lat_deg=lat, lon_deg=lon, altitude_m=alt, time_unix_s=NOW - 0.5), NOW, tel)
    (h,) = feed.hostiles_at(100.0)
    assert (h.icao, h.north_m, h.east_m) == (0xC1C500, pytest.approx(north, abs=1e-6), pytest.approx(east, abs=1e-6))
    assert h.t_s == pytest.approx(99.5)  # measured 0.5 s of wall time ago, on the vehicle clock
    assert h.vn_m_s == pytest.approx(0.0, abs=1e-12) and h.ve_m_s == pytest.approx(15.0)
    # A report a little after the decision time counts at the decision time; further is left to the pipeline
    assert feed.hostiles_at(99.5 - CLOCK_TOLERANCE_S / 2)[0].t_s == pytest.approx(99.5 - CLOCK_TOLERANCE_S / 2)
    assert feed.hostiles_at(99.5 - 2 * CLOCK_TOLERANCE_S)[0].t_s == pytest.approx(99.5)
    s = feed.stats.summary()
    assert s["accepted"] == 1 and s["rejected"] == 3, s
    assert s["rejected_by_kind"] == {"duplicate": 1, "not_json": 1, "not_placeable": 1}, s


def test_the_bridge_relay_gives_the_same_hostile_as_decoding_adsb_vehicle() -> None:
    frame = NedFrame(HOME)
    msg = adsb_vehicle(frame, HostileReport(2, 1234.5, -876.5, 12.0, -9.0), 100.0)
    msg = mav.MAVLink(None).decode(bytearray(msg.pack(mav.MAVLink(None, srcSystem=1))))
    tel = Telemetry()
    tel._frame, tel.home = frame, HOME  # the vehicle reported its home
    tel.update(msg)
    direct = tel.hostiles[msg.ICAO_address]
    relay = AdsbRelay()
    first, second = relay.report(msg, NOW), relay.report(msg, NOW + 1)
    assert first is not None and second is not None and (first.seq, second.seq) == (0, 1)
    assert first.callsign == "HOST2" and first.altitude_m == pytest.approx(684.0)
    feed = MqttThreats(None)
    assert feed.take(track_topic("icsrl", first.icao), encode_track(first), NOW, _Tel(HOME, 10.0)) is None
    (via_mqtt,) = feed.hostiles_at(10.0)
    assert via_mqtt.icao == direct.icao
    for name in ("north_m", "east_m", "vn_m_s", "ve_m_s"):
        assert getattr(via_mqtt, name) == pytest.approx(getattr(direct, name), abs=1e-6), name
    assert math.hypot(via_mqtt.north_m - 1234.5, via_mqtt.east_m + 876.5) < 0.05  # degE7 quantisation only


def test_broker_urls_parse_into_a_config_and_bad_ones_say_why(monkeypatch: pytest.MonkeyPatch) -> None:
    c = MqttConfig.from_url("mqtt://fly:p%40ss@broker.local:1884/uav/7")
    assert (c.host, c.port, c.prefix, c.username, c.password, c.tls) == (
        "broker.local",
        1884,
        "uav/7",
        "fly",
        "p@ss",
        False,
    )
    assert "p@ss" not in repr(c) and c.address == "mqtt://fly@broker.local:1884/uav/7"
    assert MqttConfig.from_url("mqtt://h").port == 1883 and MqttConfig.from_url("mqtt://h").prefix == "icsrl"
    t = MqttConfig.from_url("mqtts://h/p?ca=/etc/ca.pem&insecure=1&client_id=me")
    assert (t.tls, t.port, t.ca_file, t.tls_insecure, t.client_id) == (True, 8883, "/etc/ca.pem", True, "me")
    monkeypatch.setenv("ICSRL_MQTT_PASSWORD", "from-env")
    assert MqttConfig.from_url("mqtt://u@h/p").password == "from-env"
    assert redact("mqtt://u:secret@h:1/p") == "mqtt://u:***@h:1/p"
    for url, words in [
        ("http://h/p", "expected mqtt://"),
        ("mqtt://h:99999/p", "bad port"),
        ("mqtt://h/p?ca=x", "TLS options need mqtts://"),
        ("mqtts://h/p?colour=red", "unknown option"),
        ("mqtt:///p", "host is empty"),
        ("mqtt://h/a/+", "without [+] or #"),
        ("mqtts://h/p?cert=c.pem", "cert_file and key_file go together"),
    ]:
        with pytest.raises(ConfigError, match=words):
            MqttConfig.from_url(url)
    with pytest.raises(ConfigError, match="TLS files"):
        MqttConfig.from_url("mqtts://h/p?ca=/nonexistent/ca.pem").tls_context()


def test_a_stop_command_ends_the_mission_and_others_are_refused() -> None:
    feed = MqttThreats(None)
    assert "rejected" in feed.command(b'{"command": "land"}') and feed.stop_reason is None
    assert "rejected" in feed.command(b"stop") and feed.stats.rejected["command"] == 2
    assert "ending the mission" in feed.command(b'{"command": "stop"}')
    assert feed.stop_reason == "MQTT command stop on icsrl/command"


def test_the_example_message_of_docs_mqtt_md_parses() -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "mqtt.md").read_text()
    example = text.split("```json\n", 1)[1].split("```", 1)[0]
    data = json.loads(example)
    r = parse_track("icsrl/tracks/C1C500", example.encode(), data["time_unix_s"] + 0.1)
    assert isinstance(r, TrackReport), r
    assert r.icao == 0xC1C500 and r.callsign == "HOST0" and r.vn_m_s > 0 > r.ve_m_s  # heading 271.5: west, a bit north


MQTT_LAYERS = {
    "schema": set(),
    "config": set(),
    "client": {"config"},
    "feed": {"schema", "config", "client"},
    "publish": {"schema", "config", "client"},
    "fly": {"config", "feed", "publish"},
}
"""Which modules of ``icsrl_mav/link/mqtt/`` each one may import: only those before it, no cycle."""


def test_the_mqtt_modules_import_only_those_before_them_and_the_package_exports_them() -> None:
    folder = Path(icsrl_mav.link.mqtt.__file__).parent
    assert {p.stem for p in folder.glob("*.py")} == {*MQTT_LAYERS, "__init__"}
    for name, allowed in MQTT_LAYERS.items():
        imported = {
            node.module.removeprefix("icsrl_mav.link.mqtt.")
            for node in ast.walk(ast.parse((folder / f"{name}.py").read_text()))
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("icsrl_mav.link.mqtt.")
        }
        assert imported <= allowed, f"{name}.py imports {sorted(imported - allowed)}"
    for name in icsrl_mav.link.mqtt.__all__:
        assert getattr(icsrl_mav.link.mqtt, name) is not None, name
