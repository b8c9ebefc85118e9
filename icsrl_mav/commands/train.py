"""``icsrl train``: train a learned method (``ddqn``, ``ca``, ``ics``) and write its policy folder.

OUT receives the policy (``ddqn``: one Q-network checkpoint; ``ca``/``ics``: ``ensemble.json`` and
one checkpoint per expert), ``train_log.jsonl`` and ``train_log.csv`` (one row per evaluation
interval: episodes, epsilon, training return and SR over the last 100 episodes, share of
positive-reward steps, loss, expert usage, greedy evaluation SR/AEC), the same scalars as
TensorBoard event files in ``tensorboard/`` (when the ``tensorboard`` package is installed:
``tensorboard --logdir OUT/tensorboard``) and ``training_record.json`` (command, seed, preset and
overrides, wall time, final metrics, which monitoring evaluation's networks were kept, scenario
digest).

``--seeds S1,S2,...`` trains one run per seed, each into ``OUT/seed_<S>``; with ``--ray`` the runs
are Ray tasks whose files come back as bytes into those same folders (``icsrl_mav.scale``,
docs/scale.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from icsrl_mav.commands._common import output_dir, seed
from icsrl_mav.scale import add_ray_argument
from icsrl_mav.scenario import MIXES, SCENARIOS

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
    p.add_argument(
        "--scenario",
        default="static",
        choices=[*SCENARIOS, *MIXES],
        help="scenario (default: %(default)s); 'all' trains one policy across static, dynamic and contested: the "
        "worlds split evenly among them, observed with one shared range scale, monitored on each",
    )
    p.add_argument("--seed", type=seed, default=0, help="training seed (default: %(default)s)")
    p.add_argument(
        "--seeds",
        type=parse_seeds,
        default=None,
        metavar="S1,S2,...",
        help="a sweep: one run per seed, each into OUT/seed_<S> (instead of --seed; with --ray, in parallel)",
    )
    p.add_argument(
        "--out",
        type=output_dir,
        required=True,
        metavar="DIR",
        help="policy folder to write (its parent folder must exist)",
    )
    p.add_argument("--preset", default="fast", help="DQNConfig preset: fast, paper, ci (default: %(default)s)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a DQNConfig field (repeatable), e.g. --set total_env_steps=1000000",
    )
    p.add_argument(
        "--expert-weights",
        action="append",
        default=[],
        metavar="EXPERT.FIELD=VALUE",
        help="ca, ics: change one reward weight of one expert (repeatable), e.g. --expert-weights eva.c_dest=300; "
        "fields lambda_dis, c_dest, c_enemy, c_out, c_fail, c_time (a per-step reward, ours; 0 by default), "
        "c_event (a reward on the step an exposure event starts, ours; 0 by default) "
        "(docs/training.md); a run with --init must name the "
        "weights its source was trained on",
    )
    p.add_argument(
        "--scheme",
        default=None,
        choices=("winner", "shared"),
        help="ensemble training scheme (ca, ics; default: winner for ics, shared for ca, the better of the two "
        "for each in docs/training.md)",
    )
    p.add_argument(
        "--tensorboard",
        type=output_dir,
        default=None,
        metavar="DIR",
        help="TensorBoard log folder (default: OUT/tensorboard when the tensorboard package is installed)",
    )
    p.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="DIR",
        help="start from the networks of this policy folder (same method, layouts and sizes; a polishing run, "
        "e.g. --set epsilon_start=0.05 --set lr_end_fraction=0.1)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_ray_argument(p, "the training runs (one per seed)")
    p.set_defaults(func=run)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``: distinct seeds >= 0."""
    try:
        seeds = tuple(seed(v) for v in text.split(",") if v.strip())
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"{text!r}: need distinct seeds >= 0, e.g. 0,1,2") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: need distinct seeds >= 0, e.g. 0,1,2")
    return seeds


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
        try:
            if kind is tuple:
                out[name] = tuple(int(v) for v in text.split(",") if v)
            elif kind is bool:
                out[name] = text.lower() in ("1", "true", "yes")
            else:
                out[name] = kind(float(text)) if kind is int else kind(text)
        except (ValueError, OverflowError):
            raise ConfigError(f"--set {pair!r}: {text!r} is not a {kind.__name__} (the type of {name})") from None
    return out


@dataclass(frozen=True)
class TrainRun:
    """One training run of ``icsrl train`` (plain values: a Ray task can take it)."""

    method: str
    scenario: str
    seed: int
    preset: str = "fast"
    overrides: dict[str, Any] = field(default_factory=dict)
    scheme: str | None = None
    command: str = ""
    init_from: str | None = None
    expert_weights: dict[str, dict[str, float]] = field(default_factory=dict)
    """Reward weights changed per expert (``--expert-weights``), ``{expert: {field: value}}``."""


