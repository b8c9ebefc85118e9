"""``icsrl plot-episode``: a picture of one seeded episode under one method."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from icsrl_mav.methods import METHODS
from icsrl_mav.scenario import SCENARIOS

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from icsrl_mav.evaluate import Trajectory
    from icsrl_mav.scenario import ScenarioConfig


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot-episode",
        help="draw one seeded episode (area, target zone, patrols, detection/attack circles, track)",
        description="Run one episode of a method (the same episode `icsrl evaluate --seed S` runs as its "
        "episode number --episode) and save a PNG: the area, the target zone, hostile patrol loops and tracks, "
        "their detection and attack circles at the moment of closest approach, and the friendly track.",
    )
    p.add_argument("--method", default="straight", choices=sorted(METHODS), help="decision method (default: straight)")
    p.add_argument("--scenario", default="static", choices=sorted(SCENARIOS), help="scenario (default: static)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default: 0)")
    p.add_argument("--episode", type=int, default=0, help="episode index within the seed (default: 0)")
    p.add_argument("--out", type=Path, default=Path("episode.png"), help="output PNG (default: episode.png)")
    p.set_defaults(func=run)


def draw_episode(ax: Axes, traj: Trajectory, config: ScenarioConfig, title: str = "") -> None:
    """Draw one recorded episode on ``ax`` (x = east km, y = north km)."""
    import numpy as np
    from matplotlib.patches import Circle, Rectangle

    from icsrl_mav.world import OUTCOMES

    km = 1e-3
    ax.add_patch(Rectangle((0, 0), config.area_m * km, config.area_m * km, fill=False, lw=1.0, color="0.3"))
    for target in np.unique(traj.target, axis=0)[:-1] if len(np.unique(traj.target, axis=0)) > 1 else []:
        ax.plot(target[1] * km, target[0] * km, "x", color="tab:green", alpha=0.5)
    final_target = traj.target[-1]
    ax.add_patch(
        Circle(
            (final_target[1] * km, final_target[0] * km), config.success_radius_m * km, color="tab:green", alpha=0.25
        )
    )
    gap = np.linalg.norm(traj.hostiles - traj.friendly[:, None, :], axis=-1)  # (T, K)
    for k in range(traj.hostiles.shape[1]):
        loop = np.vstack([traj.waypoints[k], traj.waypoints[k][:1]])
        ax.plot(loop[:, 1] * km, loop[:, 0] * km, ":", color="tab:blue", lw=0.8, alpha=0.6)
        ax.plot(traj.hostiles[:, k, 1] * km, traj.hostiles[:, k, 0] * km, color="tab:blue", lw=0.8)
        t_close = int(np.argmin(gap[:, k]))
        centre = traj.hostiles[t_close, k, ::-1] * km
        ax.add_patch(Circle(centre, config.detect_radius_m * km, color="tab:blue", alpha=0.08))
        ax.add_patch(Circle(centre, config.attack_radius_m * km, color="tab:red", alpha=0.10))
        ax.plot(*centre, "v", color="tab:blue", ms=4)
    ax.plot(traj.friendly[:, 1] * km, traj.friendly[:, 0] * km, color="tab:red", lw=1.6)
    ax.plot(traj.friendly[0, 1] * km, traj.friendly[0, 0] * km, "o", color="tab:red", ms=5)
    ax.plot(traj.friendly[-1, 1] * km, traj.friendly[-1, 0] * km, "*", color="tab:red", ms=9)
    ax.set_xlim(0, config.area_m * km)
    ax.set_ylim(0, config.area_m * km)
    ax.set_aspect("equal")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.set_title(f"{title}{' - ' if title else ''}{OUTCOMES[traj.outcome]}, {len(traj.friendly) - 1} s", fontsize=9)


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icsrl_mav.errors import ConfigError
    from icsrl_mav.evaluate import run_episodes
    from icsrl_mav.methods import make_policy
    from icsrl_mav.scenario import get_scenario
    from icsrl_mav.world import OUTCOMES

    if args.episode < 0:
        raise ConfigError(f"--episode must be >= 0, got {args.episode}")
    config = get_scenario(args.scenario)
    result = run_episodes(
        lambda cfg, seed: make_policy(args.method, cfg, seed=seed),
        config,
        args.episode + 1,
        args.seed,
        record=args.episode + 1,
    )
    traj = result.trajectories[args.episode]
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_episode(ax, traj, config, f"{args.method}, {args.scenario}, seed {args.seed} ep {args.episode}")
    fig.text(
        0.01,
        0.01,
        f"icsrl plot-episode --method {args.method} --scenario {args.scenario} --seed {args.seed} "
        f"--episode {args.episode}",
        fontsize=7,
        color="0.4",
    )
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out} (outcome: {OUTCOMES[traj.outcome]})")
    return 0
