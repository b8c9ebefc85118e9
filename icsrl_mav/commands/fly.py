"""``icsrl fly``: fly a decision method on a MAVLink vehicle (sim_vehicle, ArduPilot SITL, ...)."""

from __future__ import annotations

import argparse
import math
import sys
from contextlib import ExitStack, closing
from pathlib import Path
from typing import TYPE_CHECKING

from icsrl_mav.commands._common import (
    add_gcs_arguments,
    add_method_arguments,
    connection,
    float_in,
    latlon,
    mqtt_url,
    number_pair,
    outcome_text,
    output_dir,
    output_file,
    plural,
    positive_float,
    raised_as,
    seed,
    signing_key_file,
    sim_seed,
    write_json,
)
from icsrl_mav.errors import EXIT_LINK_LOST, ConfigError, LinkError, LinkLost, LinkUnavailable, MissionNotFlown
from icsrl_mav.scenario import SCENARIOS

if TYPE_CHECKING:
    from icsrl_mav.link.gcs import GcsForwarder
    from icsrl_mav.link.mqtt.fly import FlyMqtt
    from icsrl_mav.runtime import MissionOptions, MissionResult

DEFAULT_METHOD = "ics"
"""Until the ICS-RL policy ships; then ``ics``."""
EXIT_CODES = (
    "exit codes: 0 mission succeeded, 1 mission failed (shot down, out of area, timeout, interrupted), "
    "2 bad arguments or unsupported vehicle, 3 link lost"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fly",
        help="fly a method on a MAVLink vehicle: take off, fly the mission, hold/land/RTL",
        description="Connect to a MAVLink vehicle, take off (ArduPilot Copter: GUIDED; PX4: OFFBOARD after a 1 s "
        "setpoint stream), fly the scenario's mission "
        "with the chosen decision method (velocity + yaw-rate setpoints at --rate-hz, one decision per decision "
        "step of vehicle time), then hold, land or return. A sim_vehicle in --lockstep is stepped. "
        f"See docs/fly.md. {EXIT_CODES}.",
    )
    p.add_argument(
        "--connect",
        required=True,
        type=connection(),
        metavar="STRING",
        help="tcp:HOST:PORT, udpin:HOST:PORT, udpout:..., serial",
    )
    add_method_arguments(p, DEFAULT_METHOD)
    p.add_argument(
        "--threats",
        type=threats,
        default="mavlink",
        metavar="mavlink|sim:SEED|mqtt://...",
        help="mavlink: hostiles from ADSB_VEHICLE and the scenario from the vehicle (sim_vehicle); "
        "sim:SEED: run the scenario's hostiles and referee in this process; "
        "mqtt://[USER[:PASS]@]HOST:PORT/PREFIX (mqtts:// for TLS): hostile tracks from an MQTT broker, the scenario "
        "from the vehicle, see docs/mqtt.md (default: mavlink)",
    )
    p.add_argument(
        "--publish",
        type=mqtt_url,
        default=None,
        metavar="mqtt://...",
        help="also publish decisions and vehicle state to this MQTT broker (PREFIX/decisions, PREFIX/vehicle); "
        "a password may come from $ICSRL_MQTT_PASSWORD",
    )
    add_gcs_arguments(p)
    p.add_argument(
        "--scenario",
        default="static",
        choices=list(SCENARIOS),
        help="scenario (default: %(default)s; with --threats mavlink it must be the vehicle's)",
    )
    p.add_argument(
        "--scale",
        type=scale,
        default=None,
        metavar="K|measure",
        help="fly every distance and speed x K, times unchanged; with --threats sim:SEED only (default: what the "
        "vehicle can fly, its speed limit parameter over the scenario's v_max, at most 1, or, if it reports none, "
        "measured on a 10 s full-speed leg towards the target after the take-off; 'measure' always measures; "
        "1 with --threats mavlink)",
    )
    target = p.add_mutually_exclusive_group()
    target.add_argument(
        "--target-ne",
        type=number_pair("--target-ne"),
        default=None,
        metavar="N,E",
        help="with --threats sim:SEED: the target N m north and E m east of home, as the vehicle flies "
        "(scaled distances; default: the scenario's; --target-ne=-800,300 for a target south of home)",
    )
    target.add_argument(
        "--target-latlon",
        type=latlon("--target-latlon"),
        default=None,
        metavar="LAT,LON",
        help="with --threats sim:SEED: the target at this latitude, longitude (degrees), placed about the "
        "vehicle's HOME_POSITION (a negative first number needs the = form: --target-latlon=-35.36,149.17)",
    )
    p.add_argument(
        "--set-params",
        type=set_params,
        default=None,
        metavar="NAME=VALUE,...",
        help="set these vehicle parameters before the flight (e.g. WPNAV_SPEED=1500 on ArduCopter, SIM_SPD_XY_MS=14 "
        "on sim_vehicle) and restore their old values at the end, also after Ctrl-C or a failure",
    )
    p.add_argument(
        "--rate-hz", type=float_in(0.5, 100.0), default=20.0, metavar="HZ", help="setpoint stream rate (default 20)"
    )
    p.add_argument(
        "--takeoff-alt",
        type=float_in(0.0, 1000.0, low_open=True),
        default=50.0,
        metavar="M",
        help="take-off altitude (default 50 m)",
    )
    p.add_argument("--on-exit", default="hold", choices=["hold", "land", "rtl"], help="mode at the end (default: hold)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the method (default 0)")
    p.add_argument(
        "--log", type=output_dir, default=None, metavar="DIR", help="write decisions.jsonl and flight.tlog here"
    )
    p.add_argument("--json", type=output_file, default=None, metavar="PATH", help="write the mission summary as JSON")
    p.add_argument(
        "--signing-key-file",
        type=signing_key_file,
        default=None,
        metavar="PATH",
        help="sign the link with MAVLink2 signing (the 32-byte key as 64 hex digits, the vehicle's key); frames "
        "from the vehicle not signed with it are dropped (docs/security.md)",
    )
    p.add_argument(
        "--allow-real-vehicle",
        action="store_true",
        help=(
            "fly a vehicle not recognised as a simulator (none of the SIM_/SIH_ parameters of "
            "ArduPilot SITL, PX4 SITL / SIH or sim_vehicle answers within 2.5 s): a real one"
        ),
    )
    p.add_argument(
        "--link-lost", type=positive_float, default=10.0, metavar="S", help="wall s without telemetry = link lost"
    )
    p.set_defaults(func=run)


