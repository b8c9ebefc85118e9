"""``icsrl train-intent``: record tracker histories from world rollouts and train the intent LSTM."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from icsrl_mav.scenario import SCENARIOS


def register(sub: argparse._SubParsersAction) -> None:
    from icsrl_mav.commands._common import default, nonnegative_int, output_dir, positive_float, positive_int, seed
    from icsrl_mav.intent.config import IntentModelConfig, TrainConfig
    from icsrl_mav.intent.features import IntentLayout

    p = sub.add_parser(
        "train-intent",
        help="train the LSTM intent model on tracker histories (writes a checkpoint)",
        description="Roll out N seeded episodes (straight-line friendly with a random turn perturbation), run every "
        "hostile's measurements through the batched Kalman tracker, cut windows of L tracker states with the true "
        "positions over the next K steps, train the LSTM to correct the filter's constant-velocity forecast, and "
        "write OUT/checkpoint.json + OUT/model.safetensors. Optionally evaluates on held-out seeds (at the PA "
        "defaults H and r) and stores the metrics in the checkpoint.",
    )
    p.add_argument("--episodes", type=positive_int, default=500, help="training episodes (default: %(default)s)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the rollouts and of training (default: %(default)s)")
    p.add_argument(
        "--out", type=output_dir, default=Path("policies/intent"), help="checkpoint directory (its parent must exist)"
    )
    p.add_argument("--scenario", default="static", choices=list(SCENARIOS), help="scenario (default: %(default)s)")
    p.add_argument(
        "--window",
        type=positive_int,
        default=default(IntentLayout, "window_steps"),
        help="history window L in decision steps (default: %(default)s)",
    )
    p.add_argument(
        "--horizon-steps",
        type=positive_int,
        default=default(IntentLayout, "horizon_steps"),
        help="predicted leads K (default: %(default)s)",
    )
    p.add_argument(
        "--hidden-size",
        type=positive_int,
        default=default(IntentModelConfig, "hidden_size"),
        help="LSTM hidden units (default: %(default)s)",
    )
    p.add_argument(
        "--layers",
        type=positive_int,
        default=default(IntentModelConfig, "num_layers"),
        help="LSTM layers (default: %(default)s)",
    )
    p.add_argument(
        "--steps",
        type=positive_int,
        default=default(TrainConfig, "steps"),
        help="gradient steps (default: %(default)s)",
    )
    p.add_argument(
        "--batch-size",
        type=positive_int,
        default=default(TrainConfig, "batch_size"),
        help="batch size (default: %(default)s)",
    )
    p.add_argument(
        "--lr",
        type=positive_float,
        default=default(TrainConfig, "lr"),
        help="Adam learning rate (default: %(default)s)",
    )
    p.add_argument(
        "--stride", type=positive_int, default=1, help="keep every stride-th prediction time (default: %(default)s)"
    )
    p.add_argument(
        "--q", type=positive_float, default=None, help="tracker process noise q in m^2/s^3 (default: tracker's)"
    )
    p.add_argument(
        "--eval-episodes",
        type=nonnegative_int,
        default=0,
        help="also evaluate on this many held-out episodes (default: %(default)s)",
    )
    p.add_argument("--eval-seed", type=seed, default=None, help="seed of the held-out episodes (default: seed + 1000)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    import torch

    from icsrl_mav.intent.dataset import RolloutConfig, collect
    from icsrl_mav.intent.evaluate import prediction_errors, summarise
    from icsrl_mav.intent.features import IntentLayout
    from icsrl_mav.intent.metrics import PA_HORIZON_S, PA_RADIUS_M
    from icsrl_mav.intent.model import IntentModelConfig
    from icsrl_mav.intent.predictor import IntentPredictor
    from icsrl_mav.intent.train import TrainConfig, train
    from icsrl_mav.scenario import get_scenario
    from icsrl_mav.tracking import TrackerConfig

    torch.set_num_threads(args.torch_threads)
    started = time.perf_counter()
    config = get_scenario(args.scenario)
    layout = IntentLayout(window_steps=args.window, horizon_steps=args.horizon_steps, dt_s=config.dt_s)
    tracker = TrackerConfig.for_scenario(config, **({} if args.q is None else {"q_m2_s3": args.q}))
    rollout = RolloutConfig()
    progress = not args.no_progress
    dataset = collect(config, args.episodes, args.seed, layout, tracker, rollout, args.stride, progress=progress)
    print(f"dataset: {len(dataset)} samples from {args.episodes} episodes ({dataset.track.shape[0]} tracks)")
    model_config = IntentModelConfig(
        input_size=layout.n_features,
        hidden_size=args.hidden_size,
        num_layers=args.layers,
        horizon_steps=layout.horizon_steps,
    )
    train_config = TrainConfig(
        steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed, threads=args.torch_threads
    )
    result = train(dataset, model_config, train_config, progress=progress)
    predictor = IntentPredictor(result.model, layout)
    metrics: dict[str, object] = {"training": result.summary(), "train_episodes": args.episodes}
    if args.eval_episodes > 0:
        eval_seed = args.seed + 1000 if args.eval_seed is None else args.eval_seed
        held_out = collect(config, args.eval_episodes, eval_seed, layout, tracker, rollout, progress=progress)
        summary = summarise(prediction_errors(predictor, held_out), held_out, PA_HORIZON_S, PA_RADIUS_M)
        metrics["held_out"] = {"episodes": args.eval_episodes, "seed": eval_seed, **summary}
        print(json.dumps({k: summary[k] for k in ("pa", "ade_m", "fde_m", "kf_cv", "last_position")}, indent=1))
    metrics["wall_s"] = round(time.perf_counter() - started, 1)
    command = "icsrl " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "icsrl train-intent"
    path = predictor.save(
        args.out,
        scenario_digest=config.digest(),
        command=command,
        seed=args.seed,
        metrics=metrics,
        extra={
            "scenario": config.to_dict(),
            "tracker": tracker.to_dict(),
            "rollout": dataclasses.asdict(rollout),
            "torch_version": torch.__version__,
        },
    )
    print(
        f"trained in {result.wall_s:.0f} s (total {metrics['wall_s']} s); loss {result.first_loss:.4f} -> "
        f"{result.final_loss:.4f}; wrote {path}"
    )
    return 0
