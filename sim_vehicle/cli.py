"""Command line of the simulated vehicle, shared by ``python -m sim_vehicle`` and ``icsrl sim``."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from pathlib import Path

from icsrl_mav.errors import ConfigError, IcsrlError
from icsrl_mav.geo import GeoPoint
from icsrl_mav.scenario import SCENARIOS, get_scenario
from sim_vehicle.config import DEFAULT_HOME, VehicleConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tcp",
        action="append",
        default=None,
        metavar="HOST:PORT",
        help="serve MAVLink on TCP like ArduPilot SITL (repeatable; default 127.0.0.1:5760; port 0 = free port)",
    )
    p.add_argument(
        "--out",
        action="append",
        default=[],
        metavar="udpout:HOST:PORT",
        help="also send to a ground station over UDP (repeatable), e.g. udpout:127.0.0.1:14550",
    )
    p.add_argument("--speedup", type=float, default=1.0, help="real time x K (default 1)")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="vehicle time advances only on step requests (COMMAND_LONG 31010), see docs/sim_vehicle.md",
    )
    p.add_argument("--tlog", type=Path, default=None, metavar="PATH", help="record all traffic as a .tlog")
    p.add_argument("--scenario", default="static", choices=sorted(SCENARIOS), help="scenario (default: static)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed, the SIM_SEED parameter (default 0)")
    p.add_argument(
        "--home",
        default=None,
        metavar="LAT,LON,ALT",
        help=f"home (deg, deg, m); default {DEFAULT_HOME.lat_deg},{DEFAULT_HOME.lon_deg},{DEFAULT_HOME.alt_m}",
    )
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument(
        "--setpoint-timeout",
        type=float,
        default=1.0,
        metavar="S",
        help="GUID_TIMEOUT: hold position after S s of vehicle time without a setpoint (default 1)",
    )
    p.add_argument(
        "--ready-after",
        type=float,
        default=1.0,
        metavar="S",
        help="pre-arm checks pass after S s of vehicle time (default 1)",
    )
    p.add_argument(
        "--epoch",
        type=float,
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
        type=int,
        default=None,
        metavar="B",
        help="seed the world with SeedSequence([seed, B]): episode B of an evaluation run one world per batch",
    )
    p.add_argument(
        "--velocity-tc",
        type=float,
        default=0.5,
        metavar="S",
        help="SIM_VEL_TC_S: velocity loop time constant (default 0.5; 0 = velocity setpoints flown at once)",
    )
    p.add_argument(
        "--airborne",
        type=float,
        default=None,
        metavar="ALT",
        help="start armed in GUIDED at ALT m, at the world's start velocity, episode clock running (evaluation)",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S s of wall time")
    p.add_argument("-v", "--verbose", action="store_true", help="log connections and handler errors")


def parse_home(text: str | None) -> GeoPoint:
    if text is None:
        return DEFAULT_HOME
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError(f"--home: expected LAT,LON,ALT, got {text!r}") from None
    return GeoPoint(lat, lon, alt)


def config_from_args(args: argparse.Namespace) -> VehicleConfig:
    return VehicleConfig(
        scenario=get_scenario(args.scenario),
        seed=args.seed,
        home=parse_home(args.home),
        system_id=args.sysid,
        setpoint_timeout_s=args.setpoint_timeout,
        ready_after_s=args.ready_after,
        epoch_unix_s=time.time() if args.epoch is None else args.epoch,
        seed_key=args.seed_key,
        autopilot=args.autopilot,
        velocity_tc_s=args.velocity_tc,
        airborne_alt_m=args.airborne,
    )


def run(args: argparse.Namespace) -> int:
    from sim_vehicle.links import parse_endpoint
    from sim_vehicle.server import SimServer
    from sim_vehicle.vehicle import Vehicle

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    config = config_from_args(args)
    tcp = [parse_endpoint(t, "tcpin") for t in (args.tcp or ["127.0.0.1:5760"])]
    outs = [parse_endpoint(o, "udpout") for o in args.out]
    server = SimServer(Vehicle(config, lockstep=args.lockstep), tcp, outs, speedup=args.speedup, tlog_path=args.tlog)
    server.open()
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    clock = "lockstep" if args.lockstep else f"real time x{args.speedup:g}"
    for lst in server.listeners:
        print(f"sim_vehicle: listening on tcp:{lst.host}:{lst.port}", flush=True)
    for link in server.links:
        print(f"sim_vehicle: sending to {link.name}", flush=True)
    print(f"sim_vehicle: {clock}, scenario {args.scenario}, seed {args.seed}, sysid {args.sysid}", flush=True)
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
