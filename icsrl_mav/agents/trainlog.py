"""What both trainers share around the learning itself: the episode window, the training log and
the best snapshot.

- :class:`EpisodeWindow` holds the last training episodes' returns and successes (the log's
  ``train_return_mean`` and ``train_sr``).
- :class:`TrainLog` writes each evaluation-interval entry as a JSON line, a CSV row and (when the
  ``tensorboard`` package is installed) TensorBoard scalars at ``env_steps``, and drives the
  progress bar.
- :class:`BestSnapshot` keeps a copy of the network(s) of the best greedy monitoring evaluation
  (highest SR on the monitoring episodes, then fewest exposure events), so a run whose last
  networks collapsed still ships its best ones. The monitoring episodes start from
  ``DQNConfig.eval_seed``, apart from every evaluation seed ``icsrl evaluate``/``report`` use, so
  choosing among snapshots on them does not select on the test episodes.
"""

from __future__ import annotations

import copy
import csv
import json
import math
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

RECENT_EPISODES = 100
"""Training-episode window of the logged mean return and success rate."""
TENSORBOARD_HINT = "TensorBoard logs need the tensorboard package (pip install 'icsrl-mav[train]')"


def tensorboard_available() -> bool:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return False
    return True


class EpisodeWindow:
    """The returns and successes of the last ``size`` training episodes."""

    def __init__(self, size: int = RECENT_EPISODES) -> None:
        self.returns: deque[float] = deque(maxlen=size)
        self.successes: deque[bool] = deque(maxlen=size)

    def add(self, returns: np.ndarray, successes: np.ndarray) -> None:
        """Episodes that just ended: their ``(M,)`` returns and success flags."""
        self.returns.extend(returns.tolist())
        self.successes.extend(successes.tolist())

    def fields(self) -> dict[str, float | None]:
        """The log's ``train_return_mean`` and ``train_sr`` (None before the first episode ends)."""
        return {
            "train_return_mean": float(np.mean(self.returns)) if self.returns else None,
            "train_sr": float(np.mean(self.successes)) if self.successes else None,
        }


