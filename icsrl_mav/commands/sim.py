"""``icsrl sim``: run the lightweight MAVLink SITL vehicle (``sim_vehicle``)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from sim_vehicle.cli import add_arguments

    p = sub.add_parser(
        "sim",
        help="run the MAVLink SITL vehicle (ArduCopter semantics) on one scenario world",
        description="Serve a simulated multicopter over MAVLink (TCP like ArduPilot SITL, UDP out to ground "
        "stations), flying one world of the scenario. See docs/sim_vehicle.md.",
    )
    add_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sim_vehicle.cli import run as run_sim

    return run_sim(args)
