"""Learning curves from training logs (``train_log.jsonl`` written by ``icsrl train``).

``python -m icsrl_mav.agents.curves --out PNG LABEL=LOG[,LOG...] ...``: one line per label of
the greedy evaluation SR (and AEC) against env steps; several logs under one label (training
seeds) are drawn as their mean with a min-max band. A second panel shows the training-time
share of positive-reward steps, a third the evaluation share of each expert where the log has it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def read_log(path: str | Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def _series(logs: list[list[dict[str, Any]]], key: str) -> tuple[np.ndarray, np.ndarray] | None:
    if not all(any(e.get(key) is not None for e in log) for log in logs):
        return None
    n = min(len(log) for log in logs)
    steps = np.array([e["env_steps"] for e in logs[0][:n]], dtype=float)
    values = np.array([[np.nan if e.get(key) is None else e[key] for e in log[:n]] for log in logs], dtype=float)
    return steps, values


def plot_curves(groups: dict[str, list[str]], out: str | Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    logs = {label: [read_log(p) for p in paths] for label, paths in groups.items()}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for label, group in logs.items():
        for ax, key in ((axes[0], "eval_sr"), (axes[1], "eval_aec")):
            got = _series(group, key)
            if got is None and key == "eval_aec":
                got = _series(
                    [[e | {"eval_aec": e.get("eval", {}).get("exposure_events_mean")} for e in g] for g in group], key
                )
            if got is None:
                continue
            steps, values = got
            line = ax.plot(steps / 1e6, np.nanmean(values, axis=0), label=f"{label} (n={len(group)})")[0]
            if len(group) > 1:
                ax.fill_between(
                    steps / 1e6, np.nanmin(values, 0), np.nanmax(values, 0), color=line.get_color(), alpha=0.2
                )
        experts = sorted({k[len("eval_share_") :] for e in group[0] for k in e if k.startswith("eval_share_")})
        for name in experts:
            got = _series(group, f"eval_share_{name}")
            if got is not None:
                axes[2].plot(got[0] / 1e6, np.nanmean(got[1], axis=0), label=f"{label}: {name}")
    axes[0].set(xlabel="env steps (M)", ylabel="greedy SR (fixed monitoring episodes)", ylim=(0, 1.02))
    axes[1].set(xlabel="env steps (M)", ylabel="greedy AEC (exposure events / episode)")
    axes[2].set(xlabel="env steps (M)", ylabel="share of decisions won (greedy eval)", ylim=(0, 1.02))
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("groups", nargs="+", metavar="LABEL=LOG[,LOG...]")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--title", default="")
    args = p.parse_args(argv)
    groups = {}
    for g in args.groups:
        label, _, paths = g.partition("=")
        groups[label] = paths.split(",")
    plot_curves(groups, args.out, args.title)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