def run(args: argparse.Namespace) -> int:
    from icsrl_mav.agents.config import get_preset
    from icsrl_mav.errors import ConfigError

    overrides = parse_overrides(args.set)
    expert_weights = _expert_weights(args.expert_weights, args.method)
    threads = get_preset(args.preset).replace(**overrides).torch_threads  # both checked before any run starts
    command = (
        shlex.join(["icsrl", *sys.argv[1:]])
        if Path(sys.argv[0]).name in ("icsrl", "__main__.py")
        else shlex.join(sys.argv)
    )
    seeds = args.seeds or (args.seed,)
    if args.init is not None:
        check_init(args.init, args.method, expert_weights, args.scenario)
    if args.tensorboard is not None and args.ray is None:
        from icsrl_mav.agents.trainlog import TENSORBOARD_HINT, tensorboard_available

        if not tensorboard_available():
            raise ConfigError(f"--tensorboard {args.tensorboard}: {TENSORBOARD_HINT}")
    init = str(args.init) if args.init is not None else None
    runs = [
        TrainRun(args.method, args.scenario, s, args.preset, overrides, args.scheme, command, init, expert_weights)
        for s in seeds
    ]
    out: Path = args.out
    outs = [out / f"seed_{s}" for s in seeds] if args.seeds else [out]
    progress = not args.no_progress
    if args.ray is not None:
        if args.tensorboard is not None:
            raise ConfigError("--tensorboard with --ray: the event files come back in OUT/tensorboard; drop it")
        from icsrl_mav.scale import RayConfig, train_on_ray

        cluster = RayConfig(args.ray, cpus_per_task=threads)  # a run reserves the CPUs its torch threads use
        for record, run_out in zip(train_on_ray(cluster, runs, outs, train_run, progress=progress), outs, strict=True):
            _print_record(record, run_out)
        return 0
    for train, run_out in zip(runs, outs, strict=True):
        tensorboard = args.tensorboard / f"seed_{train.seed}" if args.tensorboard and args.seeds else args.tensorboard
        _print_record(train_run(train, run_out, progress=progress, tensorboard_dir=tensorboard), run_out)
    return 0


def _expert_weights(pairs: list[str], method: str) -> dict[str, dict[str, float]]:
    """``--expert-weights`` parsed for ``method`` (refused for ddqn, which has no experts)."""
    from icsrl_mav.agents.experts import parse_expert_weights
    from icsrl_mav.errors import ConfigError

    if pairs and method == "ddqn":
        raise ConfigError(f"--expert-weights {pairs[0]!r}: ddqn has no experts (it trains on the total reward)")
    return parse_expert_weights(pairs)


def check_init(
    folder: Path, method: str, expert_weights: dict[str, dict[str, float]] | None = None, scenario: str = "static"
) -> None:
    """Refuse ``--init FOLDER`` unless it is a policy folder made for ``method`` whose experts were trained
    on the reward weights this run gives them (before any run starts)."""
    from icsrl_mav.errors import ConfigError
    from icsrl_mav.methods import policy_method

    if not folder.is_dir():
        raise ConfigError(f"--init {folder}: no such policy folder")
    made_for = policy_method(folder)
    if made_for is not None and made_for != method:
        raise ConfigError(
            f"--init {folder}: that policy folder was made for method {made_for!r}, not {method!r} "
            f"(--method {method} starts from a policy folder made for {method})"
        )
    if method != "ddqn":
        _check_init_weights(folder, scenario, expert_weights or {})


def _check_init_weights(folder: Path, scenario: str, expert_weights: dict[str, dict[str, float]]) -> None:
    """Each expert checkpoint of the policy the run starts from (``folder`` resolved for ``scenario``,
    as the warm start resolves it) records the reward weights it was trained on; a weight this run
    would give that expert differently is refused, named (a polishing run must not change the reward
    its source learned unnoticed)."""
    import dataclasses

    from icsrl_mav.agents.ensemble import resolve_policy
    from icsrl_mav.agents.experts import EXPERTS, with_weights
    from icsrl_mav.checkpoint import read_meta
    from icsrl_mav.errors import CheckpointError, ConfigError
    from icsrl_mav.scenario import ScenarioMix, get_training_scenario
    from icsrl_mav.world import RewardWeights

    defaults = dataclasses.asdict(RewardWeights())
    run_scenario = get_training_scenario(scenario)
    # A mix's policy must serve every member (the warm start checks that); its first one names the folder.
    first = run_scenario.members[0] if isinstance(run_scenario, ScenarioMix) else run_scenario
    try:
        source = resolve_policy(folder, first)
    except CheckpointError:
        return  # nothing there serves this scenario: the warm start says what is wrong, named
    for name in EXPERTS:
        try:
            stored = read_meta(source / name).extra.get("reward_weights")
        except CheckpointError:
            continue  # no such expert, or a damaged record: loading the networks says what is wrong
        if not isinstance(stored, dict):
            continue
        wanted = dataclasses.asdict(with_weights(name, expert_weights.get(name)).weights)
        for key, value in wanted.items():
            # A weight the record predates (c_time, c_event) was trained at the field's default.
            was = stored.get(key, defaults[key])
            if was != value:
                raise ConfigError(
                    f"--init {source}: its {name} expert was trained with {key}={was}, this run gives "
                    f"{key}={value} (pass --expert-weights {name}.{key}={was} to keep its reward)"
                )


