"""Command line of the simulated vehicle, shared by ``python -m sim_vehicle`` and ``icsrl sim``.

Every value is checked by its argparse ``type=`` before anything starts (ranges, finite
numbers, resolvable addresses, an existing folder for the tlog, a readable key file): a bad
one ends the command with one line and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from collections.abc import Callable

from icsrl_mav.errors import ConfigError, IcsrlError
from icsrl_mav.geo import GeoPoint
from icsrl_mav.scenario import SCENARIOS, get_scenario
from icsrl_mav.validate import float_in, int_in, nonnegative_int, output_file, positive_float, signing_key_file
from sim_vehicle.config import DEFAULT_HOME, VehicleConfig
from sim_vehicle.links import Endpoint, parse_endpoint

MAX_SEED = 16_777_215
"""SIM_SEED's range, 0..2^24 - 1 (a REAL32 parameter holds integers exactly up to there)."""
MAX_EPOCH_UNIX_S = 4_102_444_800.0
"""2100-01-01 UTC."""
GCS_FAILSAFE_ACTIONS = {"off": 0, "rtl": 1, "land": 5, "brake": 7}
"""--gcs-failsafe -> FS_GCS_ENABLE (ArduCopter's values)."""
MIN_SPEEDUP = 0.01
"""--speedup's least K: 100 s of wall time per s of vehicle time (below it a run would not end)."""
DEFAULT_TCP = Endpoint("tcpin", "127.0.0.1", 5760)


def _endpoint(default_kind: str, kinds: tuple[str, ...]) -> Callable[[str], Endpoint]:
    """argparse type= for a link: parsed, and its host resolved, before anything starts."""

    def parse(text: str) -> Endpoint:
        try:
            return parse_endpoint(text, default_kind, kinds)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def home_point(text: str) -> GeoPoint:
    """``LAT,LON,ALT`` (deg, deg, m AMSL) -> GeoPoint."""
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT, got {text!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise argparse.ArgumentTypeError(f"{text!r}: not finite numbers")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -500 <= alt <= 10_000):
        raise argparse.ArgumentTypeError(f"{text!r}: need -90 <= LAT <= 90, -180 <= LON <= 180, -500 <= ALT <= 10000")
    return GeoPoint(lat, lon, alt)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tcp",
        action="append",
        type=_endpoint("tcpin", ("tcpin",)),
        default=None,
        metavar="HOST:PORT",
        help="serve MAVLink on TCP like ArduPilot SITL (repeatable; default 127.0.0.1:5760; port 0 = free port)",
    )
    p.add_argument(
        "--out",
        action="append",
        type=_endpoint("udpout", ("udpout",)),
        default=[],
        metavar="udpout:HOST:PORT",
        help="also send to a ground station over UDP (repeatable), e.g. udpout:127.0.0.1:14550; the socket is "
        "connected to that peer and takes frames from it only",
    )
    p.add_argument(
        "--udp-in",
        action="append",
        type=_endpoint("udpin", ("udpin",)),
        default=[],
        metavar="HOST:PORT",
        help="listen for a ground station on UDP (repeatable), e.g. 127.0.0.1:14551; it answers whoever spoke "
        "last, so bind it to 127.0.0.1 or turn signing on",
    )
    p.add_argument(
        "--signing-key-file",
        type=signing_key_file,
        default=None,
        metavar="PATH",
        help="MAVLink2 signing on: a file with the 32-byte key as 64 hex digits; unsigned, wrongly signed and "
        "replayed frames are dropped, everything sent is signed (docs/security.md)",
    )
    p.add_argument(
        "--speedup",
        type=float_in(MIN_SPEEDUP, 1000.0),
        default=1.0,
        help=f"real time x K ({MIN_SPEEDUP:g} <= K <= 1000; default 1)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="vehicle time advances only on step requests (COMMAND_LONG 31010), see docs/sim_vehicle.md",
    )
    p.add_argument(
        "--tlog",
        type=output_file,
        default=None,
        metavar="PATH",
        help="record all traffic as a .tlog (its folder must exist)",
    )
    p.add_argument("--scenario", default="static", choices=list(SCENARIOS), help="scenario (default: static)")
    p.add_argument(
        "--seed",
        type=int_in(0, MAX_SEED),
        default=0,
        help=f"scenario seed, the SIM_SEED parameter (0..{MAX_SEED}; default 0)",
    )
    p.add_argument(
        "--home",
        type=home_point,
        default=DEFAULT_HOME,
        metavar="LAT,LON,ALT",
        help=f"home (deg, deg, m); default {DEFAULT_HOME.lat_deg},{DEFAULT_HOME.lon_deg},{DEFAULT_HOME.alt_m}",
    )
    p.add_argument("--sysid", type=int_in(1, 255), default=1, help="MAVLink system id (1..255; default 1)")
    p.add_argument(
        "--setpoint-timeout",
        type=float_in(0.1, 30.0),
        default=1.0,
        metavar="S",
        help="GUID_TIMEOUT (PX4 personality: COM_OF_LOSS_T): hold position after S s of vehicle time "
        "without a setpoint (0.1..30; default 1)",
    )
    p.add_argument(
        "--ready-after",
        type=float_in(0.0, 3600.0),
        default=1.0,
        metavar="S",
        help="pre-arm checks pass after S s of vehicle time (0..3600; default 1)",
    )
    p.add_argument(
        "--epoch",
        type=float_in(0.0, MAX_EPOCH_UNIX_S),
        default=None,
        metavar="UNIX_S",
        help="UTC at vehicle time 0 (default: now; give one for reproducible logs)",
    )
    p.add_argument(
        "--autopilot",
        default="ardupilot",
        choices=["ardupilot", "px4"],
        help="personality: ArduCopter (default) or PX4 (modes, OFFBOARD sequence); see docs/fly.md",
    )
    p.add_argument(
        "--seed-key",
        type=nonnegative_int,
        default=None,
        metavar="B",
        help="seed the world with SeedSequence([seed, B]): episode B of an evaluation run one world per batch",
    )
    p.add_argument(
        "--velocity-tc",
        type=float_in(0.0, 5.0),
        default=0.5,
        metavar="S",
        help="SIM_VEL_TC_S: velocity loop time constant (0..5; default 0.5; 0 = velocity setpoints flown at once)",
    )
    p.add_argument(
        "--airborne",
        type=float_in(0.0, 1000.0, low_open=True),
        default=None,
        metavar="ALT",
        help="start armed in GUIDED at ALT m, at the world's start velocity, episode clock running (evaluation)",
    )
    p.add_argument(
        "--gcs-failsafe",
        default="off",
        choices=list(GCS_FAILSAFE_ACTIONS),
        help="FS_GCS_ENABLE: RTL, LAND or BRAKE when no ground-station HEARTBEAT came for --gcs-timeout s while armed "
        "(default off, as ArduCopter)",
    )
    p.add_argument(
        "--gcs-timeout",
        type=float_in(2.0, 120.0),
        default=5.0,
        metavar="S",
        help="FS_GCS_TIMEOUT, s of vehicle time (2..120; default 5, as ArduCopter)",
    )
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="stop after S s of wall time")
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="log connections, handler errors, frames dropped for slow readers and frames refused by signing",
    )


