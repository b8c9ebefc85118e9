"""Env-steps per second: the native vector env against gymnasium's SyncVectorEnv.

For N in {1, 64, 1024, 4096} worlds, time ``vec.step(actions)`` with random actions (autoreset
included) on the native ``InfiltrationVectorEnv`` and on ``SyncVectorEnv`` of the single env,
in one run. Each measurement is the median of ``--repeats`` timed blocks. The native env is
first run ``--warmup`` steps so that its episodes are out of phase (steady state: about one
world in 250 ends and is reset each step, and hostiles are intercepting somewhere); timing the
first steps after a reset would flatter it, since no episode ends before ~170 s. Prints a
table and writes ``bench/results/env_throughput.json``.

    python bench/env_throughput.py            # full run (a few minutes on 2 cores)
    python bench/env_throughput.py --quick    # smaller blocks, for a smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import icsrl_mav.env  # noqa: F401  (registers the env ids)

ENV_ID = "icsrl/Infiltration-static-v0"


def steps_per_second(
    vec: gym.vector.VectorEnv, n: int, steps: int, repeats: int, warmup: int, seed: int = 0
) -> list[float]:
    vec.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 15, size=(steps, n))
    for i in range(warmup):
        vec.step(actions[i % steps])
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(steps):
            vec.step(actions[i])
        rates.append(steps * n / (time.perf_counter() - t0))
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096], help="numbers of worlds N")
    parser.add_argument("--repeats", type=int, default=5, help="timed blocks per measurement (median reported)")
    parser.add_argument("--warmup", type=int, default=600, help="native env steps before timing (default: 600)")
    parser.add_argument("--quick", action="store_true", help="short blocks (smoke test, numbers are rough)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "env_throughput.json")
    args = parser.parse_args()

    rows = []
    for n in args.sizes:
        # About 0.5 s (native) of stepping per timed block; SyncVectorEnv gets fewer steps.
        native_steps = 20 if args.quick else max(50, min(2000, 400_000 // n))
        sync_steps = max(5, native_steps // (20 if n > 64 else 4))
        native = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")
        sync = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync")
        warmup = 20 if args.quick else args.warmup
        r_native = statistics.median(steps_per_second(native, n, native_steps, args.repeats, warmup))
        r_sync = statistics.median(steps_per_second(sync, n, sync_steps, max(3, args.repeats // 2), 5))
        rows.append({"n": n, "native_steps_per_s": r_native, "sync_steps_per_s": r_sync, "speedup": r_native / r_sync})
        print(f"N={n:5d}  native {r_native:12,.0f}/s  sync {r_sync:10,.0f}/s  x{r_native / r_sync:7.1f}", flush=True)

    print()
    print(f"{'N':>6} | {'native env-steps/s':>19} | {'SyncVectorEnv':>14} | {'ratio':>7}")
    print("-" * 56)
    for r in rows:
        print(
            f"{r['n']:>6} | {r['native_steps_per_s']:>19,.0f} | {r['sync_steps_per_s']:>14,.0f} | {r['speedup']:>6.1f}x"
        )
    result = {
        "benchmark": "env_throughput",
        "env_id": ENV_ID,
        "statistic": f"median of {args.repeats} timed blocks after {args.warmup} warm-up steps (native)",
        "quick": args.quick,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "numpy": np.__version__,
        "targets": {"n4096_steps_per_s": 2_000_000, "n4096_ratio_vs_sync": 100},
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
