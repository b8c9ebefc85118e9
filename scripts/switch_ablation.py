"""The switch ablation of docs/training.md: one ensemble policy flown under every combination rule.

Each rule (``max_advantage``, ``max_q``, ``mean_q``, each expert alone) flies the same seeded
episodes (``run_episodes``, as ``icsrl evaluate`` does) with the same networks; the script prints
one markdown row per rule: SR with its Wilson 95% interval, AEC, failures, decisions won.

Usage: ``python scripts/switch_ablation.py --scenario static [--policy policies/ics] [--episodes
200] [--seed 0]``.
"""

from __future__ import annotations

import argparse

import torch

from icsrl_mav.agents.ensemble import SWITCH_RULES, load_ensemble
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.scenario import SCENARIOS, get_scenario


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="static", choices=list(SCENARIOS))
    p.add_argument("--policy", default="policies/ics", help="ensemble policy folder (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    config = get_scenario(args.scenario)
    names = list(load_ensemble(args.policy, config).names)
    print(f"{args.policy} on {args.scenario}, {args.episodes} episodes, seed {args.seed}\n")
    print("| rule | SR (95% CI) | AEC | failures | decisions won " + " / ".join(names) + " |")
    print("| --- | --- | --- | --- | --- |")
    for rule in [*SWITCH_RULES, *names]:
        s = run_episodes(
            lambda c, _s, rule=rule: load_ensemble(args.policy, c, rule=rule), config, args.episodes, args.seed
        ).summary()
        lo, hi = s["success_rate_ci95"]
        failures = ", ".join(f"{k} {v}" for k, v in s["failures"].items() if v) or "-"
        usage = [*s["expert_usage"], *[0.0] * len(names)][: len(names)]
        won = " / ".join(f"{100 * u:.0f}%" for u in usage) if rule in SWITCH_RULES else "-"
        sr = f"{100 * s['success_rate']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f})"
        print(f"| `{rule}` | {sr} | {s['aec']:.2f} | {failures} | {won} |")


if __name__ == "__main__":
    main()
