"""What a compiled decision core could reach: the ics pipeline with its NumPy stages made free.

A first pass flies ``bench/pipeline_latency.py``'s episodes (ics, static, N = 1) and records what the
tracker update, the history ring (push and windows), the anchor features, the decoding, both
observation encodings and the scoring of past predictions return. Then R passes fly the same
episodes with those stages replaced by a lookup of the recorded result (under 1 us each; the
outputs are the same, so the decisions and the flown path are too), while everything else runs
for real: the pipeline's DecisionInput build and validation, the intent stage's own bookkeeping,
ONNX Runtime's LSTM, the three experts, the switch, the Decision and the record. The least CPU
time of each decision over the R passes is reported, as ``--best-of`` does, and, for comparison,
R passes of the real pipeline in the same run.

So the "free" figures are a floor for a compiled core of those stages (it would add its own
tens of microseconds). Usage, from the repository root: ``[R=5] python experiments/intent_runs/free_stages.py``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import pipeline_latency as pl

from icsrl_mav.agents.ensemble import EnsemblePolicy
from icsrl_mav.intent import predictor as predictor_module
from icsrl_mav.intent.history import HistoryRing
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.tracking import BatchTracker

STEPS = 600


class Tape:
    """Records each patched function's results in call order, then plays them back."""

    def __init__(self) -> None:
        self.calls: dict[str, list] = {}
        self.at: dict[str, int] = {}
        self.playing = False
        self.saved: list[tuple[object, str, object]] = []

    def patch(self, owner: object, name: str, after=None, replay=None) -> None:
        original = getattr(owner, name)
        self.saved.append((owner, name, original))
        key = f"{getattr(owner, '__name__', owner)}.{name}"
        tape = self

        def wrapped(*args, **kwargs):
            if tape.playing:
                i = tape.at[key] = tape.at.get(key, -1) + 1
                out, extra = tape.calls[key][i]
                if replay is not None:
                    replay(args, extra)
                return out
            out = original(*args, **kwargs)
            tape.calls.setdefault(key, []).append((out, after(args) if after else None))
            return out

        setattr(owner, name, wrapped)

    def rewind(self) -> None:
        self.at = {}


def ring_state(args) -> tuple:
    ring = args[0]
    return ring._live.copy(), ring.count.copy(), ring.step.copy()


def set_ring_state(args, state) -> None:
    ring = args[0]
    ring._live, ring.count, ring.step = (a.copy() for a in state)


def least_cpu(passes: int, tape: Tape | None) -> np.ndarray:
    runs = []
    for _ in range(passes):
        times: list[float] = []

        def each(call, _into=times):
            c0 = time.thread_time()
            out = call()
            _into.append(time.thread_time() - c0)
            return out

        if tape is not None:
            tape.rewind()
        pl.fly("ics", STEPS, 0, each)
        runs.append(times)
    return np.min(np.array(runs), axis=0)[pl.WARM_UP :]


def main() -> None:
    torch.set_num_threads(1)
    passes = int(os.environ.get("R", "5"))
    print(f"load average {[round(v, 2) for v in os.getloadavg()]}; R = {passes}")
    real = least_cpu(passes, None)

    tape = Tape()
    tape.patch(BatchTracker, "update")
    tape.patch(HistoryRing, "push", after=ring_state, replay=set_ring_state)
    tape.patch(HistoryRing, "windows")
    tape.patch(predictor_module, "anchor_features")
    tape.patch(predictor_module, "decode_anchor")
    tape.patch(ObservationLayout, "encode")
    tape.patch(EnsemblePolicy, "_score_past_predictions")
    recorded: list[bytes] = []

    def record(call):
        out = call()
        recorded.append(out.decision.command.tobytes())
        return out

    pl.fly("ics", STEPS, 0, record)
    tape.playing = True
    free = least_cpu(passes, tape)
    # The decisions that ran the LSTM: those that read windows from the ring (replayed once more).
    ran_lstm: list[bool] = []
    replayed: list[bytes] = []

    def mark(call):
        before = tape.at.get("HistoryRing.windows", -1)
        out = call()
        ran_lstm.append(tape.at.get("HistoryRing.windows", -1) != before)
        replayed.append(out.decision.command.tobytes())
        return out

    tape.rewind()
    pl.fly("ics", STEPS, 0, mark)
    ran = np.array(ran_lstm)[pl.WARM_UP :]
    print(f"replayed decisions equal the recorded ones: {replayed == recorded} ({len(recorded)} decisions)")
    for label, cpu in (("real pipeline", real), ("tracker, ring, features, decoding, encodings, scoring free", free)):
        ms = cpu * 1e3
        print(
            f"{label}: all p50 {np.median(ms):.3f} p99 {np.percentile(ms, 99):.3f} ms; LSTM decisions "
            f"p50 {np.median(ms[ran]):.3f} p99 {np.percentile(ms[ran], 99):.3f}; others p50 "
            f"{np.median(ms[~ran]):.3f} p99 {np.percentile(ms[~ran], 99):.3f} ({int(ran.sum())} / {ran.size})"
        )
    print(f"load average after {[round(v, 2) for v in os.getloadavg()]}")
    for owner, name, original in tape.saved:
        setattr(owner, name, original)


if __name__ == "__main__":
    main()
