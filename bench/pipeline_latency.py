"""Latency of one live decision: ``DecisionPipeline.decide`` (N = 1) per method, p50 / p99, and its stages.

The inputs are those of a real episode: a ``World`` (static scenario) is flown by the method
in-process and, at each step, the pipeline gets what a vehicle would report (own state,
hostiles by ICAO, mission state); the time of ``decide`` (building the DecisionInput, slots,
``Method.decide``, the record) is measured. The issue's target for the whole pipeline is
p99 <= 0.5 ms; pso and gt plan by search and are far slower by design.

Two clocks per decision: ``wall`` (``perf_counter``, what the vehicle waits) and ``cpu``
(``thread_time``, the CPU this thread used: it leaves out the time the process waited for a core,
so on a shared machine it shows the code's own cost; hyper-threads and caches shared with other
jobs still inflate it). The load average before and after the run is printed and stored.

For the learned methods a second, instrumented pass (same inputs) times the stages of each
decision (each wrapped in a ``thread_time`` lap; the laps add about 1 us each):

- ``build_input``: the pipeline's DecisionInput from the reports (slots, scale, validation);
- ``tracker``: ``BatchTracker.update`` (Kalman predict + update of the 5 slots);
- ``history``: ``HistoryRing.push`` (and ``windows``);
- ``lstm``: ``IntentPredictor.positions`` (features, ``torch.lstm`` on the full windows, decoding;
  only decisions with a full window run it, the ``n`` column says how many);
- ``encode``: ``ObservationLayout.encode`` (once per distinct expert layout);
- ``experts``: the expert networks' forward passes;
- ``switch``: the max-advantage rule; ``rest``: the whole decision minus the stages above
  (the intent stage's own bookkeeping, prediction scoring, the Decision and the record).

Torch runs on one thread (``--torch-threads``, as every ``icsrl`` command does by default).

``--best-of R`` flies the same episodes R times and adds each decision's least CPU time over them
(p50 / p99 of those): on a machine shared with other jobs that is the figure to compare code by.

Usage: ``python bench/pipeline_latency.py [--methods straight,pso,gt,ddqn,ics] [--steps 600]
[--best-of 5] [--json bench/results/pipeline_latency.json]``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _timing import percentiles, write_json

from icsrl_mav.methods import METHODS, make_method
from icsrl_mav.pipeline import DecisionPipeline, HostileMeasurement, MissionState, OwnState, PipelineConfig
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import World

ICAO_BASE = 0xC1C500
WARM_UP = 5
"""The first decisions warm caches (torch, numpy) and are not counted."""


def reports(world: World, origin: np.ndarray, t_s: float) -> tuple[OwnState, list[HostileMeasurement], MissionState]:
    x = world.decision_input()
    p, v = x.pos_m[0] - origin, x.vel_m_s[0]
    own = OwnState(t_s, float(p[0]), float(p[1]), float(v[0]), float(v[1]), float(x.heading_rad[0]))
    hostiles = [
        HostileMeasurement(
            ICAO_BASE + int(k),
            t_s,
            *(float(c) for c in x.hostile_pos_m[0, k] - origin),
            *map(float, x.hostile_vel_m_s[0, k]),
        )
        for k in np.flatnonzero(x.hostile_valid[0])
    ]
    tgt = x.target_m[0] - origin
    return own, hostiles, MissionState(float(tgt[0]), float(tgt[1]), float(x.t_s[0]), float(x.attack_time_s[0]))


def fly(method: str, steps: int, seed: int, each: Callable[[Callable[[], Any]], Any]) -> int:
    """Fly episodes of ``method`` through a fresh pipeline until ``steps`` decisions; ``each(call)``
    runs (and times) one ``decide``. Returns the decisions that had hostile reports."""
    config = get_scenario("static")
    decisions = hostile_steps = episode = 0
    while decisions < steps:
        world = World(config, n=1, seed=np.random.SeedSequence([seed, episode]))
        origin = world.pos[0].copy()
        pipeline = DecisionPipeline(
            PipelineConfig(config, (float(origin[0]), float(origin[1])), icao_base=ICAO_BASE),
            make_method(method, config, seed=seed + episode),
        )
        pipeline.start(0.0)
        step = 0
        while not world.done[0] and decisions < steps:
            own, hostiles, mission = reports(world, origin, float(step))
            record = each(lambda: pipeline.decide(float(step), own, hostiles, mission))  # noqa: B023
            hostile_steps += bool(hostiles)
            world.step(record.decision.command)
            step += 1
            decisions += 1
        episode += 1
    return hostile_steps


def summary(samples_s: list[float]) -> dict[str, float]:
    stats = percentiles(samples_s[WARM_UP:], "ms")
    return {key: round(stats[key], 4) for key in ("p50_ms", "p99_ms", "max_ms")}


def measure(method: str, steps: int, seed: int, best_of: int = 1) -> dict[str, Any]:
    """Wall and CPU time of each ``decide``; with ``best_of`` R > 1 the same episodes are flown R
    times more (the inputs and decisions are deterministic) and ``cpu_best_of`` summarises each
    decision's smallest CPU time over them: the code's cost with the shared machine's noise
    mostly removed."""
    wall: list[float] = []
    cpu: list[float] = []

    def timed(call: Callable[[], Any]) -> Any:
        w0, c0 = time.perf_counter(), time.thread_time()
        out = call()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        return out

    hostile_steps = fly(method, steps, seed, timed)
    out = {"decisions": len(wall) - WARM_UP, "with_hostiles": hostile_steps, **summary(wall), "cpu": summary(cpu)}
    if best_of > 1:
        runs = [cpu]
        for _ in range(best_of - 1):
            again: list[float] = []

            def timed_again(call: Callable[[], Any], _into: list[float] = again) -> Any:
                c0 = time.thread_time()
                result = call()
                _into.append(time.thread_time() - c0)
                return result

            fly(method, steps, seed, timed_again)
            runs.append(again)
        out["cpu_best_of"] = {"runs": best_of, **summary(list(np.min(np.array(runs), axis=0)))}
    return out


# --------------------------------------------------------------------------------------------
# stages (instrumented pass)
# --------------------------------------------------------------------------------------------
def _stage_targets() -> list[tuple[str, Any, str]]:
    """(stage, owner, attribute) of every function timed as a stage; absent ones are skipped."""
    from icsrl_mav.agents import ensemble
    from icsrl_mav.intent.history import HistoryRing
    from icsrl_mav.intent.predictor import IntentPredictor
    from icsrl_mav.observation import ObservationLayout
    from icsrl_mav.tracking import BatchTracker

    targets = [
        ("build_input", DecisionPipeline, "build_input"),
        ("tracker", BatchTracker, "update"),
        ("history", HistoryRing, "push"),
        ("history", HistoryRing, "windows"),
        ("lstm", IntentPredictor, "positions"),
        ("encode", ObservationLayout, "encode"),
        ("experts", ensemble, "acting_outputs"),  # this revision's acting path
        ("experts", ensemble, "expert_outputs"),  # earlier revisions'
        ("switch", ensemble, "switch"),
    ]
    return [t for t in targets if hasattr(t[1], t[2])]


@contextmanager
def stage_laps(current: list[dict[str, float]]) -> Iterator[None]:
    """Wrap each stage function so that its CPU time is added to ``current[0][stage]`` (the decision
    being timed); unwrap after."""
    saved = []
    for stage, owner, name in _stage_targets():
        original = owner.__dict__[name]
        saved.append((owner, name, original))

        def lapped(*args: Any, _f: Any = original, _stage: str = stage, **kwargs: Any) -> Any:
            t0 = time.thread_time()
            try:
                return _f(*args, **kwargs)
            finally:
                laps = current[0]
                laps[_stage] = laps.get(_stage, 0.0) + time.thread_time() - t0

        setattr(owner, name, lapped)
    try:
        yield
    finally:
        for owner, name, original in saved:
            setattr(owner, name, original)


def measure_stages(method: str, steps: int, seed: int) -> dict[str, dict[str, float]]:
    """Per stage: p50 / p99 of its CPU time per decision (over decisions that ran it), and ``n``."""
    per_decision: list[dict[str, float]] = []
    current: list[dict[str, float]] = [{}]

    def timed(call: Callable[[], Any]) -> Any:
        laps: dict[str, float] = {}
        current[0] = laps
        c0 = time.thread_time()
        out = call()
        total = time.thread_time() - c0
        laps["rest"] = total - sum(laps.values())
        laps["total"] = total
        per_decision.append(laps)
        return out

    with stage_laps(current):
        fly(method, steps, seed, timed)
    rows = per_decision[WARM_UP:]
    names = ["build_input", "tracker", "history", "lstm", "encode", "experts", "switch", "rest", "total"]
    out = {}
    for name in names:
        samples_s = [r[name] for r in rows if name in r]
        if samples_s:
            stats = percentiles(samples_s, "us")
            out[name] = {"p50_us": round(stats["p50_us"], 1), "p99_us": round(stats["p99_us"], 1), "n": stats["n"]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--methods", default="straight,pso,gt,ddqn,ics")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=600, help="timed decisions per method (default 600)")
    ap.add_argument(
        "--best-of",
        type=int,
        default=1,
        metavar="R",
        help="also fly the same episodes R - 1 times more and report each decision's least CPU time (default 1)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-stages", action="store_true", help="skip the instrumented pass of the learned methods")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.torch_threads)
    load_before = [round(v, 2) for v in os.getloadavg()]
    print(f"DecisionPipeline.decide, N = 1, torch threads {args.torch_threads}; load average {load_before}")
    best = f"   {'best-of-' + str(args.best_of) + ' cpu p50':>17s} {'p99':>8s}" if args.best_of > 1 else ""
    print(f"{'method':9s} {'wall p50':>9s} {'p99':>8s} {'max':>8s}   {'cpu p50':>8s} {'p99':>8s}{best}   (ms)")
    rows: dict[str, Any] = {}
    stages: dict[str, Any] = {}
    for name in args.methods.split(","):
        if METHODS[name].unavailable() is not None:
            print(f"{name:9s} skipped: {METHODS[name].unavailable()}")
            continue
        rows[name] = r = measure(name, args.steps, args.seed, args.best_of)
        b = r.get("cpu_best_of")
        best_cols = f"   {b['p50_ms']:17.3f} {b['p99_ms']:8.3f}" if b else ""
        print(
            f"{name:9s} {r['p50_ms']:9.3f} {r['p99_ms']:8.3f} {r['max_ms']:8.3f}   "
            f"{r['cpu']['p50_ms']:8.3f} {r['cpu']['p99_ms']:8.3f}{best_cols}   "
            f"({r['decisions']} decisions, {r['with_hostiles']} with hostiles)"
        )
    for name in rows:
        if name in ("ddqn", "ca", "ics") and not args.no_stages:
            stages[name] = measure_stages(name, args.steps, args.seed)
    for name, table in stages.items():
        print(f"\n{name}: CPU time per decision by stage (instrumented pass, same inputs)")
        print(f"  {'stage':12s} {'p50 (us)':>9s} {'p99 (us)':>9s} {'decisions':>10s}")
        for stage, s in table.items():
            print(f"  {stage:12s} {s['p50_us']:9.1f} {s['p99_us']:9.1f} {s['n']:10d}")
    load_after = [round(v, 2) for v in os.getloadavg()]
    print(f"\nload average after: {load_after} (target: whole pipeline wall p99 <= 0.5 ms on an idle core)")
    write_json(
        args.json,
        {
            "methods": rows,
            "stages_cpu_us": stages,
            "torch_threads": args.torch_threads,
            "load_average_before": load_before,
            "command": f"python bench/pipeline_latency.py --methods {args.methods} --steps {args.steps}"
            + (f" --best-of {args.best_of}" if args.best_of > 1 else ""),
        },
    )


if __name__ == "__main__":
    main()
