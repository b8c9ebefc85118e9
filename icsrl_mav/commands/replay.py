"""``icsrl replay``: re-run the decision pipeline on a recorded flight and check every decision."""

from __future__ import annotations

import argparse
from pathlib import Path

from icsrl_mav.methods import METHODS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a flight's tlog: rebuild telemetry, re-run the pipeline at the recorded decisions",
        description="Read a tlog written by icsrl fly / icsrl demo, rebuild the own state and the hostiles over "
        "time, re-run the pipeline at each recorded decision time (the method, seed and scenario from the log's "
        "header unless given) and report per decision whether it matches the recorded one (bit-exact on our "
        "own logs). A truncated log is replayed up to the cut and reported with its byte offset (exit 2).",
    )
    p.add_argument("file", type=Path, metavar="FILE", help="a .tlog written by icsrl fly or icsrl demo")
    p.add_argument("--method", default=None, choices=list(METHODS), help="method to re-run (default: the log's)")
    p.add_argument("--policy", type=Path, default=None, metavar="DIR", help="checkpoint folder of a learned method")
    p.add_argument("--seed", type=int, default=None, help="method seed (default: the log's)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the report as JSON")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG", help="draw the replayed flight")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from icsrl_mav.commands._common import check_writable, write_json
    from icsrl_mav.errors import ConfigError
    from icsrl_mav.link.replay import read_header, replay_tlog
    from icsrl_mav.methods import get_method
    from icsrl_mav.scenario import get_scenario

    check_writable(args.json, "--json")
    check_writable(args.plot, "--plot")
    if not args.file.is_file():
        raise ConfigError(f"replay: no such file {args.file}")
    header = read_header(args.file)
    method_name = args.method or (header.method if header else None)
    if method_name is None:
        raise ConfigError(f"replay: {args.file} has no icsrl fly header: give --method")
    seed = args.seed if args.seed is not None else (header.seed if header else 0)
    scenario = header.scenario if header else "static"
    scale = header.scale if header else 1.0
    config = get_scenario(scenario)
    spec = get_method(method_name)
    result = replay_tlog(args.file, lambda: spec.build(config, seed, args.policy), config, scale)
    summary = {"file": str(args.file), "seed": seed, "scenario": scenario, "scale": scale, **result.summary()}
    summary["method"] = method_name
    n = len(result.decisions)
    rate = f"{100 * result.matched / n:.1f}%" if n else "-"
    print(
        f"replay: {result.frames} frames, {n} decisions, {result.matched} matched ({rate}), "
        f"outcome {result.outcome} ({method_name}, seed {seed})"
    )
    if args.json:
        write_json(args.json, summary)
    if args.plot and result.records:
        _plot(args.plot, result, config, method_name)
    if result.error is not None:
        print(f"icsrl replay: error: {result.error} (replayed the {result.frames} frames before it)", file=sys.stderr)
        return 2
    return 0


def _plot(path: Path, result: object, config: object, method: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icsrl_mav.plotting import draw_flight, flight_from_records
    from icsrl_mav.world import OUTCOMES

    outcome = OUTCOMES.index(result.outcome) if result.outcome in OUTCOMES else 0  # type: ignore[attr-defined]
    trajectory, experts, exposed = flight_from_records(result.records, config, outcome)  # type: ignore[attr-defined,arg-type]
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    draw_flight(ax, trajectory, config, experts=experts, exposed=exposed, title=f"replay ({method})")  # type: ignore[arg-type]
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")