def _print_record(record: dict[str, Any], out: Path) -> None:
    print(json.dumps({k: record[k] for k in ("method", "scenario", "seed", "wall_s")} | {"final": record["final"]}))
    print(f"wrote {out}")


def train_run(
    train: TrainRun, out: Path, *, progress: bool = False, tensorboard_dir: Path | None = None
) -> dict[str, Any]:
    """Train ``train`` into ``out`` (policy, logs, ``training_record.json``); returns the record.

    TensorBoard events go to ``tensorboard_dir`` (default: ``out/tensorboard``) when the
    tensorboard package is installed.
    """
    from icsrl_mav.agents.config import get_preset
    from icsrl_mav.agents.trainlog import TENSORBOARD_HINT, tensorboard_available
    from icsrl_mav.errors import ConfigError
    from icsrl_mav.scenario import ScenarioMix, get_training_scenario

    config = get_preset(train.preset).replace(seed=train.seed, **train.overrides)
    scenario = get_training_scenario(train.scenario)
    out.mkdir(parents=True, exist_ok=True)
    command = train.command
    logs = {"log_path": out / "train_log.jsonl", "csv_path": out / "train_log.csv"}
    if tensorboard_available():
        logs["tensorboard_dir"] = tensorboard_dir or out / "tensorboard"
    elif tensorboard_dir is not None:
        raise ConfigError(f"--tensorboard {tensorboard_dir}: {TENSORBOARD_HINT}")

    if train.method == "ddqn":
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
            init_from=train.init_from,
            **logs,
        )
        history = [{k: v for k, v in h.items() if k != "eval"} for h in trained.record.history]
        metrics = trained.record.metrics()
        scheme = None
    else:
        from icsrl_mav.agents.ensemble_train import DEFAULT_SCHEMES, train_ensemble
        from icsrl_mav.agents.experts import EXPERTS, with_weights

        scheme = train.scheme or DEFAULT_SCHEMES[train.method]
        result = train_ensemble(
            config,
            scenario,
            [with_weights(name, train.expert_weights.get(name)) for name in EXPERTS],
            intent=train.method == "ics",
            scheme=scheme,
            method=train.method,
            checkpoint_dir=out,
            command=command,
            progress=progress,
            init_from=train.init_from,
            **logs,
        )
        metrics, history = result.metrics, result.history
    record = {
        "method": train.method,
        "command": command,
        "seed": train.seed,
        "scenario": scenario.name,
        "scenario_digest": scenario.digest(),
        **({"scenarios": scenario.member_names} if isinstance(scenario, ScenarioMix) else {}),
        "preset": train.preset,
        "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in train.overrides.items()},
        "scheme": scheme,
        **({"expert_weights": train.expert_weights} if train.expert_weights else {}),
        "torch_threads": config.torch_threads,
        "wall_s": metrics["wall_s"],
        "metrics": metrics,
        "selected": metrics.get("selected"),
        "init_from": metrics.get("init_from"),
        "final": history[-1] if history else {},
    }
    if record["init_from"] is not None:
        record |= _stages(Path(record["init_from"]["folder"]), record)
    (out / "training_record.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


STAGE_FIELDS = ("command", "seed", "scheme", "overrides", "expert_weights", "wall_s", "selected", "init_from")


def _stages(source: Path, record: dict[str, Any]) -> dict[str, Any]:
    """The chain of runs behind a policy trained with ``--init``: the source's stages (or the source
    itself as the first one, when its folder has a training record) then this run, and the totals."""
    path = source / "training_record.json"
    before: list[dict[str, Any]] = []
    if path.is_file():
        previous = json.loads(path.read_text())
        before = previous.get("stages") or [_stage(previous)]
    stages = [*before, _stage(record)]
    return {
        "stages": stages,
        "total_wall_s": round(sum(st["wall_s"] for st in stages), 1),
        "total_env_steps": sum(st["env_steps"] for st in stages),
    }


def _stage(record: dict[str, Any]) -> dict[str, Any]:
    return {k: record.get(k) for k in STAGE_FIELDS} | {"env_steps": record["metrics"]["env_steps"]}
