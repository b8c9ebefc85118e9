"""``icsrl replay``: re-run the decision pipeline on a recorded flight, report it, publish it."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from icsrl_mav.commands._common import (
    add_policy_argument,
    connection,
    finite_float,
    input_file,
    latlon,
    number_pair,
    output_file,
    positive_float,
    seed,
    sim_seed,
    sim_threats,
)
from icsrl_mav.methods import METHODS
from icsrl_mav.scenario import SCENARIOS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a flight log (.tlog, ArduPilot .bin, PX4 .ulg): rebuild telemetry, re-run the decisions, report",
        description="Read a flight log: a .tlog (ours from icsrl fly / icsrl demo, or any ground station's, e.g. "
        "MAVProxy's), an ArduPilot dataflash .bin or a PX4 ULog .ulg (told apart by their content, not the "
        "name). Rebuild the own state and the hostiles over time and re-run "
        "the pipeline at each recorded decision time: decisions recorded in our own tlogs (bit-exact), or given "
        "with --decisions (the decisions.jsonl of the same flight, for a .bin, a .ulg or another station's "
        "tlog, with --method). The "
        "method, seed and scenario come from our log's header unless given. Without decisions it reports the "
        "flight's metrics. --threats sim:SEED runs the scenario's referee against the logged flight (a log "
        "that holds no hostiles). --publish re-sends the log's frames to a ground station at --speed times real "
        "time first. A truncated or corrupt log is replayed up to the damage and reported with its byte offset "
        "(exit 2). See docs/fly.md.",
    )
    p.add_argument("file", type=input_file, metavar="FILE", help="a .tlog, an ArduPilot dataflash .bin or a PX4 .ulg")
    p.add_argument("--method", default=None, choices=list(METHODS), help="method to re-run (default: the log's)")
    add_policy_argument(p, "default: the method's shipped policy under policies/")
    p.add_argument("--seed", type=seed, default=None, help="method seed (default: the log's, else 0)")
    p.add_argument(
        "--scenario", default=None, choices=list(SCENARIOS), help="scenario (default: the log's, else static)"
    )
    p.add_argument(
        "--scale", type=positive_float, default=None, metavar="K", help="mission scale K (default: the log's, else 1)"
    )
    p.add_argument(
        "--decisions",
        type=input_file,
        default=None,
        metavar="JSONL",
        help="decisions.jsonl of icsrl fly for this flight: re-run the pipeline at its decision times",
    )
    p.add_argument(
        "--threats",
        type=sim_threats,
        default=None,
        metavar="sim:SEED",
        help="run the scenario's hostiles and referee against the logged flight from its first decision on "
        "(default: the hostiles and scenario state in the log)",
    )
    target = p.add_mutually_exclusive_group()
    target.add_argument(
        "--target-ne",
        type=number_pair("--target-ne"),
        default=None,
        metavar="N,E",
        help="with --threats: the target as fly --target-ne placed it (N m north, E m east of home, vehicle scale)",
    )
    target.add_argument(
        "--target-latlon",
        type=latlon("--target-latlon"),
        default=None,
        metavar="LAT,LON",
        help="with --threats: as fly --target-latlon placed it",
    )
    p.add_argument("--json", type=output_file, default=None, metavar="PATH", help="write the report as JSON")
    p.add_argument("--plot", type=output_file, default=None, metavar="PNG", help="draw the replayed flight")
    p.add_argument(
        "--publish",
        type=connection(("udpout",)),
        default=None,
        metavar="udpout:HOST:PORT",
        help="first re-send the log's frames there, paced like the flight (pymavlink's mavplayback)",
    )
    p.add_argument(
        "--speed", type=finite_float, default=1.0, metavar="X", help="--publish at X times real time (default 1)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from icsrl_mav.commands._common import plural, write_json
    from icsrl_mav.errors import ConfigError
    from icsrl_mav.link.decisions import load_decisions
    from icsrl_mav.link.replay import check_has_frames, check_publish, publish_log, read_header, replay_log
    from icsrl_mav.methods import get_method
    from icsrl_mav.scenario import get_scenario

    # Every value was checked by its type= (icsrl_mav.commands._common); here only how they combine.
    threats_seed = None if args.threats is None else sim_seed(args.threats)
    target = None
    if args.target_ne is not None:
        target = ("ne", args.target_ne)
    elif args.target_latlon is not None:
        target = ("latlon", args.target_latlon)
    if target is not None and threats_seed is None:
        raise ConfigError("--target-ne/--target-latlon move the referee's target: give --threats sim:SEED too")
    if args.publish is None and args.speed != 1.0:
        raise ConfigError("--speed paces --publish: give --publish udpout:HOST:PORT too")
    if args.publish is not None:
        check_publish(args.publish, args.speed)  # --speed > 0
    check_has_frames(args.file)
    header = read_header(args.file)
    decisions, logged_scale = load_decisions(args.decisions) if args.decisions is not None else (None, None)
    method_name = args.method or (header.method if header else None)
    build = None
    if method_name is not None:
        build = get_method(method_name).builder(args.policy)  # a policy made for another method ends here
    elif args.policy is not None:
        raise ConfigError(f"replay: --policy {args.policy} needs a method: give --method (the log names none)")
    if method_name is None and decisions is not None:
        raise ConfigError(f"replay: {args.file} has no icsrl fly header: give --method for the --decisions")
    if args.method is not None and header is None and decisions is None:
        raise ConfigError(
            f"replay: {args.file} records no decisions: give --decisions (the flight's decisions.jsonl) to re-run "
            f"{args.method}"
        )
    seed = args.seed if args.seed is not None else (header.seed if header else 0)
    scenario = args.scenario or (header.scenario if header else "static")
    scale = args.scale or (header.scale if header else None) or logged_scale or 1.0
    config = get_scenario(scenario)

    if args.publish is not None:
        print(f"replay: publishing {args.file} to {args.publish} at {args.speed:g}x")
        sent = publish_log(args.file, args.publish, args.speed, say=print)
        print(
            f"replay: published {plural(sent.frames, 'frame')}, {sent.log_s:.1f} s of the log "
            f"in {sent.wall_s:.1f} s wall"
        )

    make = None if build is None else (lambda: build(config, seed))
    result = replay_log(args.file, make, config, scale, decisions=decisions, threats_seed=threats_seed, target=target)
    summary: dict[str, Any] = {
        "file": str(args.file),
        "seed": seed,
        "scenario": scenario,
        "scale": scale,
        "threats": args.threats or "log",
        **result.summary(),
    }
    summary["method"] = method_name
    _say(result, method_name, seed)
    if args.json:
        write_json(args.json, summary)
    if args.plot:
        _plot(args.plot, result, config, method_name, scale)
    if result.error is not None:
        print(
            f"icsrl replay: error: {result.error} (replayed the {plural(result.frames, 'frame')} before it)",
            file=sys.stderr,
        )
        return 2
    return 0


def _say(result: Any, method: str | None, seed: int) -> None:
    from icsrl_mav.commands._common import outcome_text, plural
    from icsrl_mav.pipeline import format_expert_usage

    f = result.flight.summary()
    if f["duration_s"] is not None:
        print(
            f"replay: flight {f['duration_s']:.0f} s of vehicle time from t={f['first_t_s']:.1f} s, "
            f"{f['distance_m']:.0f} m flown, top speed {f['max_speed_m_s']:.1f} m/s, "
            f"highest {f['max_altitude_m']:.1f} m, modes {' > '.join(f['mode_names']) or 'none reported'}"
        )
    mission = "" if result.mission_time_s is None else f" after {result.mission_time_s:.0f} s of mission time"
    exposures = "" if result.exposure_events is None else f", {plural(result.exposure_events, 'exposure')}"
    n = len(result.decisions)
    if n:
        error = result.command_error()
        print(
            f"replay: {plural(result.frames, 'frame')}, {plural(n, 'decision')}, {result.matched} matched bit for "
            f"bit ({100 * result.matched / n:.1f}%), {result.close} close (largest |da| "
            f"{error['max_abs_a_m_s2']:.3g} m/s2, |dw| {error['max_abs_w_rad_s']:.3g} rad/s), "
            f"{outcome_text(result.outcome)}{mission}{exposures} ({method}, seed {seed})"
        )
        if result.expert_usage:
            print(f"replay: expert usage {format_expert_usage(result.expert_usage)}")
    else:
        print(
            f"replay: {plural(result.frames, 'frame')}, no decisions recorded, "
            f"{outcome_text(result.outcome)}{mission}{exposures}"
        )


def _plot(path: Path, result: Any, config: Any, method: str | None, scale: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icsrl_mav.plotting import draw_replay

    fig = plt.figure(figsize=(6.4, 10.4), layout="constrained")  # the map's legend goes under it
    draw_replay(fig, result, config, title=f"replay ({method})" if result.records else "replay (no decisions)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")
