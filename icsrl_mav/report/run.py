"""Running the report's cells: every (scenario, method) with the same seeds, serially or in a pool.

A method that also predicts hostile intent reports PA by providing ``intent_metrics() -> dict``
(keys such as ``pa``, ``ade_m``, ``fde_m``, and optionally ``episodes``/``predictions`` for
weighting); the report averages it over the evaluation batches.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from typing import TYPE_CHECKING, Any

from icsrl_mav.errors import CheckpointError, ConfigError
from icsrl_mav.evaluate import EvaluationResult, merge_results, run_episodes
from icsrl_mav.methods import METHODS, Method, available_methods, make_method
from icsrl_mav.report.data import MethodRun, Report, ReportConfig, average_intent
from icsrl_mav.report.render import write_boxplot, write_gallery, write_json, write_markdown
from icsrl_mav.scenario import ScenarioConfig, get_scenario

if TYPE_CHECKING:
    from icsrl_mav.scale import RayConfig


def evaluate_method(method: str, config: ScenarioConfig, episodes: int, seed: int, progress: bool) -> MethodRun:
    """``run_episodes`` of one method, recording episode 0 and collecting intent metrics if offered."""
    result, intent_parts = evaluate_batches(method, config, episodes, seed, progress)
    return method_run(method, config, seed, result, intent_parts)


def evaluate_batches(
    method: str,
    config: ScenarioConfig,
    episodes: int,
    seed: int,
    progress: bool,
    batches: Collection[int] | None = None,
) -> tuple[EvaluationResult, list[dict[str, Any]]]:
    """The cell's evaluation (only ``batches``, if given) and the intent metrics of each batch's method.

    Episode 0 is recorded where batch 0 runs; so the batches of a cell run apart and joined in order
    (:func:`icsrl_mav.evaluate.merge_results`, the parts concatenated) give exactly the whole run.
    """
    built: list[Method] = []
    intent_parts: list[dict[str, Any]] = []

    def collect_intent() -> None:
        if built and hasattr(built[-1], "intent_metrics"):
            intent_parts.append(dict(built[-1].intent_metrics()))  # type: ignore[attr-defined]

    def factory(cfg: ScenarioConfig, method_seed: int) -> Method:
        collect_intent()
        built.append(make_method(method, cfg, seed=method_seed))
        return built[-1]

    record = 1 if batches is None or 0 in batches else 0
    result = run_episodes(factory, config, episodes, seed, record=record, progress=progress, batches=batches)
    collect_intent()
    return result, intent_parts


def method_run(
    method: str, config: ScenarioConfig, seed: int, result: EvaluationResult, intent_parts: list[dict[str, Any]]
) -> MethodRun:
    """The cell's summary, returns, first trajectory and averaged intent metrics."""
    summary = {"method": method, "scenario": config.name, "seed": seed, **result.summary()}
    summary["scenario_digest"] = config.digest()
    intent = average_intent(intent_parts)
    if intent is not None:
        summary["intent"] = intent
    return MethodRun(
        summary=summary,
        returns=result.returns,
        trajectory=result.trajectories[0] if result.trajectories else None,
        intent=intent,
    )


def _evaluate_cell(method: str, config: ScenarioConfig, episodes: int, seed: int, progress: bool) -> MethodRun | str:
    """The cell's run, or why it has none: a learned method without a policy for this scenario."""
    try:
        return evaluate_method(method, config, episodes, seed, progress)
    except CheckpointError as exc:
        return f"CheckpointError: {exc}"


def run_cells(
    config: ReportConfig,
    methods: list[str],
    scenarios: dict[str, ScenarioConfig],
    on_done: Callable[[str, str, MethodRun | str], None],
) -> dict[str, dict[str, MethodRun | str]]:
    """Evaluate every (scenario, method) cell; ``cells[scenario][method]`` in the order asked for:
    the run, or the reason the cell could not be run."""
    cells = [(s, m) for s in scenarios for m in methods]
    runs: dict[str, dict[str, MethodRun | str]] = {}
    if config.ray is not None:
        from icsrl_mav.scale import RayConfig

        cluster = RayConfig(config.ray)
        return run_cells_on_ray(
            cluster, config.episodes, config.seed, methods, scenarios, on_done, progress=config.progress
        )
    if config.jobs == 1:
        for scenario, method in cells:
            run = _evaluate_cell(method, scenarios[scenario], config.episodes, config.seed, config.progress)
            runs.setdefault(scenario, {})[method] = run
            on_done(scenario, method, run)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=config.jobs) as pool:
            futures = {
                cell: pool.submit(_evaluate_cell, cell[1], scenarios[cell[0]], config.episodes, config.seed, False)
                for cell in cells
            }
            for (scenario, method), future in futures.items():
                runs.setdefault(scenario, {})[method] = future.result()
                on_done(scenario, method, runs[scenario][method])
    return {s: {m: runs[s][m] for m in methods} for s in scenarios}