def threats(text: str) -> str:
    """``--threats``: ``mavlink``, ``sim:SEED`` or an MQTT broker URL (checked, kept as given)."""
    if text == "mavlink":
        return text
    if text.startswith(("mqtt://", "mqtts://")):
        return mqtt_url(text)
    try:
        sim_seed(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected mavlink, sim:SEED (e.g. sim:3) or mqtt://HOST:PORT/PREFIX"
        ) from None
    return text


def parse_threats(text: str) -> int | None:
    """``mavlink`` (or an MQTT URL) -> None; ``sim:SEED`` -> SEED (a value :func:`threats` took)."""
    return None if text == "mavlink" or text.startswith(("mqtt://", "mqtts://")) else sim_seed(text)


def scale(text: str) -> float | str:
    """``--scale``: ``measure`` or a finite number K > 0."""
    if text == "measure":
        return text
    try:
        return positive_float(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{exc}: expected a number K > 0 or 'measure'") from None


def set_params(text: str) -> dict[str, float]:
    """``--set-params`` through :func:`parse_params`."""
    try:
        return parse_params(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def parse_params(text: str) -> dict[str, float]:
    """``"WPNAV_SPEED=1500,GUID_TIMEOUT=3"`` -> ``{name: value}``; :class:`ConfigError` naming the bad item."""
    out: dict[str, float] = {}
    for item in text.split(","):
        name, sep, value = item.strip().partition("=")
        name = name.strip()
        if not sep or not name or len(name) > 16:
            raise ConfigError(f"--set-params item {item!r}: expected NAME=VALUE with a name of 1-16 characters")
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(f"--set-params {name}={value!r}: the value is not a number") from None
        if not math.isfinite(number):
            raise ConfigError(f"--set-params {name}={value}: the value must be finite")
        out[name] = number
    return out


def run(args: argparse.Namespace) -> int:
    """Open the links, set the parameters, fly, restore, say the outcome. Errors are raised:
    ``cli.EXIT_CODES`` says them and gives the exit code (a link not opened: 3, lost in flight: 3,
    a command the vehicle refused: 1, anything else: 2)."""
    from icsrl_mav.link.autopilot import CommandRefused
    from icsrl_mav.link.gcs import open_gcs
    from icsrl_mav.link.mqtt.fly import open_mqtt
    from icsrl_mav.link.vehicle_params import applied_params
    from icsrl_mav.methods import get_method
    from icsrl_mav.runtime import fan_out, fly_mission, open_session, stop_on_signals
    from icsrl_mav.runtime.scale import scale_from_params

    options = _mission_options(args)
    # Checked here (files only); loaded once connected, so that a refused connection is said at once.
    build_method = get_method(args.method).builder(args.policy)
    log_dir: Path | None = args.log
    tlog = log_dir / "flight.tlog" if log_dir is not None else None
    with ExitStack() as stack:
        with raised_as(LinkError, LinkUnavailable):
            mqtt = stack.enter_context(closing(open_mqtt(args.threats, args.publish)))
            session = open_session(
                args.connect,
                allow_real_vehicle=args.allow_real_vehicle,
                tlog_path=tlog,
                signing_key=args.signing_key_file,
            )
        stack.callback(session.close)
        gcs = open_gcs(args, session)
        if gcs is not None:
            stack.callback(gcs.close)
        method = build_method(options.scenario, args.seed)
        stack.enter_context(applied_params(session, args.set_params or {}, say=_say, warn=_warn))
        if args.scale is None and options.threats_seed is not None:
            options = scale_from_params(session, options, print)
        clock = "lockstep" if session.lockstep else "real time"
        scale_text = "measured after the take-off" if options.measure_scale else f"{options.scale:g}"
        print(f"fly: {args.method} on {args.connect} ({clock}), scale {scale_text}")
        decision_log = None
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
            decision_log = stack.enter_context((log_dir / "decisions.jsonl").open("w"))
        stop = stack.enter_context(stop_on_signals())
        k = "?" if options.measure_scale else repr(options.scale)  # fly_mission fills in a measured K
        header = f"{args.method} seed {args.seed} {args.scenario} K={k}"
        with raised_as(LinkError, LinkLost), raised_as(CommandRefused, MissionNotFlown):
            result = fly_mission(
                session,
                method,
                options,
                decision_log=decision_log,
                stop=stop,
                say=print,
                header=header,
                feed=mqtt.feed,
                publisher=fan_out(mqtt.publisher, gcs),
            )
    _say_result(args, result, mqtt, gcs)
    if result.exit_code == EXIT_LINK_LOST:
        print(f"icsrl fly: {result.reason}", file=sys.stderr)
    return result.exit_code


def _mission_options(args: argparse.Namespace) -> MissionOptions:
    """The flags as :class:`~icsrl_mav.runtime.MissionOptions` (each value was checked by its
    ``type=``, icsrl_mav.commands._common; here only how they combine)."""
    from icsrl_mav.runtime import MissionOptions
    from icsrl_mav.scenario import get_scenario

    threats_seed = parse_threats(args.threats)
    measure = args.scale == "measure"
    if threats_seed is None and args.scale not in (None, 1.0):
        raise ConfigError(
            "--scale needs --threats sim:SEED: with --threats mavlink the vehicle plays the scenario at full scale"
        )
    return MissionOptions(
        get_scenario(args.scenario),
        threats_seed=threats_seed,
        scale=1.0 if args.scale is None or measure else args.scale,
        rate_hz=args.rate_hz,
        on_exit=args.on_exit,
        takeoff_alt_m=args.takeoff_alt,
        link_lost_s=args.link_lost,
        target_ne_m=args.target_ne,
        target_latlon=args.target_latlon,
        measure_scale=measure,
    )


def _say(text: str) -> None:
    print(f"fly: {text}")


def _warn(text: str) -> None:
    print(f"icsrl fly: warning: {text}", file=sys.stderr)


def _say_result(args: argparse.Namespace, result: MissionResult, mqtt: FlyMqtt, gcs: GcsForwarder | None) -> None:
    """The outcome line, the expert usage, the ``--json`` summary and where the logs are."""
    from icsrl_mav.pipeline import format_expert_usage

    summary = {"method": args.method, "scenario": args.scenario, "connect": args.connect, **result.summary()}
    if mqtt.active:
        summary["mqtt"] = mqtt.summary()
    if gcs is not None:
        summary["gcs"] = gcs.summary()
    print(
        f"fly: {outcome_text(result.outcome)} after {result.mission_time_s:.0f} s of mission time, "
        f"{plural(result.decisions, 'decision')}, {plural(result.setpoints_sent, 'setpoint')}, "
        f"{plural(result.exposure_events, 'exposure')}"
    )
    if result.expert_usage:
        print(f"fly: expert usage {format_expert_usage(result.expert_usage)}")
    if args.json:
        write_json(args.json, summary)
    if args.log is not None:
        print(f"fly: logs in {args.log} (decisions.jsonl, flight.tlog)")
