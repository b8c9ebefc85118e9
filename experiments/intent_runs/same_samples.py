"""Every intent model on the same samples: those of the shipped model's window (L = 24), each model
fed the last L of its own steps of those windows. Otherwise as `icsrl evaluate-intent` (tracker and
rollout from the shipped checkpoint, seed 2000, 200 episodes, H = 5 s, r = 25 m).

Usage, from the repository root, after training the models into /tmp/intent_{h32_l24,h32_l12,h16_l12}:
``python experiments/intent_runs/same_samples.py static full OUT.json`` (or ``contested sensor``)."""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from icsrl_mav.checkpoint import read_meta
from icsrl_mav.intent.dataset import RolloutConfig, collect
from icsrl_mav.intent.evaluate import PREDICTORS, summarise
from icsrl_mav.intent.features import cv_positions
from icsrl_mav.intent.metrics import displacement_errors
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.scenario import get_scenario
from icsrl_mav.tracking import TrackerConfig

torch.set_num_threads(1)
scenario, coverage, out_path = sys.argv[1], sys.argv[2], sys.argv[3]
models = {"shipped": "policies/intent", **{m: f"/tmp/intent_{m}" for m in ("h32_l24", "h32_l12", "h16_l12")}}
ref = IntentPredictor.load(models["shipped"])
meta = read_meta(models["shipped"])
config = get_scenario(scenario)
fields = {f.name for f in dataclasses.fields(TrackerConfig)} - {"pos_noise_m", "vel_noise_m_s"}
tracker = TrackerConfig.for_scenario(
    config, **{k: v for k, v in dict(meta.extra.get("tracker", {})).items() if k in fields}
)
rollout_fields = {f.name for f in dataclasses.fields(RolloutConfig)}
stored = {k: v for k, v in dict(meta.extra.get("rollout", {})).items() if k in rollout_fields}
rollout = RolloutConfig(**(stored | {"full_coverage": coverage == "full"}))
dataset = collect(config, 200, 2000, ref.layout, tracker, rollout, progress=False)
result = {"scenario": scenario, "coverage": coverage, "episodes": 200, "seed": 2000, "samples": len(dataset)}
lead = dataset.layout.lead_s
for name, path in models.items():
    p = IntentPredictor.load(path)
    L = p.layout.window_steps
    errs = {k: [] for k in PREDICTORS}
    for start in range(0, len(dataset), 8192):
        rows = np.arange(start, min(start + 8192, len(dataset)))
        track, own, future = dataset.windows(rows)
        last = track[:, -1]
        errs["lstm"].append(displacement_errors(p.predict(track[:, -L:], own[:, -L:]).positions_m, future))
        errs["kf_cv"].append(displacement_errors(cv_positions(last, lead), future))
        errs["last_position"].append(displacement_errors(np.repeat(last[:, None, :2], lead.size, 1), future))
    errs = {k: np.concatenate(v) for k, v in errs.items()}
    s = summarise(errs, dataset)
    hidden = p.model.lstm.hidden_size
    result[name] = {"checkpoint": path, "window": L, "hidden": hidden}
    result[name] |= {"pa": s["pa"], "ade_m": s["ade_m"], "fde_m": s["fde_m"], "kf_cv": s["kf_cv"]}
    kf = s["kf_cv"]
    print(
        f"{name} H{hidden} L{L}: PA {100 * s['pa']:.1f}% ADE {s['ade_m']:.2f} FDE {s['fde_m']:.2f} | "
        f"kf_cv PA {100 * kf['pa']:.1f}% ADE {kf['ade_m']:.2f} FDE {kf['fde_m']:.2f}"
    )
Path(out_path).write_text(json.dumps(result, indent=2) + "\n")
print("samples", len(dataset), "wrote", out_path)
