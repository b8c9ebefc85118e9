"""Where the intent stage's time goes per decision, in the pipeline (bench/pipeline_latency.py's
episodes, ics, N = 1), for each intent model; R passes, each decision's least CPU time.

Per decision: total (decide), lstm (IntentPredictor.positions), total - lstm; inside positions:
feats (anchor_features), torch (from_numpy + inference_mode + IntentLSTM.infer + .numpy), decode.
Model 'cv': positions replaced by the constant-velocity forecast (a free intent model; its
decisions, hence the flown path, differ). DOUBLE=1: the torch call is made a second time right
after the first, and that warm call is timed on its own (torch again; left out of total and lstm).

It times the torch inference path (``IntentLSTM.infer`` on the predictor's detached weights), which
the code had up to 3cdf5ba; since then the LSTM runs in ONNX Runtime and that path is gone, so run
it in a checkout of 3cdf5ba (``git worktree add /tmp/at_3cdf5ba 3cdf5ba``).

Usage, from the repository root, after training the models into /tmp (docs/history.md, "A cheaper
intent model"): ``[R=5] [DOUBLE=1] python experiments/intent_runs/lstm_breakdown.py [MODEL_DIR|cv ...]``."""

import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, "bench")
import pipeline_latency as bench

from icsrl_mav.intent.features import anchor_features, cv_positions, decode_anchor
from icsrl_mav.intent.predictor import IntentPredictor

torch.set_num_threads(1)
R = int(os.environ.get("R", "5"))
DOUBLE = bool(int(os.environ.get("DOUBLE", "0")))
STEPS = 600
models = sys.argv[1:] or ["policies/intent", "/tmp/intent_h32_l24", "/tmp/intent_h32_l12", "/tmp/intent_h16_l12", "cv"]
original = IntentPredictor.positions
cur: list[dict] = [{}]


def lap(key, t0):
    cur[0][key] = cur[0].get(key, 0.0) + time.thread_time() - t0


def positions_laps(self, track, own):
    """IntentPredictor.positions with laps (with DOUBLE, the torch call is made twice; the second,
    with its caches warm, is timed as torch_again and left out of lstm)."""
    t0 = time.thread_time()
    feats, c, s = anchor_features(track, own)
    t1 = time.thread_time()
    batch = feats.shape[0]
    if self._zeros.shape[1] != batch:
        self._zeros = torch.zeros((self._zeros.shape[0], batch, self._zeros.shape[2]))
    time_major = torch.from_numpy(np.ascontiguousarray(feats.swapaxes(0, 1)))
    with torch.inference_mode():
        out = self.model.infer(time_major, self._weights, self._zeros, self._head).numpy()
    t2 = time.thread_time()
    again = 0.0
    if DOUBLE:
        with torch.inference_mode():
            self.model.infer(time_major, self._weights, self._zeros, self._head).numpy()
        again = time.thread_time() - t2
        cur[0]["torch_again"] = again
    t2b = time.thread_time()
    res = decode_anchor(out, track[:, -1], c, s, self._lead_s)
    t3 = time.thread_time()
    d = cur[0]
    d["feats"], d["torch"], d["decode"], d["batch"] = t1 - t0, t2 - t1, t3 - t2b, batch
    d["lstm"] = t3 - t0 - again
    d["total_offset"] = again
    return res


def positions_cv(self, track, own):
    t0 = time.thread_time()
    res = cv_positions(track[:, -1], self._lead_s)
    cur[0]["lstm"], cur[0]["batch"] = time.thread_time() - t0, track.shape[0]
    return res


def run(model):
    IntentPredictor.positions = positions_cv if model == "cv" else positions_laps
    intent = Path("policies/intent") if model == "cv" else Path(model)
    passes = []
    for _ in range(R):
        rows = []

        def timed(call, _rows=rows):
            cur[0] = {}
            c0 = time.thread_time()
            out = call()
            cur[0]["total"] = time.thread_time() - c0 - cur[0].get("total_offset", 0.0)
            _rows.append(cur[0])
            return out

        bench.fly("ics", STEPS, 0, timed, intent)
        passes.append(rows[bench.WARM_UP :])
    IntentPredictor.positions = original
    n = len(passes[0])
    keys = ["total", "lstm", "feats", "torch", "decode", "torch_again"]
    least = {k: np.array([min(p[i].get(k, 0.0) for p in passes) for i in range(n)]) for k in keys}
    least["total_minus_lstm"] = np.array([min(p[i]["total"] - p[i].get("lstm", 0.0) for p in passes) for i in range(n)])
    ran = np.array(["lstm" in passes[0][i] for i in range(n)])
    same = all(["lstm" in p[i] for i in range(n)] == list(ran) for p in passes)
    batch = np.array([passes[0][i].get("batch", 0) for i in range(n)])

    def pc(a):
        return f"{1e3 * np.percentile(a, 50):.3f} / {1e3 * np.percentile(a, 99):.3f}"

    print(
        f"\n{model}: {n} decisions, {ran.sum()} ran the LSTM (same in all passes: {same}); "
        f"windows per call {np.bincount(batch[ran]).nonzero()[0].tolist()} mean {batch[ran].mean():.2f}"
    )
    print(f"  all decisions, ms p50 / p99: total {pc(least['total'])}; total - lstm {pc(least['total_minus_lstm'])}")
    parts = "" if model == "cv" else f"; feats {pc(least['feats'][ran])}; torch {pc(least['torch'][ran])}"
    if model != "cv":
        parts += f"; decode {pc(least['decode'][ran])}"
        parts += f"; torch again {pc(least['torch_again'][ran])}" if DOUBLE else ""
    print(
        f"  LSTM decisions: total {pc(least['total'][ran])}; total - lstm {pc(least['total_minus_lstm'][ran])}; "
        f"lstm {pc(least['lstm'][ran])}{parts}"
    )
    print(f"  other decisions: total {pc(least['total'][~ran])}")


print(f"load average {os.getloadavg()}; R = {R}")
for m in models:
    run(m)
print(f"load average after {os.getloadavg()}")
