"""Ray scaling: wall time of one seeded evaluation in this process and on Ray with 1 and 2 workers,
and of a small training sweep (``icsrl train --seeds``) the same way.

One local Ray instance with 2 CPUs serves every Ray row; its two worker processes are warmed
first (their imports done), and 1 worker is had by giving each task both CPUs
(``RayConfig.cpus_per_task=2``), so the rows differ only in how many tasks run at once. The rows
of a job are run in turn, ``--repeats`` rounds (this process, 1 worker, 2 workers, again), and the
median of each is reported with every sample: on a shared machine the background load moves all
of them, and it is recorded beside them (``os.getloadavg`` before and after). Every run's
episodes are checked equal to the in-process run's, and every sweep's networks to the in-process
sweep's. Prints a table and writes ``bench/results/ray_scaling.json``.

    python bench/ray_scaling.py                    # gt, 200 episodes (2 batches); ddqn sweep of 2 seeds
    python bench/ray_scaling.py --quick            # straight line, 1000-step runs, 1 round (smoke test)
    python bench/ray_scaling.py --method pso --episodes 400 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).parent / "results" / "ray_scaling.json"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--method", default="gt", help="method to evaluate (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=200, help="episodes (100 per task; default: %(default)s)")
    p.add_argument("--seeds", type=int, default=2, help="training runs in the sweep (default: %(default)s)")
    p.add_argument("--steps", type=int, default=8000, help="env steps per training run (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="rounds over the rows of a job (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="straight line, 1000-step runs, one round: a smoke test")
    p.add_argument("--out", type=Path, default=RESULTS, help="results file (default: %(default)s)")
    args = p.parse_args()
    if args.quick:
        args.method, args.steps, args.repeats = "straight", 1000, 1
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray
    import torch

    torch.set_num_threads(1)
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    warm = ray.remote(num_cpus=1)(_warm_worker)
    ray.get([warm.remote() for _ in range(2)])
    start_s = time.perf_counter() - t0
    try:
        rows = evaluation_rows(args) + sweep_rows(args)
    finally:
        ray.shutdown()
    load_after = os.getloadavg()
    print_table(rows)
    print(f"\nRay start (2 CPUs, both workers warmed): {start_s:.1f} s, not counted in any row")
    result = {
        "benchmark": "ray_scaling",
        "command": "python bench/ray_scaling.py" + (" --quick" if args.quick else ""),
        "method": args.method,
        "episodes": args.episodes,
        "sweep": {"method": "ddqn", "preset": "ci", "seeds": args.seeds, "total_env_steps": args.steps},
        "statistic": f"median wall time of {args.repeats} rounds, the rows of a job in turn each round",
        "ray_start_s": round(start_s, 2),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "ray": ray.__version__,
        "load_average_1_5_15_min": {"before": load_before, "after": load_after},
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


RUNNERS = (("this process", 0), ("Ray", 1), ("Ray", 2))
"""(runner, workers): 0 is the plain in-process run."""


def _ray_config(workers: int) -> Any:
    from icsrl_mav.scale import RayConfig

    return RayConfig("local", cpus_per_task=2 / workers)  # the instance is up: this only sets the CPUs a task takes


def evaluation_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    from icsrl_mav.evaluate import run_episodes
    from icsrl_mav.methods import get_method
    from icsrl_mav.scale import evaluate_on_ray
    from icsrl_mav.scenario import get_scenario

    config = get_scenario("static")
    reference = run_episodes(get_method(args.method).builder(None), config, args.episodes, 0)

    def run(workers: int) -> bool:
        if workers == 0:
            result = run_episodes(get_method(args.method).builder(None), config, args.episodes, 0)
        else:
            result = evaluate_on_ray(_ray_config(workers), args.method, None, config, args.episodes, 0, progress=False)
        return all(
            np.array_equal(getattr(result.stats, f), getattr(reference.stats, f))
            for f in reference.stats.__dataclass_fields__
        ) and np.array_equal(result.returns, reference.returns)

    return _rounds(f"evaluate {args.method}, {args.episodes} episodes", run, args.repeats)


def sweep_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    from icsrl_mav.commands.train import TrainRun, train_run
    from icsrl_mav.scale import train_on_ray

    overrides = {"total_env_steps": args.steps, "eval_episodes": 4}
    runs = [TrainRun("ddqn", "static", seed, "ci", overrides) for seed in range(args.seeds)]
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        for train in runs:
            train_run(train, root / "reference" / f"seed_{train.seed}")

        def run(workers: int) -> bool:
            outs = [root / f"w{workers}" / f"seed_{train.seed}" for train in runs]
            if workers == 0:
                for train, out in zip(runs, outs, strict=True):
                    train_run(train, out)
            else:
                train_on_ray(_ray_config(workers), runs, outs, train_run, progress=False)
            return all(_same_tensors(out, root / "reference" / out.name) for out in outs)

        return _rounds(f"train ddqn ci x {args.seeds} seeds, {args.steps} steps", run, args.repeats)


def _rounds(job: str, run: Any, repeats: int) -> list[dict[str, Any]]:
    """``repeats`` rounds over the runners, each timed; one row per runner (median, samples)."""
    samples: dict[int, list[float]] = {w: [] for _, w in RUNNERS}
    same = {w: True for _, w in RUNNERS}
    for _ in range(repeats):
        for _, workers in RUNNERS:
            t0 = time.perf_counter()
            same[workers] &= run(workers)
            samples[workers].append(round(time.perf_counter() - t0, 2))
    one = statistics.median(samples[1])
    rows = []
    for runner, workers in RUNNERS:
        wall = statistics.median(samples[workers])
        rows.append({
            "job": job, "runner": runner, "workers": max(workers, 1), "wall_s": round(wall, 2),
            "wall_s_samples": samples[workers], "speedup_vs_ray_1_worker": round(one / wall, 2) if workers else None,
            "same_results": same[workers],
        })  # fmt: skip
        print(f"{job}: {runner} {max(workers, 1)} -> {samples[workers]}", flush=True)
    return rows


def _same_tensors(a: Path, b: Path) -> bool:
    from safetensors.numpy import load_file

    x, y = load_file(a / "model.safetensors"), load_file(b / "model.safetensors")
    return x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)


def _warm_worker() -> int:
    """Import what the tasks import; hold the slot a moment so that the two calls land on two workers."""
    import icsrl_mav.agents.dqn
    import icsrl_mav.baselines.game
    import icsrl_mav.commands.train
    import icsrl_mav.report.run  # noqa: F401
    from icsrl_mav.agents.trainlog import tensorboard_available

    if tensorboard_available():  # the trainers write TensorBoard events when it is installed
        import torch.utils.tensorboard  # noqa: F401
    time.sleep(1.0)
    return os.getpid()


def print_table(rows: list[dict[str, Any]]) -> None:
    print(f"\n{'job':<40} | {'runner':<12} | {'workers':>7} | {'wall (s)':>8} | {'speed-up':>8} | same")
    print("-" * 93)
    for r in rows:
        speedup = "-" if r["speedup_vs_ray_1_worker"] is None else f"{r['speedup_vs_ray_1_worker']:.2f}x"
        print(
            f"{r['job']:<40} | {r['runner']:<12} | {r['workers']:>7} | {r['wall_s']:>8.2f} | {speedup:>8} | "
            f"{'yes' if r['same_results'] else 'NO'}"
        )


if __name__ == "__main__":
    main()
