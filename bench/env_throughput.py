"""Env-steps per second: the native vector env against gymnasium's SyncVectorEnv, and before/after a change.

For N in {1, 64, 1024, 4096} worlds, time ``vec.step(actions)`` with random actions (autoreset
included) on the native ``InfiltrationVectorEnv`` and on ``SyncVectorEnv`` of the single env,
in one run. Each measurement is the median of ``--repeats`` timed blocks. The native env is
first run ``--warmup`` steps so that its episodes are out of phase (steady state: about one
world in 250 ends and is reset each step, and hostiles are intercepting somewhere); timing the
first steps after a reset would flatter it, since no episode ends before ~170 s. Prints a
table and writes ``bench/results/env_throughput.json``.

``--compare-tree BEFORE`` instead measures the native env of two source trees in one run: the
tree BEFORE a change (e.g. ``git worktree add /tmp/before <commit>``) and the tree after it
(``--tree``, default: this checkout). One warm worker process per tree imports ``icsrl_mav``
from that tree and keeps its envs stepping; the driver asks them in turn (ABBA order) for
``--blocks`` timed blocks per N. It reports each tree's median and the median (and quartiles)
of the ratios of adjacent after/before blocks, which share the machine's background load, and
stores them under ``"comparison"`` in the results file (the table is kept).

    python bench/env_throughput.py            # full run (a few minutes on 2 cores)
    python bench/env_throughput.py --quick    # smaller blocks, for a smoke test
    python bench/env_throughput.py --compare-tree /tmp/before --tree /tmp/after --sizes 4096 1024
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import icsrl_mav
import icsrl_mav.env  # registers the env ids (a --worker imports both from its own tree)

ENV_ID = "icsrl/Infiltration-static-v0"
THIS_TREE = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).parent / "results" / "env_throughput.json"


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


def native_steps(n: int, quick: bool) -> int:
    """About 0.5 s of native stepping per timed block."""
    return 20 if quick else max(50, min(2000, 400_000 // n))


def machine() -> dict[str, object]:
    return {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}


def read_results(path: Path) -> dict[str, object]:
    return json.loads(path.read_text()) if path.exists() else {}


def write_results(path: Path, result: dict[str, object]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {path}")


def run_table(args: argparse.Namespace) -> None:
    rows = []
    for n in args.sizes:
        steps = native_steps(n, args.quick)
        sync_steps = max(5, steps // (20 if n > 64 else 4))  # SyncVectorEnv is far slower: fewer steps
        sync = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync")
        r_native = native_rate(n, args)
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
    previous = read_results(args.out)
    result = {
        "benchmark": "env_throughput",
        "env_id": ENV_ID,
        "statistic": f"median of {args.repeats} timed blocks after {args.warmup} warm-up steps (native)",
        "quick": args.quick,
        "machine": machine(),
        "numpy": np.__version__,
        "targets": {"n4096_steps_per_s": 2_000_000, "n4096_ratio_vs_sync": 100},
        "rows": rows,
    }
    if "comparison" in previous:
        result["comparison"] = previous["comparison"]
    write_results(args.out, result)


class NativeEnv:
    """A native vector env of N worlds kept stepping in steady state, timed one block at a time."""

    def __init__(self, n: int, args: argparse.Namespace, seed: int = 0) -> None:
        self.n, self.steps = n, native_steps(n, args.quick)
        self.vec = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")
        self.vec.reset(seed=seed)
        self.actions = np.random.default_rng(seed).integers(0, 15, size=(self.steps, n))
        for i in range(20 if args.quick else args.warmup):
            self.vec.step(self.actions[i % self.steps])

    def block(self) -> float:
        """Env-steps per second over one timed block."""
        t0 = time.perf_counter()
        for a in self.actions:
            self.vec.step(a)
        return self.steps * self.n / (time.perf_counter() - t0)


def native_rate(n: int, args: argparse.Namespace) -> float:
    native = NativeEnv(n, args)
    return statistics.median(native.block() for _ in range(args.repeats))


def run_worker(args: argparse.Namespace) -> None:
    """Serve timed blocks of the tree on PYTHONPATH: read N per line on stdin, answer its rate."""
    envs = {n: NativeEnv(n, args) for n in args.sizes}
    print(json.dumps({"icsrl_mav": str(Path(icsrl_mav.__file__).resolve().parents[1])}), flush=True)
    for line in sys.stdin:
        print(json.dumps({"rate": envs[int(line)].block()}), flush=True)


class Worker:
    """A ``--worker`` process importing ``icsrl_mav`` from ``tree``."""

    def __init__(self, tree: Path, args: argparse.Namespace) -> None:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--warmup", str(args.warmup)]
        cmd += ["--sizes", *map(str, args.sizes)] + (["--quick"] if args.quick else [])
        env = {**os.environ, "PYTHONPATH": str(tree)}
        self.proc = subprocess.Popen(cmd, env=env, cwd=tree, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if self.proc.stdin is None or self.proc.stdout is None:
            raise RuntimeError("worker pipes not opened")
        self.stdin, self.stdout = self.proc.stdin, self.proc.stdout
        self.tree = tree

    def ready(self) -> None:
        imported = Path(self._read()["icsrl_mav"])
        if imported != self.tree:
            raise SystemExit(f"worker imported icsrl_mav from {imported}, not from {self.tree}")

    def block(self, n: int) -> float:
        self.stdin.write(f"{n}\n")
        self.stdin.flush()
        return float(self._read()["rate"])

    def _read(self) -> dict[str, object]:
        line = self.stdout.readline()
        if not line:
            raise SystemExit(f"worker for {self.tree} exited with {self.proc.wait()}")
        return json.loads(line)

    def close(self) -> None:
        self.stdin.close()
        self.proc.wait(timeout=60)


def git_describe(tree: Path) -> str:
    def git(*argv: str) -> str:
        return subprocess.run(["git", "-C", str(tree), *argv], capture_output=True, text=True).stdout.strip()

    try:
        head, dirty = git("rev-parse", "--short", "HEAD"), git("status", "--porcelain", "--untracked-files=no")
    except OSError:
        return "unknown"
    return head + (" (modified)" if dirty else "")


def quartiles(values: list[float]) -> list[float]:
    q1, q2, q3 = statistics.quantiles(values, n=4)
    return [q1, q2, q3]


def run_compare(args: argparse.Namespace) -> None:
    trees = {"before": args.compare_tree.resolve(), "after": args.tree.resolve()}
    workers = {name: Worker(tree, args) for name, tree in trees.items()}  # warm up side by side
    for w in workers.values():
        w.ready()
    rates: dict[str, dict[int, list[float]]] = {name: {n: [] for n in args.sizes} for name in trees}
    try:
        for b in range(args.blocks):
            for n in args.sizes:
                order = ("before", "after") if b % 2 == 0 else ("after", "before")  # ABBA: drift cancels
                for name in order:
                    rates[name][n].append(workers[name].block(n))
            if (b + 1) % 10 == 0:
                print(f"block {b + 1}/{args.blocks}", flush=True)
    finally:
        for w in workers.values():
            w.close()

    rows = []
    for n in args.sizes:
        before, after = rates["before"][n], rates["after"][n]
        paired = [a / b for a, b in zip(after, before, strict=True)]
        rows.append(
            {
                "n": n,
                "before_steps_per_s": statistics.median(before),
                "after_steps_per_s": statistics.median(after),
                "ratio_of_medians": statistics.median(after) / statistics.median(before),
                "paired_ratio_median": statistics.median(paired),
                "paired_ratio_quartiles": quartiles(paired),
                "best_block_ratio": max(after) / max(before),
                "before_blocks": before,
                "after_blocks": after,
            }
        )
    print(f"\n{'N':>6} | {'before env-steps/s':>19} | {'after env-steps/s':>18} | {'ratio':>6} | paired (q1-q3) | best")
    print("-" * 91)
    for r in rows:
        q1, _, q3 = r["paired_ratio_quartiles"]
        print(
            f"{r['n']:>6} | {r['before_steps_per_s']:>19,.0f} | {r['after_steps_per_s']:>18,.0f}"
            f" | {r['ratio_of_medians']:>6.3f} | {r['paired_ratio_median']:.3f} ({q1:.3f}-{q3:.3f})"
            f" | {r['best_block_ratio']:.3f}"
        )
    result = read_results(args.out) or {"benchmark": "env_throughput", "env_id": ENV_ID}
    result["comparison"] = {
        "statistic": (
            f"{args.blocks} timed blocks per tree and N, alternating ABBA between two warm processes"
            f" ({args.warmup} warm-up steps); medians of the blocks, and the median of the ratios of"
            " adjacent after/before blocks with its quartiles; best_block_ratio: fastest block after / before"
        ),
        "quick": args.quick,
        "label": args.label,
        "before": {"tree": str(trees["before"]), "commit": git_describe(trees["before"])},
        "after": {"tree": str(trees["after"]), "commit": git_describe(trees["after"])},
        "machine": machine(),
        "numpy": np.__version__,
        "rows": rows,
    }
    write_results(args.out, result)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096], help="numbers of worlds N")
    parser.add_argument("--repeats", type=int, default=5, help="timed blocks per measurement (median reported)")
    parser.add_argument("--warmup", type=int, default=600, help="native env steps before timing (default: 600)")
    parser.add_argument("--quick", action="store_true", help="short blocks (smoke test, numbers are rough)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--compare-tree", type=Path, metavar="BEFORE", help="source tree before the change")
    parser.add_argument("--tree", type=Path, default=THIS_TREE, help="source tree after it (default: this one)")
    parser.add_argument("--blocks", type=int, default=40, help="timed blocks per tree and N (--compare-tree)")
    parser.add_argument("--label", default="", help="what changed between the trees (stored with the comparison)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        run_worker(args)
    elif args.compare_tree is not None:
        run_compare(args)
    else:
        run_table(args)


if __name__ == "__main__":
    main()
