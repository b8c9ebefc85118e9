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
- ``experts``: the expert networks' forward passes (``StackedDuelingForward``, all experts at once);
- ``switch``: the max-advantage rule; ``rest``: the whole decision minus the stages above
  (the intent stage's own bookkeeping, prediction scoring, the Decision and the record).

For an intent method the table also gives each stage's p50 / p99 over the decisions that ran the
LSTM only (``lstm_p50_us`` / ``lstm_p99_us`` in the JSON): those set its p99.

Torch runs on one thread (``--torch-threads``, as every ``icsrl`` command does by default).

``--best-of R`` flies the same episodes R times and adds each decision's least CPU time over them
(p50 / p99 of those): on a machine shared with other jobs that is the figure to compare code by.

``--gap-ms G`` sleeps G ms before each decision (the instrumented pass stays back to back). Back to
back, a decision finds the caches as the previous decision and one world step left them; in
``icsrl fly`` the process idles between setpoints (20 Hz) and decides once a second, and after an
idle core the first touches of the code and data miss the caches: that is what a decision costs
in flight.

``--intent-model DIR`` (repeatable) builds the methods that use intent (ics) with that intent
model instead of the shipped ``policies/intent`` (the experts stay the shipped ones); with several,
each gets its own row (``ics@DIR``), measured one after the other in the same run. A model's window
L sets when its LSTM starts to run (after L steps of a track), so the instrumented pass also splits
the best-of CPU times into the decisions that ran the LSTM and those that did not.

Usage: ``python bench/pipeline_latency.py [--methods straight,pso,gt,ddqn,ics] [--steps 600]
[--best-of 5] [--intent-model DIR ...] [--json bench/results/pipeline_latency.json]``.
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
from icsrl_mav.scenario import ScenarioConfig, get_scenario
from icsrl_mav.world import World

ICAO_BASE = 0xC1C500
INTENT_METHODS = ("ics",)
"""The methods whose policy runs the intent stage (``--intent-model`` applies to them)."""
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


def build_method(method: str, config: ScenarioConfig, seed: int, intent_model: Path | None = None) -> Any:
    """``make_method(method, config, seed)``; with ``intent_model``, a learned ensemble that uses
    intent is built from its shipped policy with that intent model's stage instead."""
    if intent_model is None:
        return make_method(method, config, seed=seed)
    from icsrl_mav.agents.ensemble import load_ensemble, load_intent_stage_factory
    from icsrl_mav.methods import REPO_ROOT

    factory = load_intent_stage_factory(config, intent_model)
    return load_ensemble(REPO_ROOT / "policies" / method, config, intent_stage_factory=factory)


def fly(
    method: str,
    steps: int,
    seed: int,
    each: Callable[[Callable[[], Any]], Any],
    intent_model: Path | None = None,
    gap_s: float = 0.0,
) -> int:
    """Fly episodes of ``method`` through a fresh pipeline until ``steps`` decisions; ``each(call)``
    runs (and times) one ``decide``, after a sleep of ``gap_s`` (0: back to back). Returns the
    decisions that had hostile reports."""
    config = get_scenario("static")
    decisions = hostile_steps = episode = 0
    while decisions < steps:
        world = World(config, n=1, seed=np.random.SeedSequence([seed, episode]))
        origin = world.pos[0].copy()
        pipeline = DecisionPipeline(
            PipelineConfig(config, (float(origin[0]), float(origin[1])), icao_base=ICAO_BASE),
            build_method(method, config, seed + episode, intent_model),
        )
        pipeline.start(0.0)
        step = 0
        while not world.done[0] and decisions < steps:
            own, hostiles, mission = reports(world, origin, float(step))
            if gap_s:
                time.sleep(gap_s)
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


def measure(
    method: str, steps: int, seed: int, best_of: int = 1, intent_model: Path | None = None, gap_s: float = 0.0
) -> tuple[dict[str, Any], np.ndarray]:
    """Wall and CPU time of each ``decide``; with ``best_of`` R > 1 the same episodes are flown R
    times more (the inputs and decisions are deterministic) and ``cpu_best_of`` summarises each
    decision's smallest CPU time over them: the code's cost with the shared machine's noise
    mostly removed. Also returns each decision's (least, with ``best_of``) CPU time in seconds."""
    wall: list[float] = []
    cpu: list[float] = []

    def timed(call: Callable[[], Any]) -> Any:
        w0, c0 = time.perf_counter(), time.thread_time()
        out = call()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        return out

    hostile_steps = fly(method, steps, seed, timed, intent_model, gap_s)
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

            fly(method, steps, seed, timed_again, intent_model, gap_s)
            runs.append(again)
        least = np.min(np.array(runs), axis=0)
        out["cpu_best_of"] = {"runs": best_of, **summary(list(least))}
        return out, least
    return out, np.array(cpu)


# --------------------------------------------------------------------------------------------
# stages (instrumented pass)
# --------------------------------------------------------------------------------------------
def _stage_targets() -> list[tuple[str, Any, str]]:
    """(stage, owner, attribute) of every function timed as a stage; absent ones are skipped."""
    from icsrl_mav.agents import ensemble, network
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
        ("experts", network.StackedDuelingForward, "__call__"),  # this revision's acting path
        ("experts", ensemble, "acting_outputs"),  # networks that do not stack, and earlier revisions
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


def measure_stages(
    method: str, steps: int, seed: int, intent_model: Path | None = None
) -> tuple[dict[str, dict[str, float]], np.ndarray]:
    """Per stage: p50 / p99 of its CPU time per decision (over decisions that ran it), and ``n``;
    and, per decision (warm-up included), whether it ran the LSTM."""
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
        fly(method, steps, seed, timed, intent_model)
    rows = per_decision[WARM_UP:]
    names = ["build_input", "tracker", "history", "lstm", "encode", "experts", "switch", "rest", "total"]
    out: dict[str, dict[str, float]] = {}
    for name in names:
        samples_s = [r[name] for r in rows if name in r]
        if samples_s:
            stats = percentiles(samples_s, "us")
            out[name] = {"p50_us": round(stats["p50_us"], 1), "p99_us": round(stats["p99_us"], 1), "n": stats["n"]}
            # The same stage on the decisions that ran the LSTM only (those set an intent method's p99).
            on_lstm = [r[name] for r in rows if name in r and "lstm" in r]
            if on_lstm and len(on_lstm) < len(samples_s):
                lstm_stats = percentiles(on_lstm, "us")
                out[name]["lstm_p50_us"] = round(lstm_stats["p50_us"], 1)
                out[name]["lstm_p99_us"] = round(lstm_stats["p99_us"], 1)
    return out, np.array(["lstm" in r for r in per_decision])


def split_by_lstm(cpu_s: np.ndarray, ran_lstm: np.ndarray) -> dict[str, Any]:
    """p50 / p99 / max (ms) and count of the timed decisions that ran the LSTM and of those that did not."""
    cpu_s, ran_lstm = cpu_s[WARM_UP:], ran_lstm[WARM_UP:]
    out = {}
    for key, mask in (("with_lstm", ran_lstm), ("without_lstm", ~ran_lstm)):
        if mask.any():
            stats = percentiles(list(cpu_s[mask]), "ms")
            out[key] = {"n": int(mask.sum()), **{k: round(stats[k], 4) for k in ("p50_ms", "p99_ms", "max_ms")}}
        else:
            out[key] = {"n": 0}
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
    ap.add_argument(
        "--intent-model",
        type=Path,
        action="append",
        default=None,
        metavar="DIR",
        help="intent model for the methods that use intent (default: the shipped policies/intent); repeat to "
        "measure several, one row each",
    )
    ap.add_argument(
        "--gap-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="sleep this long before each decision, as a live loop idles between them (default 0: back to back; "
        "icsrl fly wakes at least every 50 ms to stream setpoints, so 50 is the longest idle a decision meets there)",
    )
    ap.add_argument("--no-stages", action="store_true", help="skip the instrumented pass of the learned methods")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.torch_threads)
    load_before = [round(v, 2) for v in os.getloadavg()]
    gap = f", {args.gap_ms:g} ms idle before each decision" if args.gap_ms else ""
    print(f"DecisionPipeline.decide, N = 1, torch threads {args.torch_threads}{gap}; load average {load_before}")
    best = f"   {'best-of-' + str(args.best_of) + ' cpu p50':>17s} {'p99':>8s}" if args.best_of > 1 else ""
    print(f"{'method':9s} {'wall p50':>9s} {'p99':>8s} {'max':>8s}   {'cpu p50':>8s} {'p99':>8s}{best}   (ms)")
    rows: dict[str, Any] = {}
    stages: dict[str, Any] = {}
    runs: dict[str, tuple[str, Path | None]] = {}  # row -> (method, intent model)
    for name in args.methods.split(","):
        if METHODS[name].unavailable() is not None:
            print(f"{name:9s} skipped: {METHODS[name].unavailable()}")
            continue
        if name in INTENT_METHODS and args.intent_model:
            many = len(args.intent_model) > 1
            runs.update({(f"{name}@{model}" if many else name): (name, model) for model in args.intent_model})
        else:
            runs[name] = (name, None)
    cpu_of: dict[str, np.ndarray] = {}
    for row, (name, model) in runs.items():
        r, cpu_of[row] = measure(name, args.steps, args.seed, args.best_of, model, args.gap_ms / 1e3)
        if model is not None:
            r["intent_model"] = str(model)
        rows[row] = r
        b = r.get("cpu_best_of")
        best_cols = f"   {b['p50_ms']:17.3f} {b['p99_ms']:8.3f}" if b else ""
        print(
            f"{row:9s} {r['p50_ms']:9.3f} {r['p99_ms']:8.3f} {r['max_ms']:8.3f}   "
            f"{r['cpu']['p50_ms']:8.3f} {r['cpu']['p99_ms']:8.3f}{best_cols}   "
            f"({r['decisions']} decisions, {r['with_hostiles']} with hostiles)"
        )
    for row, (name, model) in runs.items():
        if name in ("ddqn", "ca", "ics") and not args.no_stages:
            stages[row], ran_lstm = measure_stages(name, args.steps, args.seed, model)
            if name in INTENT_METHODS and len(ran_lstm) == len(cpu_of[row]):
                key = "cpu_best_of_by_lstm" if args.best_of > 1 else "cpu_by_lstm"
                rows[row][key] = split_by_lstm(cpu_of[row], ran_lstm)
    for row, table in stages.items():
        print(f"\n{row}: CPU time per decision by stage (instrumented pass, same inputs)")
        split_cols = any("lstm_p50_us" in s for s in table.values())
        extra = f"   {'LSTM decisions p50':>18s} {'p99':>7s}" if split_cols else ""
        print(f"  {'stage':12s} {'p50 (us)':>9s} {'p99 (us)':>9s} {'decisions':>10s}{extra}")
        for stage, s in table.items():
            cols = f"   {s['lstm_p50_us']:18.1f} {s['lstm_p99_us']:7.1f}" if "lstm_p50_us" in s else ""
            print(f"  {stage:12s} {s['p50_us']:9.1f} {s['p99_us']:9.1f} {s['n']:10d}{cols}")
        split = rows[row].get("cpu_best_of_by_lstm") or rows[row].get("cpu_by_lstm")
        if split:
            label = "best-of CPU" if "cpu_best_of_by_lstm" in rows[row] else "CPU"
            for key, s in split.items():
                if s["n"]:
                    what = f"{label} {key.replace('_', ' '):13s}"
                    print(f"  {what} p50 {s['p50_ms']:.3f} p99 {s['p99_ms']:.3f} ms ({s['n']} decisions)")
    load_after = [round(v, 2) for v in os.getloadavg()]
    print(f"\nload average after: {load_after} (target: whole pipeline wall p99 <= 0.5 ms on an idle core)")
    write_json(
        args.json,
        {
            "methods": rows,
            "stages_cpu_us": stages,
            "torch_threads": args.torch_threads,
            "gap_ms": args.gap_ms,
            "load_average_before": load_before,
            "command": f"python bench/pipeline_latency.py --methods {args.methods} --steps {args.steps}"
            + (f" --best-of {args.best_of}" if args.best_of > 1 else "")
            + (f" --gap-ms {args.gap_ms:g}" if args.gap_ms else "")
            + "".join(f" --intent-model {model}" for model in args.intent_model or ()),
        },
    )


if __name__ == "__main__":
    main()
