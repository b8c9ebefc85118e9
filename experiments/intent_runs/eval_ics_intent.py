"""icsrl evaluate --method ics with another intent model (shipped experts): the same run_episodes,
summary and JSON as `icsrl evaluate`, with intent_stage_factory=load_intent_stage_factory(config, DIR).

Usage, from the repository root: ``python experiments/intent_runs/eval_ics_intent.py --scenario static
--episodes 1000 --seed 0 --intent-model DIR --json OUT.json``."""

import argparse
import json
import time
from pathlib import Path

import torch

from icsrl_mav.agents.ensemble import load_ensemble, load_intent_stage_factory
from icsrl_mav.commands.evaluate import format_table
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.methods import REPO_ROOT
from icsrl_mav.scenario import get_scenario

ap = argparse.ArgumentParser()
ap.add_argument("--scenario", required=True)
ap.add_argument("--episodes", type=int, default=1000)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--intent-model", type=Path, required=True)
ap.add_argument("--json", type=Path, required=True)
args = ap.parse_args()
torch.set_num_threads(1)
config = get_scenario(args.scenario)
factory = load_intent_stage_factory(config, args.intent_model)


def build(config, seed):
    return load_ensemble(REPO_ROOT / "policies" / "ics", config, intent_stage_factory=factory)


t0 = time.perf_counter()
result = run_episodes(build, config, args.episodes, args.seed, progress=False)
summary = {"method": "ics", "scenario": args.scenario, "seed": args.seed, **result.summary()}
summary["scenario_digest"] = config.digest()
summary["intent_model"] = str(args.intent_model)
summary["wall_s"] = round(time.perf_counter() - t0, 1)
summary["command"] = (
    f"python experiments/intent_runs/eval_ics_intent.py --scenario {args.scenario} --episodes {args.episodes} "
    f"--seed {args.seed} --intent-model {args.intent_model}"
)
print(format_table(summary))
args.json.parent.mkdir(parents=True, exist_ok=True)
args.json.write_text(json.dumps(summary, indent=2) + "\n")
print(f"wrote {args.json}")
