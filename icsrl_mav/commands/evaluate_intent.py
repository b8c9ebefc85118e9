"""``icsrl evaluate-intent``: PA/ADE/FDE of a trained intent model vs the filter's own forecasts."""

from __future__ import annotations

import argparse
from pathlib import Path

from icsrl_mav.commands._common import output_file, positive_float, positive_int, seed
from icsrl_mav.intent.metrics import PA_HORIZON_S, PA_RADIUS_M
from icsrl_mav.scenario import SCENARIOS

COVERAGE = ("full", "sensor")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate-intent",
        help="score an intent checkpoint against Kalman CV extrapolation and last position",
        description="Roll out N seeded episodes (use seeds not used for training), run every hostile through the "
        "batched Kalman tracker and score, at every prediction time with a full window and horizon: the LSTM, the "
        "filter's constant-velocity extrapolation (kf_cv) and the last tracked position (last_position). PA is the "
        "share of predictions within RADIUS metres of the true position at HORIZON seconds; ADE averages the error "
        "over leads dt..HORIZON, FDE is the error at HORIZON. --coverage full measures every hostile every step (as "
        "the shipped model was trained); sensor measures only those inside the friendly's sensor range, so tracks "
        "coast out of range and windows restart after a track ends (e.g. --scenario contested). JSON keys: pa, ade_m, "
        "fde_m (LSTM), the same under kf_cv and last_position, horizon_s, radius_m, samples, coverage, plus "
        "next_step, by_horizon_s, by_segment and by_mode tables.",
    )
    p.add_argument(
        "--policy",
        "--checkpoint",
        dest="policy",
        type=Path,
        default=Path("policies/intent"),
        metavar="DIR",
        help="the intent model's checkpoint folder",
    )
    p.add_argument("--episodes", type=positive_int, default=100, help="evaluation episodes (default: %(default)s)")
    p.add_argument("--seed", type=seed, default=1000, help="seed of the evaluation episodes (default: %(default)s)")
    p.add_argument("--scenario", default="static", choices=list(SCENARIOS), help="scenario (default: %(default)s)")
    p.add_argument(
        "--coverage", default=COVERAGE[0], choices=COVERAGE, help="which hostiles are measured (default: %(default)s)"
    )
    p.add_argument(
        "--horizon",
        type=positive_float,
        default=PA_HORIZON_S,
        metavar="SECONDS",
        help="PA/FDE horizon H (default: %(default)s)",
    )
    p.add_argument(
        "--radius",
        type=positive_float,
        default=PA_RADIUS_M,
        metavar="METRES",
        help="PA radius r (default: %(default)s)",
    )
    p.add_argument("--q", type=positive_float, default=None, help="tracker q in m^2/s^3 (default: the checkpoint's)")
    p.add_argument("--json", type=output_file, default=None, metavar="PATH", help="write the result as JSON to PATH")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def format_table(result: dict) -> str:
    lines = [
        f"samples {result['samples']} from {result['episodes']} episodes (seed {result['seed']}, "
        f"{result['scenario']}, {result['coverage']} coverage), "
        f"H = {result['horizon_s']:g} s, r = {result['radius_m']:g} m",
        f"{'predictor':<15}{'PA':>8}{'ADE (m)':>10}{'FDE (m)':>10}",
    ]
    for name, scores in (("lstm", result), ("kf_cv", result["kf_cv"]), ("last_position", result["last_position"])):
        lines.append(f"{name:<15}{100 * scores['pa']:>7.1f}%{scores['ade_m']:>10.2f}{scores['fde_m']:>10.2f}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from icsrl_mav.checkpoint import read_meta
    from icsrl_mav.commands._common import write_json
    from icsrl_mav.errors import ConfigError
    from icsrl_mav.intent.dataset import RolloutConfig, collect
    from icsrl_mav.intent.evaluate import prediction_errors, summarise
    from icsrl_mav.intent.predictor import IntentPredictor
    from icsrl_mav.scenario import get_scenario
    from icsrl_mav.tracking import TrackerConfig

    torch.set_num_threads(args.torch_threads)
    predictor = IntentPredictor.load(args.policy)
    predictor.layout.horizon_index(args.horizon)  # fail early on a horizon the model does not predict
    meta = read_meta(args.policy)
    config = get_scenario(args.scenario)
    # The tracker the model was trained with, measuring with this scenario's sensor noise.
    fields = {f.name for f in dataclasses.fields(TrackerConfig)} - {"pos_noise_m", "vel_noise_m_s"}
    stored = {k: v for k, v in dict(meta.extra.get("tracker", {})).items() if k in fields}
    if args.q is not None:
        stored["q_m2_s3"] = args.q
    tracker = TrackerConfig.for_scenario(config, **stored)
    rollout_fields = {f.name for f in dataclasses.fields(RolloutConfig)}
    stored_rollout = {k: v for k, v in dict(meta.extra.get("rollout", {})).items() if k in rollout_fields}
    rollout = RolloutConfig(**(stored_rollout | {"full_coverage": args.coverage == "full"}))
    dataset = collect(
        config, args.episodes, args.seed, predictor.layout, tracker, rollout, progress=not args.no_progress
    )
    if len(dataset) == 0:
        raise ConfigError(f"no prediction samples in {args.episodes} episode(s): no track lived a whole window")
    result = summarise(prediction_errors(predictor, dataset), dataset, args.horizon, args.radius)
    result |= {
        "episodes": args.episodes,
        "seed": args.seed,
        "scenario": args.scenario,
        "coverage": args.coverage,
        "scenario_digest": config.digest(),
        "checkpoint": str(args.policy),
        "checkpoint_scenario_digest": meta.scenario_digest,
        "training_seed": meta.seed,
        "tracker_q_m2_s3": tracker.q_m2_s3,
    }
    if meta.scenario_digest != config.digest():
        print(
            f"note: checkpoint was trained on scenario digest {meta.scenario_digest}, evaluating on {config.digest()}"
        )
    print(format_table(result))
    if args.json:
        write_json(args.json, result)
    return 0
