"""The report's data: what it runs (:class:`ReportConfig`) and what it found (:class:`Report`)."""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from icsrl_mav.errors import ConfigError
from icsrl_mav.evaluate import Trajectory
from icsrl_mav.scenario import SCENARIO_NAMES


@dataclass(frozen=True)
class ReportConfig:
    """What the report runs and where it writes."""

    episodes: int = 1000
    """Episodes per (scenario, method); every method gets the same episode layouts."""
    seed: int = 0
    """Seed of the episode layouts and of the methods (as ``icsrl evaluate --seed``)."""
    out_dir: Path = Path("docs/results")
    """Folder for the figures and ``results.json``; the table goes to ``<out_dir>.md``."""
    methods: tuple[str, ...] | None = None
    """Methods to run, in table order; None runs every available one."""
    scenarios: tuple[str, ...] = SCENARIO_NAMES
    """Scenario names (``icsrl_mav.scenario.SCENARIOS``)."""
    progress: bool = True
    """Show progress bars."""
    jobs: int = 1
    """Worker processes; each runs whole (scenario, method) cells, so results do not depend on it."""
    ray: str | None = None
    """Ray address (``local``, ``auto``, ``HOST:PORT``): run every cell's batches as Ray tasks
    (``icsrl_mav.scale``) instead of ``jobs`` local processes; the results are the same."""
    command: str = ""
    """The command line that reproduces the report, printed under each figure."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"ReportConfig: episodes must be >= 1, got {self.episodes}")
        if self.seed < 0:
            raise ConfigError(f"ReportConfig: seed must be >= 0, got {self.seed}")
        if not self.scenarios:
            raise ConfigError("ReportConfig: need at least one scenario")
        if self.jobs < 1:
            raise ConfigError(f"ReportConfig: jobs must be >= 1, got {self.jobs}")
        if self.ray is not None and self.jobs != 1:
            raise ConfigError(f"ReportConfig: give jobs ({self.jobs}) or ray ({self.ray!r}), not both")

    @property
    def markdown_path(self) -> Path:
        return self.out_dir.parent / f"{self.out_dir.name}.md"

    def reproduce(self, how: bool = True) -> str:
        """The ``icsrl report`` command line of this configuration: every argument that differs from
        its default (``--jobs``, ``--ray`` and ``--no-progress`` included), ``command`` if set.
        ``how=False`` leaves out those three, which change how the report runs, not what it holds
        (the figures' footers: the same figure, byte for byte, however it was computed)."""
        if self.command:
            return self.command
        words = ["icsrl", "report", "--episodes", str(self.episodes), "--seed", str(self.seed)]
        words += ["--out", str(self.out_dir)]
        if self.methods is not None:
            words += ["--methods", *self.methods]
        if tuple(self.scenarios) != SCENARIO_NAMES:
            words += ["--scenarios", *self.scenarios]
        if not how:
            return shlex.join(words)
        if self.jobs != 1:
            words += ["--jobs", str(self.jobs)]
        if self.ray is not None:
            words += ["--ray", self.ray]
        if not self.progress:
            words.append("--no-progress")
        return shlex.join(words)


@dataclass
class MethodRun:
    """One (scenario, method) cell: its evaluation summary, returns and first trajectory."""

    summary: dict[str, Any]
    returns: np.ndarray
    trajectory: Trajectory | None
    intent: dict[str, float] | None = None


@dataclass
class Report:
    config: ReportConfig
    runs: dict[str, dict[str, MethodRun]] = field(default_factory=dict)
    """``runs[scenario][method]``."""
    files: list[Path] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    """Registered methods that cannot be built here, with the reason (e.g. a learned method
    without its checkpoint)."""


def average_intent(parts: list[dict[str, Any]]) -> dict[str, float] | None:
    """Weighted mean of the numeric entries of several ``intent_metrics()`` dictionaries."""
    if not parts:
        return None
    weight_key = next((k for k in ("predictions", "episodes") if all(k in p for p in parts)), None)
    weights = np.array([float(p[weight_key]) for p in parts]) if weight_key else np.ones(len(parts))
    out: dict[str, float] = {}
    for key in parts[0]:
        if key == weight_key:
            out[key] = float(weights.sum())
            continue
        vals = [p.get(key) for p in parts]
        if all(isinstance(v, int | float) and v is not None for v in vals):
            w = weights if weights.sum() > 0 else np.ones(len(parts))
            out[key] = float(np.average(np.asarray(vals, dtype=float), weights=w))
    return out
