"""``icsrl report``: every available method on both scenarios, table + figures + JSON."""

from __future__ import annotations

import argparse

from icsrl_mav.commands._common import default, output_dir, positive_int, seed
from icsrl_mav.methods import METHODS
from icsrl_mav.report.data import ReportConfig
from icsrl_mav.scale import add_ray_argument
from icsrl_mav.scenario import SCENARIOS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="compare every available method on every scenario (table, box plot, trajectory gallery, JSON)",
        description="Run N seeded episodes of every available method on each scenario with the same seeds; "
        "write <out>.md (table beside the paper's numbers), <out>/returns_boxplot.png, "
        "<out>/trajectory_gallery.png and <out>/results.json.",
    )
    d = {f: default(ReportConfig, f) for f in ("episodes", "seed", "out_dir", "scenarios", "jobs")}
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=d["episodes"],
        help="episodes per method and scenario (default: %(default)s)",
    )
    p.add_argument(
        "--seed",
        type=seed,
        default=d["seed"],
        help="seed of the episode layouts and the methods (default: %(default)s)",
    )
    p.add_argument(
        "--out",
        type=output_dir,
        default=d["out_dir"],
        help="output folder, its parent must exist (default: %(default)s)",
    )
    p.add_argument("--methods", nargs="+", choices=list(METHODS), default=None, help="methods (default: all available)")
    p.add_argument(
        "--scenarios", nargs="+", choices=list(SCENARIOS), default=list(d["scenarios"]), help="scenarios (default: all)"
    )
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=d["jobs"],
        help="worker processes, one (scenario, method) cell each (default: 1)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    add_ray_argument(p, "every cell's batches (instead of --jobs)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from icsrl_mav.report import build_report

    config = ReportConfig(
        episodes=args.episodes,
        seed=args.seed,
        out_dir=args.out,
        methods=tuple(args.methods) if args.methods else None,
        scenarios=tuple(args.scenarios),
        progress=not args.no_progress,
        jobs=args.jobs,
        ray=args.ray,
    )
    if args.torch_threads != 1:  # the global flag before the command changes the decision times
        command = config.reproduce().replace("icsrl report", f"icsrl --torch-threads {args.torch_threads} report", 1)
        config = dataclasses.replace(config, command=command)
    report = build_report(config)
    for path in report.files:
        print(f"wrote {path}")
    return 0
