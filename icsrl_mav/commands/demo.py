"""``icsrl demo``: a seeded mission flown through MAVLink on sim_vehicle, with its picture and logs."""

from __future__ import annotations

import argparse
from pathlib import Path

from icsrl_mav.commands._common import add_gcs_arguments, add_method_arguments, int_in, output_dir
from icsrl_mav.scenario import SCENARIOS
from sim_vehicle.cli import MAX_SEED as MAX_SIM_SEED

DEFAULT_METHOD = "ics"
"""Until the ICS-RL policy ships; then ``ics``."""
DEFAULT_SEED = 4


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="fly a seeded mission through MAVLink on sim_vehicle; write demo.png and the logs",
        description="Start sim_vehicle (lockstep) as a subprocess, take off and fly one seeded mission of the "
        "scenario (--scenario) through MAVLink with the chosen method, print progress and the outcome, and write "
        "OUT/demo.png (track coloured by the expert in control, hostiles, detection and attack circles, "
        "exposures), OUT/decisions.jsonl, OUT/flight.tlog (ours) and OUT/vehicle.tlog (the vehicle's).",
    )
    add_method_arguments(p, DEFAULT_METHOD)
    p.add_argument(
        "--seed",
        type=int_in(0, MAX_SIM_SEED),
        default=DEFAULT_SEED,
        help=f"scenario and method seed, the vehicle's SIM_SEED (0..{MAX_SIM_SEED}; default: %(default)s)",
    )
    p.add_argument("--scenario", default="static", choices=list(SCENARIOS), help="scenario")
    add_gcs_arguments(p)
    p.add_argument(
        "--out",
        type=output_dir,
        default=Path("demo"),
        metavar="DIR",
        help="output folder, its parent must exist (default: demo/)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icsrl_mav.commands._common import outcome_text, plural, write_json
    from icsrl_mav.link.gcs import open_gcs
    from icsrl_mav.methods import get_method
    from icsrl_mav.pipeline import format_expert_usage
    from icsrl_mav.plotting import draw_mission
    from icsrl_mav.runtime import MissionOptions, fly_mission, open_session, stop_on_signals
    from icsrl_mav.scenario import get_scenario
    from icsrl_mav.world import World
    from sim_vehicle.testing import VehicleProcess

    start = time.monotonic()
    config = get_scenario(args.scenario)
    method = get_method(args.method).build(config, args.seed, args.policy)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    sim = [sys.executable, "-m", "sim_vehicle", "--lockstep", "--seed", str(args.seed), "--scenario", args.scenario]
    sim += ["--epoch", "1700000000", "--tlog", str(out / "vehicle.tlog")]
    print(f"demo: {args.method} on sim_vehicle (lockstep, scenario {args.scenario}, seed {args.seed})")
    with VehicleProcess(sim) as vehicle:
        session = open_session(vehicle.address, tlog_path=out / "flight.tlog")
        gcs = None
        try:
            gcs = open_gcs(args, session, prefix="demo")
            with (out / "decisions.jsonl").open("w") as log, stop_on_signals() as stop:
                options = MissionOptions(config, on_exit="land")
                header = f"{args.method} seed {args.seed} {args.scenario} K=1"
                result = fly_mission(
                    session, method, options, decision_log=log, stop=stop, say=print, header=header, publisher=gcs
                )
        finally:
            session.close()
            if gcs is not None:
                gcs.close()
    waypoints = World(config, n=1, seed=args.seed).h_waypoints[0]  # the vehicle's world: same seed
    fig, ax = plt.subplots(figsize=(6.4, 7.8))  # the legend goes under the map
    title = f"{get_method(args.method).label} over MAVLink, seed {args.seed}"
    names = draw_mission(
        ax, result.records, config, result.outcome, waypoints, title=title, duration_s=result.mission_time_s
    )
    fig.tight_layout()
    fig.savefig(out / "demo.png", dpi=120)
    plt.close(fig)
    wall_s = time.monotonic() - start
    summary = {"method": args.method, "seed": args.seed, "scenario": args.scenario, **result.summary()}
    summary["expert_names"] = None if names is None else list(names)
    summary["wall_s"] = round(wall_s, 2)
    write_json(out / "summary.json", summary)
    print(
        f"demo: {outcome_text(result.outcome)} after {result.mission_time_s:.0f} s of mission time, "
        f"{plural(result.decisions, 'decision')}, {plural(result.exposure_events, 'exposure')}; "
        f"{wall_s:.1f} s wall. Wrote {out / 'demo.png'}"
    )
    if result.expert_usage:
        print(f"demo: expert usage {format_expert_usage(result.expert_usage)}")
    return result.exit_code
