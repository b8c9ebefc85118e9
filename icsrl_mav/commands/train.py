"""``icsrl train``: train a learned method (``ddqn``, ``ca``, ``ics``) and write its policy folder.

OUT receives the policy (``ddqn``: one Q-network checkpoint; ``ca``/``ics``: ``ensemble.json`` and
one checkpoint per expert), ``train_log.jsonl`` and ``train_log.csv`` (one row per evaluation
interval: episodes, epsilon, training return and SR over the last 100 episodes, share of
positive-reward steps, loss, expert usage, greedy evaluation SR/AEC), the same scalars as
TensorBoard event files in ``tensorboard/`` (when the ``tensorboard`` package is installed:
``tensorboard --logdir OUT/tensorboard``) and ``training_record.json`` (command, seed, preset and
overrides, wall time, final metrics, which monitoring evaluation's networks were kept, scenario
digest).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from icsrl_mav.scenario import SCENARIOS

LEARNED = ("ddqn", "ca", "ics")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train ddqn, ca or ics (writes a policy folder, logs and a training record)",
        description="Train a learned method on one scenario: ddqn (one Dueling Double DQN on the total reward), "
        "ca (the nav/main/eva experts without intent) or ics (the same, main reading S_aug from the intent "
        "model). Hyper-parameters: a DQNConfig preset, fields overridden with --set FIELD=VALUE.",
    )
    p.add_argument("--method", required=True, choices=LEARNED, help="learned method")
    p.add_argument("--scenario", default="static", choices=list(SCENARIOS), help="scenario (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default: %(default)s)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="policy folder to write")
    p.add_argument("--preset", default="fast", help="DQNConfig preset: fast, paper, ci (default: %(default)s)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a DQNConfig field (repeatable), e.g. --set total_env_steps=1000000",
    )
    p.add_argument(
        "--scheme",
        default=None,
        choices=("winner", "shared"),
        help="ensemble training scheme (ca, ics; default: the documented default)",
    )
    p.add_argument(
        "--tensorboard",
        type=Path,
        default=None,
        metavar="DIR",
        help="TensorBoard log folder (default: OUT/tensorboard when the tensorboard package is installed)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["lr=1e-4", "hidden_sizes=128,128"]`` -> typed DQNConfig field values."""
    from icsrl_mav.agents.config import DQNConfig
    from icsrl_mav.errors import ConfigError

    defaults = {f.name: getattr(DQNConfig(), f.name) for f in dataclasses.fields(DQNConfig)}
    out: dict[str, Any] = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or name not in defaults:
            raise ConfigError(f"--set {pair!r}: need FIELD=VALUE with FIELD one of {sorted(defaults)}")
        kind = type(defaults[name])
        if kind is tuple:
            out[name] = tuple(int(v) for v in text.split(",") if v)
        elif kind is bool:
            out[name] = text.lower() in ("1", "true", "yes")
        else:
            out[name] = kind(float(text)) if kind is int else kind(text)
    return out


def run(args: argparse.Namespace) -> int:
    from icsrl_mav.agents.config import get_preset
    from icsrl_mav.scenario import get_scenario

    overrides = parse_overrides(args.set)
    config = get_preset(args.preset).replace(seed=args.seed, **overrides)
    scenario = get_scenario(args.scenario)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["icsrl", *sys.argv[1:]]) if sys.argv[0].endswith("icsrl") else shlex.join(sys.argv)
    from icsrl_mav.agents.trainlog import TENSORBOARD_HINT, tensorboard_available

    logs = {"log_path": out / "train_log.jsonl", "csv_path": out / "train_log.csv"}
    if tensorboard_available():
        logs["tensorboard_dir"] = args.tensorboard or out / "tensorboard"
    elif args.tensorboard is not None:
        from icsrl_mav.errors import ConfigError

        raise ConfigError(f"--tensorboard {args.tensorboard}: {TENSORBOARD_HINT}")
    progress = not args.no_progress

    if args.method == "ddqn":
        from icsrl_mav.agents.dqn import train_dqn
        from icsrl_mav.world import RewardWeights

        trained = train_dqn(
            config,
            scenario,
            RewardWeights(),
            checkpoint_dir=out,
            command=command,
            extra={"method": "ddqn"},
            progress=progress,
            **logs,
        )
        history = [{k: v for k, v in h.items() if k != "eval"} for h in trained.record.history]
        metrics = trained.record.metrics()
        scheme = None
    else:
        from icsrl_mav.agents.ensemble_train import DEFAULT_SCHEME, train_ensemble

        scheme = args.scheme or DEFAULT_SCHEME
        result = train_ensemble(
            config,
            scenario,
            intent=args.method == "ics",
            scheme=scheme,
            method=args.method,
            checkpoint_dir=out,
            command=command,
            progress=progress,
            **logs,
        )
        metrics, history = result.metrics, result.history
    record = {
        "method": args.method,
        "command": command,
        "seed": args.seed,
        "scenario": scenario.name,
        "scenario_digest": scenario.digest(),
        "preset": args.preset,
        "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()},
        "scheme": scheme,
        "torch_threads": config.torch_threads,
        "wall_s": metrics["wall_s"],
        "metrics": metrics,
        "selected": metrics.get("selected"),
        "final": history[-1] if history else {},
    }
    (out / "training_record.json").write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps({k: record[k] for k in ("method", "scenario", "seed", "wall_s")} | {"final": record["final"]}))
    print(f"wrote {out}")
    return 0
