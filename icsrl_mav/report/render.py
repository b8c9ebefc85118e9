"""The comparison report: every available method on both scenarios, the same seeds for all.

``build_report`` runs ``icsrl_mav.evaluate.run_episodes`` for each (scenario, method), so
every method meets exactly the same episode layouts, and writes:

- ``<out>.md`` (e.g. ``docs/results.md``): the table (SR with Wilson 95% interval, AEC,
  exposure time, time to target, PA where the method reports one, decision time per step)
  beside the paper's numbers, failure reasons, and the figures;
- ``<out>/returns_boxplot.png``: episode returns per method (the paper's test-reward figure);
- ``<out>/trajectory_gallery.png``: the first episode of the seed under every method (the
  paper's Fig. 16);
- ``<out>/results.json``: every number above plus the per-episode returns.

Methods are whatever ``icsrl_mav.methods.available_methods()`` lists, so methods added to
the registry later appear without changes here. A policy that also predicts hostile intent
reports PA by providing ``intent_metrics() -> dict`` (keys such as ``pa``, ``ade_m``,
``fde_m``, and optionally ``episodes``/``predictions`` for weighting); the report averages it
over the evaluation batches.
"""

from __future__ import annotations

import json
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from icsrl_mav.errors import ConfigError, IcsrlError
from icsrl_mav.evaluate import Trajectory, run_episodes
from icsrl_mav.methods import Policy, available_methods, make_policy
from icsrl_mav.scenario import ScenarioConfig, get_scenario

PAPER_RESULTS: dict[str, dict[str, float | None]] = {
    "pso": {"success_rate": 0.69, "aec": 1.87, "pa": None},
    "gt": {"success_rate": 0.77, "aec": 1.41, "pa": None},
    "ddqn": {"success_rate": 0.64, "aec": 1.56, "pa": None},
    "ca": {"success_rate": 0.80, "aec": 1.15, "pa": None},
    "ics": {"success_rate": 0.88, "aec": 0.24, "pa": 0.802},
}
"""The paper's table (50 Monte Carlo runs, one scenario; see ``shared/DESIGN.md``)."""