def _report_batch(method: str, config: Any, episodes: int, seed: int, batch: int) -> Any:
    """One Ray task of :func:`run_cells_on_ray`: a batch of one cell and the intent metrics of its method."""
    try:
        return evaluate_batches(method, config, episodes, seed, progress=False, batches={batch})
    except CheckpointError as exc:  # as a local run: the cell is skipped with the reason
        return f"CheckpointError: {exc}"


def run_cells_on_ray(
    ray_config: RayConfig,
    episodes: int,
    seed: int,
    methods: Sequence[str],
    scenarios: dict[str, Any],
    on_done: Callable[[str, str, Any], None],
    *,
    progress: bool = True,
) -> dict[str, dict[str, Any]]:
    """The report's cells, one Ray task per cell and batch; ``cells[scenario][method]`` as
    :func:`run_cells` gives them (``on_done`` called in cell order)."""
    from icsrl_mav.scale import batch_count, ray_session, run_tasks

    cells = [(s, m) for s in scenarios for m in methods]
    n_batches = batch_count(episodes)
    calls = [(m, scenarios[s], episodes, seed, b) for s, m in cells for b in range(n_batches)]
    runs: dict[str, dict[str, Any]] = {}
    parts: list[Any] = []  # the finished batches of the cell in turn

    def on_ready(i: int, part: Any) -> None:
        parts.append(part)
        if len(parts) < n_batches:
            return
        scenario, method = cells[i // n_batches]
        reason = next((p for p in parts if isinstance(p, str)), None)
        if reason is not None:
            run: Any = reason
        else:
            result = merge_results([p[0] for p in parts])
            run = method_run(method, scenarios[scenario], seed, result, [d for p in parts for d in p[1]])
        parts.clear()
        runs.setdefault(scenario, {})[method] = run
        on_done(scenario, method, run)

    with ray_session(ray_config) as ray:
        run_tasks(ray, _report_batch, calls, ray_config, progress=progress, desc="ray tasks", on_ready=on_ready)
    return {s: {m: runs[s][m] for m in methods} for s in scenarios}


def build_report(config: ReportConfig, log: Callable[[str], None] = print) -> Report:
    """Run every (scenario, method) cell and write the table, figures and JSON."""
    from tqdm import tqdm

    report = Report(config)
    if config.methods is not None:
        methods = list(config.methods)
        for name in methods:
            if name not in METHODS:
                raise ConfigError(f"report: unknown method {name!r}; choose from {list(METHODS)}")
    else:  # every registered one that can be built here; say why the others cannot
        methods = available_methods()
        for name, spec in METHODS.items():
            reason = spec.unavailable()
            if reason is not None:
                report.skipped[name] = reason
                log(f"skipping {name}: {reason}")
    if not methods:
        raise ConfigError("report: no method is available")
    scenarios = {name: get_scenario(name) for name in config.scenarios}
    bar = tqdm(total=len(scenarios) * len(methods), desc="report", unit="cell", disable=not config.progress)

    def on_done(scenario: str, method: str, run: MethodRun | str) -> None:
        bar.update(1)
        if isinstance(run, str):
            report.skipped[f"{method} on {scenario}"] = run
            log(f"{scenario:9s} {method:9s} skipped: {run}")
            return
        s = run.summary
        log(
            f"{scenario:9s} {method:9s} SR {100 * s['success_rate']:5.1f}%  AEC {s['aec']:.2f}  "
            f"{s['decision_time_ms_per_step']:.3f} ms/step"
        )

    cells = run_cells(config, methods, scenarios, on_done)
    report.runs = {s: {m: r for m, r in row.items() if isinstance(r, MethodRun)} for s, row in cells.items()}
    bar.close()
    config.out_dir.mkdir(parents=True, exist_ok=True)
    report.files = [
        write_markdown(report, config.markdown_path),
        write_boxplot(report, config.out_dir / "returns_boxplot.png"),
        write_gallery(report, scenarios, config.out_dir / "trajectory_gallery.png"),
        write_json(report, config.out_dir / "results.json"),
    ]
    return report
