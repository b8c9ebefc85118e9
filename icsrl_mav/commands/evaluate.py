"""``icsrl evaluate``: seeded Monte Carlo evaluation of one method on one scenario."""

from __future__ import annotations

import argparse
from pathlib import Path

from icsrl_mav.commands._common import add_method_arguments, default
from icsrl_mav.evaluate import EvaluationConfig
from icsrl_mav.methods import METHODS
from icsrl_mav.scale import add_ray_argument
from icsrl_mav.scenario import SCENARIOS


def register(sub: argparse._SubParsersAction) -> None:
    methods = "; ".join(f"{name}: {spec.description}" for name, spec in METHODS.items())
    d = {name: default(EvaluationConfig, name) for name in ("method", "scenario", "episodes", "seed")}
    p = sub.add_parser(
        "evaluate",
        help="Monte Carlo evaluation of a method (table + JSON)",
        description="Run N seeded episodes of a method on a scenario; print the metric table and optionally "
        "write JSON. Methods: " + methods + ".",
    )
    add_method_arguments(p, d["method"])
    p.add_argument("--scenario", default=d["scenario"], choices=list(SCENARIOS), help="scenario (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=d["episodes"], help="number of episodes (default: %(default)s)")
    p.add_argument(
        "--seed",
        type=int,
        default=d["seed"],
        help="seed of the episode layouts and of the method (default: %(default)s)",
    )
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the metrics as JSON to PATH")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument(
        "--via-mavlink",
        action="store_true",
        help="fly every episode through MAVLink on a lockstep sim_vehicle (one world per batch: the worlds of "
        "the in-process run with batch size 1); see docs/fly.md",
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="with --via-mavlink: also run the same worlds in-process and report per-episode outcome agreement",
    )
    add_ray_argument(p, "the evaluation batches (100 episodes each)")
    p.set_defaults(func=run)


def format_table(summary: dict) -> str:
    lo, hi = summary["success_rate_ci95"]

    def num(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    rows = [
        ("method", summary["method"]),
        ("scenario", summary["scenario"]),
        ("episodes / seed", f"{summary['episodes']} / {summary['seed']}"),
        ("success rate", f"{100 * summary['success_rate']:.1f}%  (95% CI {100 * lo:.1f}-{100 * hi:.1f}%)"),
        ("AEC (exposures/episode)", num(summary["aec"], ".2f")),
        ("exposure time (s)", num(summary["exposure_time_s_mean"], ".1f")),
        ("time to target (s)", num(summary["time_to_target_s_mean"], ".1f")),
        ("path length (m)", num(summary["path_length_m_mean"], ".0f")),
        ("return (mean)", num(summary["return_mean"], ".1f")),
        ("decision time (ms/step)", num(summary["decision_time_ms_per_step"], ".3f")),
        ("failures", ", ".join(f"{k} {v}" for k, v in summary["failures"].items()) or "none"),
    ]
    if "expert_usage_by_name" in summary:  # ensembles: share of decisions won by each expert (nav, main, eva)
        usage = summary["expert_usage_by_name"]
        rows.insert(-1, ("expert usage", " / ".join(f"{name} {100 * v:.1f}%" for name, v in usage.items())))
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    from icsrl_mav.commands._common import check_writable, write_json
    from icsrl_mav.errors import ConfigError
    from icsrl_mav.evaluate import run_episodes
    from icsrl_mav.methods import get_method
    from icsrl_mav.scenario import get_scenario

    ev = EvaluationConfig(method=args.method, scenario=args.scenario, episodes=args.episodes, seed=args.seed)
    check_writable(args.json, "--json")
    if args.compare and not args.via_mavlink:
        raise ConfigError("--compare compares a --via-mavlink run with the in-process one: give --via-mavlink too")
    if args.ray is not None and args.via_mavlink:
        raise ConfigError("--ray and --via-mavlink cannot be combined: a MAVLink run flies on this machine")
    build = get_method(ev.method).builder(args.policy)
    config = get_scenario(ev.scenario)
    if args.ray is not None:
        from icsrl_mav.scale import RayConfig, evaluate_on_ray

        cluster, progress = RayConfig(args.ray), not args.no_progress
        result = evaluate_on_ray(cluster, ev.method, args.policy, config, ev.episodes, ev.seed, progress=progress)
    elif args.via_mavlink:
        from icsrl_mav.commands._via_mavlink import run_episodes_via_mavlink

        result, _ = run_episodes_via_mavlink(build, config, ev.episodes, ev.seed, progress=not args.no_progress)
    else:
        result = run_episodes(build, config, ev.episodes, ev.seed, progress=not args.no_progress)
    summary = {"method": ev.method, "scenario": ev.scenario, "seed": ev.seed, **result.summary()}
    if args.via_mavlink:
        summary["via_mavlink"] = True
        if args.compare:
            reference = run_episodes(build, config, ev.episodes, ev.seed, batch=1, progress=not args.no_progress)
            same = result.stats.outcome == reference.stats.outcome
            summary["in_process_success_rate"] = float((reference.stats.outcome == 1).mean())
            summary["outcome_agreement"] = float(same.mean())
            summary["outcome_differs"] = [int(i) for i in (~same).nonzero()[0]]
    summary["scenario_digest"] = config.digest()
    if args.policy is not None:
        summary["policy"] = str(args.policy)
    print(format_table(summary))
    if "outcome_agreement" in summary:
        print(f"same outcome as in-process on {100 * summary['outcome_agreement']:.1f}% of episodes")
    if args.json:
        write_json(args.json, summary)
    return 0
