"""Ray scaling: wall time of one seeded evaluation in this process and on a local Ray instance with
1 and 2 worker slots, and of a small training sweep (``icsrl train --seeds``) the same way.

Each Ray row starts a private local instance (``ray.init(address="local", num_cpus=W)``), warms its
workers (their imports done) and times only the work; the start is reported apart. Every row's
episodes are checked equal to the in-process run's, and every sweep's networks to the in-process
sweep's. The speed-up is against the 1-worker Ray row. On a shared machine the numbers move with
the background load, recorded beside them (``os.getloadavg`` before and after). Prints a table and
writes ``bench/results/ray_scaling.json``.

    python bench/ray_scaling.py                    # gt, 400 episodes (4 batches); ddqn sweep of 2 seeds
    python bench/ray_scaling.py --quick            # straight, 400 episodes; a shorter sweep (smoke test)
    python bench/ray_scaling.py --method pso --episodes 800 --workers 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).parent / "results" / "ray_scaling.json"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--method", default="gt", help="method to evaluate (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=400, help="episodes (100 per task; default: %(default)s)")
    p.add_argument("--seeds", type=int, default=2, help="training runs in the sweep (default: %(default)s)")
    p.add_argument("--steps", type=int, default=4000, help="env steps per training run (default: %(default)s)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="Ray worker slots (default: 1 2)")
    p.add_argument("--quick", action="store_true", help="straight line and 1000-step runs: a smoke test")
    p.add_argument("--out", type=Path, default=RESULTS, help="results file (default: %(default)s)")
    args = p.parse_args()
    if args.quick:
        args.method, args.steps = "straight", 1000
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import torch

    torch.set_num_threads(1)
    load_before = os.getloadavg()
    rows = evaluation_rows(args) + sweep_rows(args)
    load_after = os.getloadavg()
    print_table(rows)
    result = {
        "benchmark": "ray_scaling",
        "command": "python bench/ray_scaling.py" + (" --quick" if args.quick else ""),
        "method": args.method,
        "episodes": args.episodes,
        "sweep": {"method": "ddqn", "preset": "ci", "seeds": args.seeds, "total_env_steps": args.steps},
        "statistic": "one timed run per row (the work only; Ray's start apart)",
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "ray": _ray_version(),
        "load_average_1_5_15_min": {"before": load_before, "after": load_after},
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {args.out}")


def evaluation_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    from icsrl_mav.evaluate import run_episodes
    from icsrl_mav.methods import get_method
    from icsrl_mav.scale import RayConfig, evaluate_on_ray
    from icsrl_mav.scenario import get_scenario

    config = get_scenario("static")
    job = f"evaluate {args.method}, {args.episodes} episodes"
    t0 = time.perf_counter()
    reference = run_episodes(get_method(args.method).builder(None), config, args.episodes, 0)
    rows = [_row(job, "this process", 1, time.perf_counter() - t0, 0.0, True)]
    for workers in args.workers:
        ray, start_s = _start_ray(workers)
        try:
            t0 = time.perf_counter()
            result = evaluate_on_ray(RayConfig("local"), args.method, None, config, args.episodes, 0, progress=False)
            wall_s = time.perf_counter() - t0
        finally:
            ray.shutdown()
        same = all(
            np.array_equal(getattr(result.stats, f), getattr(reference.stats, f))
            for f in reference.stats.__dataclass_fields__
        ) and np.array_equal(result.returns, reference.returns)
        rows.append(_row(job, "Ray, local", workers, wall_s, start_s, same))
    return _speedups(rows)


def sweep_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    from icsrl_mav.commands.train import TrainRun, train_run
    from icsrl_mav.scale import RayConfig, train_on_ray

    overrides = {"total_env_steps": args.steps, "eval_episodes": 4}
    runs = [TrainRun("ddqn", "static", seed, "ci", overrides) for seed in range(args.seeds)]
    job = f"train ddqn ci x {args.seeds} seeds, {args.steps} steps"
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        t0 = time.perf_counter()
        for run in runs:
            train_run(run, root / "local" / f"seed_{run.seed}")
        rows = [_row(job, "this process", 1, time.perf_counter() - t0, 0.0, True)]
        for workers in args.workers:
            outs = [root / f"ray{workers}" / f"seed_{run.seed}" for run in runs]
            ray, start_s = _start_ray(workers)
            try:
                t0 = time.perf_counter()
                train_on_ray(RayConfig("local"), runs, outs, progress=False)
                wall_s = time.perf_counter() - t0
            finally:
                ray.shutdown()
            same = all(
                _same_tensors(out / "model.safetensors", root / "local" / out.name / "model.safetensors")
                for out in outs
            )
            rows.append(_row(job, "Ray, local", workers, wall_s, start_s, same))
    return _speedups(rows)


def _same_tensors(a: Path, b: Path) -> bool:
    from safetensors.numpy import load_file

    x, y = load_file(a), load_file(b)
    return x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)


def _start_ray(workers: int) -> tuple[Any, float]:
    """A local instance with ``workers`` slots, each worker process started and its imports done
    (a sweep of hours pays them once; a benchmark of seconds would time mostly them)."""
    import ray

    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=workers, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    warm = ray.remote(num_cpus=1)(_warm_worker)
    ray.get([warm.remote(workers) for _ in range(workers)])
    return ray, time.perf_counter() - t0


def _warm_worker(workers: int) -> int:
    """Import what the tasks import; wait until every slot holds one such task (so each worker warms)."""
    import icsrl_mav.agents.dqn
    import icsrl_mav.baselines.game
    import icsrl_mav.commands.train
    import icsrl_mav.report.run  # noqa: F401

    time.sleep(1.0 if workers > 1 else 0.0)
    return os.getpid()


def _row(job: str, runner: str, workers: int, wall_s: float, start_s: float, same: bool) -> dict[str, Any]:
    return {"job": job, "runner": runner, "workers": workers, "wall_s": round(wall_s, 2),
            "ray_start_s": round(start_s, 2), "same_results": same}  # fmt: skip


def _speedups(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    one = next((r["wall_s"] for r in rows if r["runner"] != "this process" and r["workers"] == 1), None)
    for r in rows:
        r["speedup_vs_1_worker"] = round(one / r["wall_s"], 2) if one and r["runner"] != "this process" else None
    return rows


def print_table(rows: list[dict[str, Any]]) -> None:
    print(f"\n{'job':<42} | {'runner':<12} | {'workers':>7} | {'wall (s)':>8} | {'speed-up':>8} | same")
    print("-" * 95)
    for r in rows:
        speedup = "-" if r["speedup_vs_1_worker"] is None else f"{r['speedup_vs_1_worker']:.2f}x"
        print(
            f"{r['job']:<42} | {r['runner']:<12} | {r['workers']:>7} | {r['wall_s']:>8.2f} | {speedup:>8} | "
            f"{'yes' if r['same_results'] else 'NO'}"
        )


def _ray_version() -> str:
    import ray

    return ray.__version__


if __name__ == "__main__":
    main()