def config_from_args(args: argparse.Namespace) -> VehicleConfig:
    return VehicleConfig(
        scenario=get_scenario(args.scenario),
        seed=args.seed,
        home=args.home,
        system_id=args.sysid,
        setpoint_timeout_s=args.setpoint_timeout,
        ready_after_s=args.ready_after,
        epoch_unix_s=time.time() if args.epoch is None else args.epoch,
        seed_key=args.seed_key,
        autopilot=args.autopilot,
        velocity_tc_s=args.velocity_tc,
        airborne_alt_m=args.airborne,
        gcs_failsafe=GCS_FAILSAFE_ACTIONS[args.gcs_failsafe],
        gcs_timeout_s=args.gcs_timeout,
    )


def run(args: argparse.Namespace) -> int:
    from sim_vehicle.server import SimServer
    from sim_vehicle.vehicle import Vehicle

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    config = config_from_args(args)
    server = SimServer(
        Vehicle(config, lockstep=args.lockstep),
        args.tcp or [DEFAULT_TCP],
        args.out,
        speedup=args.speedup,
        tlog_path=args.tlog,
        signing_key=args.signing_key_file,
        udp_in=args.udp_in,
    )
    server.open()
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    clock = "lockstep" if args.lockstep else f"real time x{args.speedup:g}"
    for lst in server.listeners:
        print(f"sim_vehicle: listening on tcp:{lst.host}:{lst.port}", flush=True)
    for link in server.links:
        print(f"sim_vehicle: UDP link {link.name}", flush=True)
    signing = "signing on" if server.signing.active else "signing off"
    print(
        f"sim_vehicle: {clock}, scenario {args.scenario}, seed {args.seed}, sysid {args.sysid}, {signing}", flush=True
    )
    try:
        server.serve(args.duration)
    finally:
        server.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_vehicle", description=__doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except IcsrlError as exc:
        print(f"sim_vehicle: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sim_vehicle: interrupted", file=sys.stderr)
        return 130
