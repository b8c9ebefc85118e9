"""``icsrl plot-episode``: a picture of one seeded episode under one method."""

from __future__ import annotations

import argparse
from pathlib import Path

from icsrl_mav.commands._common import (
    add_method_arguments,
    default,
    nonnegative_int,
    output_file,
    positive_int,
    seed,
)
from icsrl_mav.evaluate import EvaluationConfig
from icsrl_mav.scenario import SCENARIOS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot-episode",
        help="draw one seeded episode (area, target zone, patrols, detection/attack circles, track)",
        description="Run one episode of a method (episode number --episode of `icsrl evaluate --seed S "
        "--episodes N`, exactly as that evaluation runs it) and save a PNG: the area, the target zone, "
        "hostile patrol loops and tracks, their detection and attack circles at their final positions, "
        "and the friendly track.",
    )
    d = {name: default(EvaluationConfig, name) for name in ("method", "scenario", "episodes", "seed")}
    add_method_arguments(p, d["method"])
    p.add_argument("--scenario", default=d["scenario"], choices=list(SCENARIOS), help="scenario (default: %(default)s)")
    p.add_argument("--seed", type=seed, default=d["seed"], help="evaluation seed (default: %(default)s)")
    p.add_argument(
        "--episode", type=nonnegative_int, default=0, help="episode index within the evaluation (default: 0)"
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=d["episodes"],
        help="episode count of the evaluation the episode belongs to (default: %(default)s, as `icsrl evaluate`)",
    )
    p.add_argument(
        "--out",
        type=output_file,
        default=Path("episode.png"),
        help="output PNG, in an existing folder (default: episode.png)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icsrl_mav.errors import ConfigError
    from icsrl_mav.evaluate import EVAL_BATCH, run_episodes
    from icsrl_mav.methods import get_method
    from icsrl_mav.plotting import draw_trajectory
    from icsrl_mav.scenario import get_scenario
    from icsrl_mav.world import OUTCOMES

    ev = EvaluationConfig(method=args.method, scenario=args.scenario, episodes=args.episodes, seed=args.seed)
    if not 0 <= args.episode < ev.episodes:
        raise ConfigError(f"--episode must lie in [0, --episodes={ev.episodes}), got {args.episode}")
    config = get_scenario(ev.scenario)
    within = args.episode % EVAL_BATCH
    result = run_episodes(
        get_method(ev.method).builder(args.policy),
        config,
        args.episodes,
        args.seed,
        record=within + 1,
        batches={args.episode // EVAL_BATCH},
    )
    traj = result.trajectories[within]
    fig, ax = plt.subplots(figsize=(6.4, 7.6))  # the legend goes under the map
    draw_trajectory(
        ax, traj, config, title=f"{args.method}, {args.scenario}, seed {args.seed} ep {args.episode}", legend=True
    )
    fig.text(
        0.01,
        0.01,
        f"icsrl plot-episode --method {args.method} --scenario {args.scenario} --seed {args.seed} "
        f"--episode {args.episode} --episodes {args.episodes}" + (f" --policy {args.policy}" if args.policy else ""),
        fontsize=7,
        color="0.4",
    )
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out} (outcome: {OUTCOMES[traj.outcome]})")
    return 0