class TrainLog:
    """JSON lines + CSV + TensorBoard + tqdm for one training run; use as a context manager.

    ``jsonl`` keeps every field of an entry; ``csv`` and TensorBoard take its numeric top-level
    fields (nested dicts, such as a full evaluation summary, stay in the JSON lines only). The CSV
    header is the first entry's keys.
    """

    def __init__(
        self,
        *,
        jsonl: str | Path | None = None,
        csv_path: str | Path | None = None,
        tensorboard: str | Path | None = None,
        progress: bool = False,
        total_steps: int = 0,
        desc: str = "train",
    ) -> None:
        self._jsonl = open(jsonl, "w") if jsonl is not None else None  # noqa: SIM115 - closed in close()
        self._csv = open(csv_path, "w", newline="") if csv_path is not None else None  # noqa: SIM115
        self._csv_writer: csv.DictWriter | None = None
        self._tb = None
        if tensorboard is not None:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(log_dir=str(tensorboard))
        self._bar = None
        if progress:
            from tqdm import tqdm

            self._bar = tqdm(total=total_steps, desc=desc, unit="step", unit_scale=True, mininterval=1.0)
        self._ticks = 0

    def write(self, entry: dict[str, Any]) -> None:
        """One evaluation-interval entry (must hold ``env_steps``)."""
        scalars = {k: v for k, v in entry.items() if isinstance(v, int | float) or v is None}
        if self._jsonl is not None:
            self._jsonl.write(json.dumps(entry) + "\n")
            self._jsonl.flush()
        if self._csv is not None:
            if self._csv_writer is None:
                self._csv_writer = csv.DictWriter(self._csv, fieldnames=list(scalars), extrasaction="ignore")
                self._csv_writer.writeheader()
            self._csv_writer.writerow(scalars)
            self._csv.flush()
        if self._tb is not None:
            step = int(entry["env_steps"])
            for key, value in scalars.items():
                if key != "env_steps" and value is not None and math.isfinite(value):
                    self._tb.add_scalar(key, value, step)
            self._tb.flush()

    def advance(self, steps: int, describe: Callable[[], dict[str, str]] | None = None) -> None:
        """Count ``steps`` env steps on the bar; every 200 calls, show ``describe()`` beside it."""
        if self._bar is None:
            return
        self._bar.update(steps)
        self._ticks += 1
        if describe is not None and self._ticks % 200 == 0:
            self._bar.set_postfix(describe(), refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        for f in (self._jsonl, self._csv):
            if f is not None:
                f.close()
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> TrainLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def postfix(recent_success: Sequence[bool], last: dict[str, Any], epsilon: float) -> dict[str, str]:
    """The progress bar's postfix: training SR (last episodes), last monitoring SR, epsilon."""
    return {
        "sr": f"{sum(recent_success) / len(recent_success):.2f}" if recent_success else "-",
        "eval_sr": f"{last['eval_sr']:.2f}" if "eval_sr" in last else "-",
        "eps": f"{epsilon:.2f}",
    }


class BestSnapshot:
    """The networks of the best monitoring evaluation so far: highest ``eval_sr - exposure_cost *
    eval_aec`` (``DQNConfig.keep_best_exposure_cost``; 0: highest SR), then lowest ``eval_aec``."""

    def __init__(self, enabled: bool = True, exposure_cost: float = 0.0) -> None:
        self.enabled = enabled
        self.exposure_cost = exposure_cost
        self.entry: dict[str, Any] | None = None
        self._states: list[dict[str, torch.Tensor]] | None = None

    def score(self, entry: dict[str, Any]) -> tuple[float, float]:
        aec = float(entry.get("eval_aec") or 0.0)
        return (float(entry["eval_sr"]) - self.exposure_cost * aec, -aec)

    @property
    def rule(self) -> str:
        if not self.exposure_cost:
            return "best monitoring eval_sr, then lowest eval_aec"
        return f"best monitoring eval_sr - {self.exposure_cost:g} * eval_aec, then lowest eval_aec"

    def offer(self, entry: dict[str, Any], networks: Sequence[torch.nn.Module]) -> bool:
        """Keep a copy of ``networks`` if ``entry`` (with ``eval_sr``) beats the best so far."""
        if not self.enabled or "eval_sr" not in entry:
            return False
        if self.entry is not None and self.score(entry) <= self.score(self.entry):
            return False
        self.entry = entry
        self._states = [copy.deepcopy(n.state_dict()) for n in networks]
        return True

    def restore(self, networks: Sequence[torch.nn.Module], last: dict[str, Any] | None) -> dict[str, Any] | None:
        """Load the best networks back (when they are not the last ones); returns what was selected.

        The returned record says which evaluation was chosen and by what rule, and the last one's
        numbers, so a training record shows both; ``None`` when nothing was kept.
        """
        if self.entry is None or self._states is None:
            return None
        for network, state in zip(networks, self._states, strict=True):
            network.load_state_dict(state)
        pick = {k: v for k, v in self.entry.items() if k.startswith("eval") and not isinstance(v, dict)}
        record = {"rule": self.rule, "env_steps": self.entry["env_steps"], **pick}
        if last is not None:
            record["last"] = {"env_steps": last["env_steps"]} | {
                k: v for k, v in last.items() if k.startswith("eval") and not isinstance(v, dict)
            }
        return record


def run_logs(
    config: Any,
    desc: str,
    *,
    jsonl: str | Path | None,
    csv_path: str | Path | None,
    tensorboard: str | Path | None,
    progress: bool,
) -> tuple[BestSnapshot, TrainLog]:
    """A run's best snapshot (``config.keep_best``, needs monitoring episodes) and its log."""
    best = BestSnapshot(config.keep_best and config.eval_episodes > 0, config.keep_best_exposure_cost)
    log = TrainLog(
        jsonl=jsonl,
        csv_path=csv_path,
        tensorboard=tensorboard,
        progress=progress,
        total_steps=config.total_env_steps,
        desc=desc,
    )
    return best, log