METHOD_LABELS = {
    "straight": "Straight line",
    "random": "Random",
    "pso": "PSO",
    "gt": "Game theory",
    "ddqn": "Standard DDQN",
    "ca": "CA-DDQN (no intent)",
    "ics": "ICS-RL",
}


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
    scenarios: tuple[str, ...] = ("static", "dynamic")
    """Scenario names (``icsrl_mav.scenario.SCENARIOS``)."""
    progress: bool = True
    """Show progress bars."""
    jobs: int = 1
    """Worker processes; each runs whole (scenario, method) pairs, so results do not depend on it."""
    command: str = ""
    """The command line that reproduces the report, printed under each figure."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"ReportConfig: episodes must be >= 1, got {self.episodes}")
        if not self.scenarios:
            raise ConfigError("ReportConfig: need at least one scenario")
        if self.jobs < 1:
            raise ConfigError(f"ReportConfig: jobs must be >= 1, got {self.jobs}")

    @property
    def markdown_path(self) -> Path:
        return self.out_dir.parent / f"{self.out_dir.name}.md"

    def reproduce(self) -> str:
        if self.command:
            return self.command
        text = f"icsrl report --episodes {self.episodes} --seed {self.seed} --out {self.out_dir}"
        if self.methods is not None:
            text += " --methods " + " ".join(self.methods)
        if tuple(self.scenarios) != ("static", "dynamic"):
            text += " --scenarios " + " ".join(self.scenarios)
        return text


@dataclass
class MethodRun:
    """One (scenario, method) evaluation."""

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
    """Methods that are registered and importable but could not be built here, with the reason
    (e.g. a learned method without its checkpoint)."""


def _average_intent(parts: list[dict[str, Any]]) -> dict[str, float] | None:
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


def evaluate_method(method: str, config: ScenarioConfig, episodes: int, seed: int, progress: bool) -> MethodRun:
    """``run_episodes`` of one method, recording episode 0 and collecting intent metrics if offered."""
    policies: list[Policy] = []

    def factory(cfg: ScenarioConfig, policy_seed: int) -> Policy:
        if policies and hasattr(policies[-1], "intent_metrics"):
            intent_parts.append(dict(policies[-1].intent_metrics()))  # type: ignore[attr-defined]
        policy = make_policy(method, cfg, seed=policy_seed)
        policies.append(policy)
        return policy

    intent_parts: list[dict[str, Any]] = []
    result = run_episodes(factory, config, episodes, seed, record=1, progress=progress)
    if policies and hasattr(policies[-1], "intent_metrics"):
        intent_parts.append(dict(policies[-1].intent_metrics()))  # type: ignore[attr-defined]
    summary = {"method": method, "scenario": config.name, "seed": seed, **result.summary()}
    summary["scenario_digest"] = config.digest()
    intent = _average_intent(intent_parts)
    if intent is not None:
        summary["intent"] = intent
    return MethodRun(
        summary=summary,
        returns=result.returns,
        trajectory=result.trajectories[0] if result.trajectories else None,
        intent=intent,
    )


def _unbuildable(method: str, scenarios: dict[str, ScenarioConfig]) -> str | None:
    """Why ``method`` cannot be built for these scenarios (None if it can)."""
    for config in scenarios.values():
        try:
            make_policy(method, config, seed=0)
        except IcsrlError as exc:
            return f"{type(exc).__name__}: {exc}"
    return None


def build_report(config: ReportConfig, log: Callable[[str], None] = print) -> Report:
    """Run every (scenario, method) and write the table, figures and JSON."""
    from tqdm import tqdm

    methods = list(config.methods) if config.methods is not None else available_methods()
    scenarios = {name: get_scenario(name) for name in config.scenarios}
    report = Report(config)
    if config.methods is None:  # every available one: leave out those that cannot be built here
        for method in list(methods):
            reason = _unbuildable(method, scenarios)
            if reason is not None:
                report.skipped[method] = reason
                methods.remove(method)
                log(f"skipping {method}: {reason}")
    if not methods:
        raise ConfigError("report: no method is available")
    pairs = [(s, m) for s in scenarios for m in methods]
    bar = tqdm(total=len(pairs), desc="report", unit="run", disable=not config.progress)

    def record(scenario: str, method: str, run: MethodRun) -> None:
        report.runs.setdefault(scenario, {})[method] = run
        s = run.summary
        bar.update(1)
        log(
            f"{scenario:8s} {method:9s} SR {100 * s['success_rate']:5.1f}%  AEC {s['aec']:.2f}  "
            f"{s['decision_time_ms_per_step']:.3f} ms/step"
        )

    if config.jobs == 1:
        for scenario, method in pairs:
            bar.set_postfix_str(f"{scenario}/{method}")
            run = evaluate_method(method, scenarios[scenario], config.episodes, config.seed, config.progress)
            record(scenario, method, run)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=config.jobs) as pool:
            futures = {
                pair: pool.submit(evaluate_method, pair[1], scenarios[pair[0]], config.episodes, config.seed, False)
                for pair in pairs
            }
            for (scenario, method), future in futures.items():
                record(scenario, method, future.result())
    bar.close()
    # Table order: scenarios as asked, methods in registry order, whatever finished first.
    report.runs = {s: {m: report.runs[s][m] for m in methods} for s in scenarios}
    config.out_dir.mkdir(parents=True, exist_ok=True)
    report.files = [
        write_boxplot(report, config.out_dir / "returns_boxplot.png"),
        write_gallery(report, scenarios, config.out_dir / "trajectory_gallery.png"),
        write_json(report, config.out_dir / "results.json"),
    ]
    report.files.insert(0, write_markdown(report, config.markdown_path))
    return report


# ----------------------------------------------------------------------------------------
# outputs
# ----------------------------------------------------------------------------------------
def _label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}%"


def _num(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _pa(run: MethodRun) -> float | None:
    if run.intent is None:
        return None
    return run.intent.get("pa")


def write_json(report: Report, path: Path) -> Path:
    cfg = report.config
    data = {
        "command": cfg.reproduce(),
        "episodes": cfg.episodes,
        "seed": cfg.seed,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "paper": PAPER_RESULTS,
        "skipped": report.skipped,
        "scenarios": {
            scenario: {
                method: {**run.summary, "returns": [round(float(r), 4) for r in run.returns]}
                for method, run in runs.items()
            }
            for scenario, runs in report.runs.items()
        },
    }
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def markdown_table(runs: dict[str, MethodRun]) -> str:
    """One scenario's table: our numbers beside the paper's."""
    head = (
        "| method | SR (95% CI) | AEC | exposure time (s) | time to target (s) | PA | decision (ms/step) "
        "| paper SR | paper AEC | paper PA |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    )
    rows = [head]
    for method, run in runs.items():
        s = run.summary
        lo, hi = s["success_rate_ci95"]
        paper = PAPER_RESULTS.get(method, {})
        rows.append(
            f"| {_label(method)} (`{method}`) | {_pct(s['success_rate'])} ({100 * lo:.1f}-{100 * hi:.1f}) "
            f"| {_num(s['aec'], '.2f')} | {_num(s['exposure_time_s_mean'], '.1f')} "
            f"| {_num(s['time_to_target_s_mean'], '.1f')} | {_pct(_pa(run))} "
            f"| {_num(s['decision_time_ms_per_step'], '.3f')} "
            f"| {_pct(paper.get('success_rate'))} | {_num(paper.get('aec'), '.2f')} | {_pct(paper.get('pa'))} |"
        )
    return "\n".join(rows)


def failure_table(runs: dict[str, MethodRun]) -> str:
    reasons = sorted({r for run in runs.values() for r in run.summary["failures"]})
    if not reasons:
        return "No failures."
    rows = ["| method | " + " | ".join(reasons) + " |", "| --- |" + " --- |" * len(reasons)]
    for method, run in runs.items():
        f = run.summary["failures"]
        rows.append(f"| `{method}` | " + " | ".join(str(f.get(r, 0)) for r in reasons) + " |")
    return "\n".join(rows)


def write_markdown(report: Report, path: Path) -> Path:
    cfg = report.config
    rel = Path(cfg.out_dir.name)
    lines = [
        "# Results: every method on both scenarios",
        "",
        f"Generated by `{cfg.reproduce()}`: {cfg.episodes} episodes per method and scenario, seed {cfg.seed}; "
        "every method meets exactly the same start, target and patrol layouts (see `icsrl_mav/evaluate.py`).",
        "",
        "SR: share of episodes reaching the target zone, with the Wilson 95% interval. AEC: mean number of "
        "exposure events (entries into some hostile's detection radius) per episode. Exposure time: mean seconds "
        "inside some detection radius per episode. Time to target: mean over successful episodes. PA: intent "
        "prediction accuracy (methods with an intent model only). Decision time: mean policy wall time per "
        "world and decision step, measured in batches of 100 worlds on this machine "
        f"(Python {platform.python_version()}, CPU shared with other work, so indicative only). The paper's "
        "numbers come from 50 Monte Carlo runs of its own simulator (`shared/DESIGN.md`): compare trends, "
        "not digits, since its scenario parameters are only partly published.",
        "",
    ]
    if report.skipped:
        lines += ["Registered methods that could not be built here, so are not in the tables:", ""]
        lines += [f"- `{m}`: {reason}" for m, reason in report.skipped.items()] + [""]
    for scenario, runs in report.runs.items():
        lines += [f"## Scenario `{scenario}`", "", markdown_table(runs), "", "Failure reasons (episodes):", ""]
        lines += [failure_table(runs), ""]
    lines += [
        "## Episode returns",
        "",
        f"![episode returns]({rel}/returns_boxplot.png)",
        "",
        f"Return per episode under the default reward weights (`RewardWeights()`). Reproduce: `{cfg.reproduce()}`.",
        "",
        "## Trajectory gallery",
        "",
        f"![trajectory gallery]({rel}/trajectory_gallery.png)",
        "",
        "The first episode of the seed under every method (same layout for all). Blue: friendly track (dot: start, "
        "cross: end, coloured by outcome). Orange: hostile tracks, dotted patrol loops, detection circles "
        "(1.5 km) and shaded attack discs (0.8 km) around each hostile's final position. Green: target zone "
        f"(dashed: where it was first, if it moved). Reproduce: `{cfg.reproduce()}`.",
        "",
        "Raw numbers, including every episode's return: " + f"[`{rel}/results.json`]({rel}/results.json).",
        "",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


def _figure_footer(fig: Any, report: Report) -> None:
    fig.text(0.5, 0.005, f"reproduce: {report.config.reproduce()}", ha="center", va="bottom", fontsize=8, color="0.3")


def write_boxplot(report: Report, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = list(report.runs)
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.5 * len(scenarios), 4.5), squeeze=False, sharey=True)
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        runs = report.runs[scenario]
        ax.boxplot([run.returns for run in runs.values()], showmeans=True)
        ax.set_xticks(range(1, len(runs) + 1), [_label(m) for m in runs], rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{scenario} ({report.config.episodes} episodes, seed {report.config.seed})", fontsize=10)
        ax.set_ylabel("episode return")
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    _figure_footer(fig, report)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_gallery(report: Report, scenarios: dict[str, ScenarioConfig], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icsrl_mav.plotting import draw_trajectory

    names = list(report.runs)
    methods = list(dict.fromkeys(m for runs in report.runs.values() for m in runs))
    fig, axes = plt.subplots(len(names), len(methods), figsize=(3.3 * len(methods), 3.5 * len(names)), squeeze=False)
    for i, scenario in enumerate(names):
        for j, method in enumerate(methods):
            ax = axes[i, j]
            run = report.runs[scenario].get(method)
            if run is None or run.trajectory is None:
                ax.set_axis_off()
                continue
            draw_trajectory(ax, run.trajectory, scenarios[scenario], title=f"{scenario} / {_label(method)}")
            ax.tick_params(labelsize=6)
            ax.xaxis.label.set_size(7)
            ax.yaxis.label.set_size(7)
    fig.suptitle(f"Episode 0 of seed {report.config.seed} under every method", fontsize=11)
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    _figure_footer(fig, report)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
