"""Decision latency of the intent half of a decision: tracker + history + LSTM, and S_aug for 256 worlds.

Four measurements, one run, torch on one thread:

1. **5 tracks, one world (live flight)**: one ``IntentStage`` call with N = 1, K = 5: the
   Kalman update of 5 hostile slots (position and velocity, ADS-B style; one world runs it on
   Python floats, ``tracking/axis.py``), the history ring, and the LSTM on the 5 full windows
   (features, network, decoding). Reported whole
   (``total``) and in parts timed separately on the same inputs: ``tracker_update``
   (``BatchTracker.update`` + ``HistoryRing.push``) and ``intent_inference``
   (``IntentPredictor.positions`` on the 5 windows), each timed in a loop of its own (so the
   parts run with warmer caches than inside the whole call). Each pass starts a fresh stage;
   the first window-fill steps of a pass are not timed. A busy-wait as long as the median
   call, timed the same way (``busy_wait_same_length``), shows what the shared machine's
   scheduler alone adds to the tail.
2. **TrackManager.step, 5 tagged detections**: the id-associating manager (the library's tracker for
   untagged detections and the tests' reference; fly and evaluation feed ``BatchTracker``).
3. **S_aug for 256 worlds**: one ``IntentStage`` call with N = 256, K = 5 (1,280 full windows
   through the LSTM in one batch).
4. **A crowded scan**: ``TrackManager.step`` with 10,000 untagged detections against 10,000
   tracks (caps raised to 10,000), 3 repeats: the gating bound of issue 13.

Scans come from a seeded world rollout with every hostile measured (``measure_all``), so the
inputs are realistic. Prints a table and writes ``bench/results/decision_latency.json``.

One world runs the one-world copies of the batched code (:mod:`icsrl_mav.one_world`: the
tracker's, the ring's and the stage's). ``--compare`` times section 1 both ways in the same run,
in alternating rounds (so that the machine's load falls on both alike): on the copies
(``scalar``) and on the batched code at N = 1 (``batched``, what ``ICSRL_BATCHED_ONLY=1`` runs),
and writes both, with the ratio batched / scalar of each percentile, under ``one_world_vs_batched``
(in ``bench/results/decision_latency_one_world.json`` unless ``--json`` says otherwise).
``--batched-only`` times everything on the batched code (as ``ICSRL_BATCHED_ONLY=1`` does).

    python bench/decision_latency.py                 # 3000 timed decisions, 200 S_aug calls
    python bench/decision_latency.py --quick         # 300 and 20, for a smoke test
    python bench/decision_latency.py --compare       # section 1 on the copies and on the batched code
    python bench/decision_latency.py --json PATH     # the result elsewhere (--out is the same)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from _timing import busy_wait, lap, percentiles, write_json

from icsrl_mav import one_world
from icsrl_mav.intent.history import HistoryRing
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.intent.stage import IntentStage
from icsrl_mav.observation import DecisionInput
from icsrl_mav.scenario import get_scenario
from icsrl_mav.tracking import BatchTracker, Detection, TrackerConfig, TrackManager
from icsrl_mav.world import World


def record_inputs(n: int, steps: int, seed: int) -> list[DecisionInput]:
    """``steps`` DecisionInputs of ``n`` worlds with every hostile measured (friendly flying straight)."""
    world = World(get_scenario("static"), n=n, seed=seed, measure_all=True)
    out = []
    for _ in range(steps):
        pos, vel = world.meas_pos, world.meas_vel
        out.append(
            dataclasses.replace(
                world.decision_input(),
                hostile_valid=np.isfinite(pos).all(axis=-1),
                hostile_pos_m=np.nan_to_num(pos),
                hostile_vel_m_s=np.nan_to_num(vel),
            )
        )
        world.step(np.zeros((n, 2)))
    return out


def time_single_world(predictor: IntentPredictor, inputs: list[DecisionInput], decisions: int) -> dict[str, dict]:
    """Section 1: IntentStage N = 1 whole, then its tracker and inference parts, each in its own loop."""
    return {name: percentiles(samples) for name, samples in single_world_samples(predictor, inputs, decisions).items()}


def single_world_samples(
    predictor: IntentPredictor,
    inputs: list[DecisionInput],
    decisions: int,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, list[float]]:
    """The laps of :func:`time_single_world` (seconds on ``clock``), by part."""
    window = predictor.layout.window_steps
    config = get_scenario("static")
    total: list[float] = []
    while len(total) < decisions:
        stage = IntentStage.for_scenario(config, predictor, 1)
        for step, x in enumerate(inputs):
            laps: list[float] = []
            with lap(laps, clock):
                stage(x)
            if step >= window - 1:
                if not stage.ready.all():
                    raise RuntimeError(f"expected 5 full windows at step {step}, got {stage.ready.sum()}")
                total.extend(laps)
            if len(total) >= decisions:
                break
    tracker: list[float] = []
    windows: list[tuple[np.ndarray, np.ndarray]] = []
    while len(tracker) < decisions:
        parts = BatchTracker(1, 5, stage.tracker.config)
        ring = HistoryRing(1, 5, window, predictor.layout.dt_s)
        for step, x in enumerate(inputs):
            own = np.concatenate([x.pos_m, x.vel_m_s], 1)
            laps = []
            with lap(laps, clock):
                scan = parts.update(x.t_s, x.hostile_pos_m, x.hostile_vel_m_s, x.hostile_valid)
                ring.push(x.t_s, scan.state, scan.live, scan.born, own)
            if step >= window - 1:
                tracker.extend(laps)
                if len(windows) < decisions:
                    windows.append(ring.windows(*np.nonzero(ring.ready)))
            if len(tracker) >= decisions:
                break
    intent: list[float] = []
    for track, own in windows:
        with lap(intent, clock):
            predictor.positions(track, own)
    return {"tracker_update": tracker, "intent_inference": intent, "total": total}


def compare_paths(
    predictor: IntentPredictor, inputs: list[DecisionInput], decisions: int, rounds: int
) -> dict[str, object]:
    """Section 1 on the one-world copies and on the batched code at N = 1, ``rounds`` alternating rounds
    of ``decisions / rounds`` each, on the wall clock and again on the thread's CPU clock (which leaves
    out the time the process waited for a core: on a shared machine, the code's own cost); the ratio
    batched / scalar of each part's p50 and p99."""
    samples: dict[str, dict[str, list[float]]] = {p: {} for p in ("scalar", "batched", "scalar_cpu", "batched_cpu")}
    for r in range(rounds):
        for path in ("scalar", "batched") if r % 2 == 0 else ("batched", "scalar"):
            for key, clock in ((path, time.perf_counter), (f"{path}_cpu", time.thread_time)):
                with one_world.batched_only(path == "batched"):
                    got = single_world_samples(predictor, inputs, max(1, decisions // rounds), clock)
                for part, laps in got.items():
                    samples[key].setdefault(part, []).extend(laps)
    out: dict[str, object] = {p: {part: percentiles(v) for part, v in parts.items()} for p, parts in samples.items()}
    for suffix in ("", "_cpu"):
        scalar, batched = out[f"scalar{suffix}"], out[f"batched{suffix}"]
        assert isinstance(scalar, dict) and isinstance(batched, dict)
        out[f"ratio_batched_over_scalar{suffix}"] = {
            part: {q: batched[part][f"{q}_us"] / scalar[part][f"{q}_us"] for q in ("p50", "p99")} for part in scalar
        }
    out["rounds"] = rounds
    out["what"] = (
        "section 1 (IntentStage N=1, 5 tracks) on the one-world copies (scalar: the live path) and on the "
        "batched code at N=1 (batched: ICSRL_BATCHED_ONLY=1), alternating rounds in one run; "
        "wall clock (scalar, batched) and this thread's CPU time (*_cpu)"
    )
    return out


def time_track_manager(inputs: list[DecisionInput], decisions: int) -> dict[str, float]:
    """Section 2: TrackManager.step with 5 tagged position+velocity detections."""
    scans = [
        [Detection(*x.hostile_pos_m[0, j], *x.hostile_vel_m_s[0, j], track_id=f"ICAO{j:02d}") for j in range(5)]
        for x in inputs
    ]
    samples: list[float] = []
    while len(samples) < decisions:
        manager = TrackManager(TrackerConfig())
        for x, scan in zip(inputs, scans, strict=True):
            with lap(samples):
                manager.step(float(x.t_s[0]), scan)
            if len(samples) >= decisions:
                break
    return percentiles(samples)


def time_crowded_scan(repeats: int) -> dict[str, float]:
    """Section 4: one scan of 10,000 untagged detections against 10,000 tracks (caps raised)."""
    rng = np.random.default_rng(0)
    side = 100
    truth = np.stack(np.divmod(np.arange(side * side), side), axis=1) * 1_000.0  # 1 km apart
    config = TrackerConfig(use_velocity=False, max_detections_per_scan=side * side, max_tracks=side * side)
    samples: list[float] = []
    for _ in range(repeats):
        manager = TrackManager(config)
        manager.step(0.0, [Detection(*p) for p in truth.tolist()])
        noisy = truth[rng.permutation(truth.shape[0])] + rng.normal(0, 10.0, truth.shape)
        scan = [Detection(*p) for p in noisy.tolist()]
        with lap(samples):
            result = manager.step(1.0, scan)
        if result.born or result.rejections:
            raise RuntimeError("the crowded scan should associate every detection")
    return percentiles(samples)


def time_many_worlds(predictor: IntentPredictor, inputs: list[DecisionInput], calls: int) -> dict[str, float]:
    """Section 3: IntentStage N = 256 (K = 5), after the windows are full."""
    window = predictor.layout.window_steps
    n = inputs[0].n
    stage = IntentStage.for_scenario(get_scenario("static"), predictor, n)
    samples: list[float] = []
    for step, x in enumerate(inputs):
        laps: list[float] = []
        with lap(laps):
            stage(x)
        if step >= window - 1:
            if not stage.ready.all():
                raise RuntimeError(f"expected every window full at step {step}")
            samples.extend(laps)
        if len(samples) >= calls:
            break
    return percentiles(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=Path("policies/intent"), help="intent checkpoint dir")
    parser.add_argument("--decisions", type=int, default=3000, help="timed decisions, 5 tracks (default: 3000)")
    parser.add_argument("--worlds", type=int, default=256, help="worlds in the S_aug measurement (default: 256)")
    parser.add_argument("--calls", type=int, default=200, help="timed S_aug calls (default: 200)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the recorded world")
    parser.add_argument("--quick", action="store_true", help="300 decisions and 20 S_aug calls (smoke test)")
    parser.add_argument(
        "--compare",
        action="store_true",
        help="also time section 1 on the batched code at N = 1, alternating with the one-world copies",
    )
    parser.add_argument("--rounds", type=int, default=10, help="alternating rounds of --compare (default: 10)")
    parser.add_argument(
        "--batched-only", action="store_true", help="time everything on the batched code (as ICSRL_BATCHED_ONLY=1)"
    )
    parser.add_argument(
        "--json",
        "--out",
        dest="out",
        type=Path,
        default=None,
        help="result file (default: bench/results/decision_latency.json; --compare: decision_latency_one_world.json)",
    )
    args = parser.parse_args()
    if args.out is None:
        args.out = Path(__file__).parent / "results" / f"decision_latency{'_one_world' if args.compare else ''}.json"
    if args.batched_only:
        one_world.BATCHED_ONLY = True
    load_before = [round(v, 2) for v in os.getloadavg()]
    decisions, calls = (300, 20) if args.quick else (args.decisions, args.calls)

    torch.set_num_threads(args.threads)
    predictor = IntentPredictor.load(args.checkpoint)
    window = predictor.layout.window_steps
    single = record_inputs(1, 300, args.seed)
    many = record_inputs(args.worlds, window - 1 + calls, args.seed)

    sections = time_single_world(predictor, single, decisions)
    busy = percentiles(busy_wait(sections["total"]["p50_us"] * 1e-6, decisions))
    manager = time_track_manager(single, decisions)
    s_aug = time_many_worlds(predictor, many, calls)
    crowded = time_crowded_scan(3)
    compared = compare_paths(predictor, single, decisions, args.rounds) if args.compare else None
    flags = "".join(f" --{f.replace('_', '-')}" for f in ("quick", "compare", "batched_only") if getattr(args, f))
    result = {
        "what": "IntentStage per decision (N=1, 5 tracks: tracker + history ring + LSTM); "
        "TrackManager.step (5 tagged detections); IntentStage S_aug for N worlds (K=5, every window full)",
        "tracks": 5,
        "window_steps": window,
        "horizon_steps": predictor.layout.horizon_steps,
        "hidden_size": predictor.model.config.hidden_size,
        "torch_threads": args.threads,
        **sections,
        "busy_wait_same_length": busy,
        "track_manager_step": manager,
        "s_aug_worlds": args.worlds,
        "s_aug": s_aug,
        "crowded_scan_10000": crowded,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "command": "python bench/decision_latency.py" + flags,
        "one_world_path": "batched" if one_world.BATCHED_ONLY else "scalar",
        **({"one_world_vs_batched": compared} if compared is not None else {}),
        "note": "IntentStage alone (tracker, history ring, LSTM); the whole decision is bench/pipeline_latency.py",
    }
    print(f"decision latency (wall time per call), torch threads {args.threads}, load average {load_before}")
    print(f"{'stage':<44}{'p50 (us)':>10}{'p99 (us)':>10}{'mean (us)':>11}{'n':>7}")
    rows = [
        ("tracker_update", "tracker + history ring (N=1, 5 tracks)"),
        ("intent_inference", "intent inference (5 windows)"),
        ("total", "IntentStage call (N=1, 5 tracks)"),
        ("busy_wait_same_length", "  busy-wait of its p50 (scheduler noise)"),
        ("track_manager_step", "TrackManager.step (5 detections)"),
        ("s_aug", f"S_aug IntentStage call (N={args.worlds}, K=5)"),
        ("crowded_scan_10000", "TrackManager.step, 10,000 x 10,000 untagged"),
    ]
    for key, label in rows:
        r = result[key]
        print(f"{label:<44}{r['p50_us']:>10.0f}{r['p99_us']:>10.0f}{r['mean_us']:>11.0f}{r['n']:>7}")
    if compared is not None:
        print(f"one world on its copies (scalar) and on the batched code (batched), {args.rounds} alternating rounds")
        print(f"{'part (us)':<26}{'scalar p50':>11}{'p99':>8}{'batched p50':>13}{'p99':>8}{'ratio p50':>11}{'p99':>7}")
        for suffix, clock in (("", "wall"), ("_cpu", "cpu")):
            ratio = compared[f"ratio_batched_over_scalar{suffix}"]
            assert isinstance(ratio, dict)
            for part in ("tracker_update", "intent_inference", "total"):
                a, b = compared[f"scalar{suffix}"][part], compared[f"batched{suffix}"][part]  # type: ignore[index]
                print(
                    f"{part + ', ' + clock:<26}{a['p50_us']:>11.0f}{a['p99_us']:>8.0f}{b['p50_us']:>13.0f}"
                    f"{b['p99_us']:>8.0f}{ratio[part]['p50']:>11.2f}{ratio[part]['p99']:>7.2f}"
                )
    print(
        f"load average after: {[round(v, 2) for v in os.getloadavg()]}; the busy-wait row is what the machine "
        "alone adds to a call that long (its p99 above its p50 is scheduler noise, not code)"
    )
    write_json(args.out, {**result, "load_average_before": load_before})


if __name__ == "__main__":
    main()
