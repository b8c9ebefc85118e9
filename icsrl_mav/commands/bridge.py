"""``icsrl bridge``: publish a MAVLink link's ADSB_VEHICLE tracks and vehicle state to MQTT."""

from __future__ import annotations

import argparse
from contextlib import closing

from icsrl_mav.commands._common import connection, mqtt_url, positive_float, raised_as
from icsrl_mav.errors import LinkError, LinkUnavailable

EXIT_CODES = "exit codes: 0 ended (--duration, SIGINT/SIGTERM), 2 bad arguments, 3 MAVLink or broker link lost"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bridge",
        help="publish a MAVLink link's ADSB_VEHICLE tracks and vehicle state to an MQTT broker",
        description="Listen to a MAVLink link (a vehicle, an ADS-B receiver, sim_vehicle) as a ground station and "
        "publish every ADSB_VEHICLE report as a track message on PREFIX/tracks/<ICAO hex> (the schema of "
        "docs/mqtt.md, stamped with this machine's UTC on receipt, a sequence number per track) and the vehicle's "
        "position on PREFIX/vehicle (at most 5 Hz); a retained PREFIX/status/<client id> says online/offline. "
        "It sends no commands other than stream-rate requests. "
        f"{EXIT_CODES}.",
    )
    p.add_argument(
        "--connect",
        required=True,
        type=connection(),
        metavar="STRING",
        help="tcp:HOST:PORT, udpin:HOST:PORT, udpout:..., serial",
    )
    p.add_argument(
        "--broker",
        required=True,
        type=mqtt_url,
        metavar="mqtt://[USER[:PASS]@]HOST:PORT/PREFIX",
        help="the MQTT broker (mqtts:// for TLS; ?ca=FILE&cert=FILE&key=FILE); a password may come from "
        "$ICSRL_MQTT_PASSWORD",
    )
    p.add_argument(
        "--duration", type=positive_float, default=None, metavar="S", help="stop after S wall seconds (default: run)"
    )
    p.add_argument(
        "--no-stream-requests",
        action="store_true",
        help="do not ask the vehicle for stream rates (a passive tap: take what the link sends)",
    )
    p.add_argument(
        "--link-lost", type=positive_float, default=10.0, metavar="S", help="wall s without MAVLink = link lost"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from icsrl_mav.link import autopilot
    from icsrl_mav.link.mavlink import connect
    from icsrl_mav.link.mqtt.config import MqttConfig
    from icsrl_mav.link.mqtt.publish import AdsbRelay, MqttPublisher
    from icsrl_mav.link.session import RealtimeSession
    from icsrl_mav.runtime import EXIT_LINK_LOST, EXIT_SUCCESS, stop_on_signals

    # A link not opened is exit 3, a bad broker URL 2 (cli.EXIT_CODES).
    with raised_as(LinkError, LinkUnavailable):
        publisher = MqttPublisher.open(MqttConfig.from_url(args.broker), role="bridge")
    relay = AdsbRelay()

    class TapSession(RealtimeSession):
        """Every received frame also goes to the relay (ADSB_VEHICLE from any system: a receiver
        is often a component of its own)."""

        def take(self, msg: mav.MAVLink_message) -> None:
            super().take(msg)
            if msg.get_type() == "ADSB_VEHICLE":
                report = relay.report(msg, time.time())
                if report is not None:
                    publisher.track(report)

    code = EXIT_SUCCESS
    with closing(publisher):
        with raised_as(LinkError, LinkUnavailable):
            conn = connect(args.connect)
        session = TapSession(conn, address=args.connect)
        with closing(session):
            if not args.no_stream_requests:
                refused = autopilot.request_streams(session)
                if refused:
                    print(f"bridge: stream requests refused: {', '.join(refused)}")
            print(f"bridge: {args.connect} -> {publisher.link.config.address}", flush=True)
            start = time.monotonic()
            stale_since: float | None = None
            with stop_on_signals() as stop:
                while stop.signal is None:
                    if args.duration is not None and time.monotonic() - start >= args.duration:
                        break
                    session.advance(0.05)
                    publisher.vehicle(session)
                    for text in publisher.link.events():
                        print(f"bridge: mqtt: {text}", flush=True)
                    if session.stale:
                        stale_since = stale_since or time.monotonic()
                        if time.monotonic() - stale_since > args.link_lost:
                            print(f"icsrl bridge: no MAVLink for {args.link_lost} s", file=sys.stderr)
                            code = EXIT_LINK_LOST
                            break
                    else:
                        stale_since = None
    tracks = sum(relay.seq.values()) + len(relay.seq)
    print(f"bridge: published {tracks} track reports of {len(relay.seq)} tracks, {publisher.published} messages in all")
    return code
