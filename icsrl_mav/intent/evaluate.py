"""Held-out evaluation of the intent LSTM against the filter's own forecasts.

Three predictors see the same samples: ``lstm`` (the trained model), ``kf_cv`` (constant-velocity
extrapolation of the tracker's posterior, i.e. the Kalman filter's prediction step) and
``last_position`` (the tracker's latest position held still). Scores follow
:mod:`icsrl_mav.intent.metrics`. Samples are also split by whether the true hostile path turns
within the horizon (``manoeuvre``: heading changes by more than 5 degrees) or not (``straight``),
and by the hostile's behaviour mode at the prediction time (``by_mode``).
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.intent.dataset import IntentDataset
from icsrl_mav.intent.features import cv_positions
from icsrl_mav.intent.metrics import PA_HORIZON_S, PA_RADIUS_M, displacement_errors, score
from icsrl_mav.intent.predictor import IntentPredictor

PREDICTORS = ("lstm", "kf_cv", "last_position")
MANOEUVRE_DEG = 5.0
MODE_NAMES = ("patrol", "intercept", "search")  # world.PATROL, INTERCEPT, SEARCH


def prediction_errors(
    predictor: IntentPredictor, dataset: IntentDataset, batch_size: int = 8192
) -> dict[str, np.ndarray]:
    """Errors ``(S, K)`` in metres of each predictor on every sample of ``dataset``."""
    lead = dataset.layout.lead_s
    out: dict[str, list[np.ndarray]] = {name: [] for name in PREDICTORS}
    for start in range(0, len(dataset), batch_size):
        rows = np.arange(start, min(start + batch_size, len(dataset)))
        track, own, future = dataset.windows(rows)
        last = track[:, -1]
        out["lstm"].append(displacement_errors(predictor.predict(track, own).positions_m, future))
        out["kf_cv"].append(displacement_errors(cv_positions(last, lead), future))
        out["last_position"].append(displacement_errors(np.repeat(last[:, None, :2], lead.size, 1), future))
    return {k: np.concatenate(v) if v else np.zeros((0, lead.size)) for k, v in out.items()}


def manoeuvre_mask(dataset: IntentDataset, horizon_index: int) -> np.ndarray:
    """True ``(S,)`` where the true path's heading turns by more than ``MANOEUVRE_DEG`` from t to t + H."""
    traj, t = dataset.index[:, 0], dataset.index[:, 1]
    truth = dataset.truth
    first = truth[traj, t + 1] - truth[traj, t]
    last = truth[traj, t + horizon_index + 1] - truth[traj, t + horizon_index]
    turn = np.arctan2(first[:, 0] * last[:, 1] - first[:, 1] * last[:, 0], np.sum(first * last, axis=1))
    return np.abs(np.degrees(turn)) > MANOEUVRE_DEG


def summarise(
    errors: dict[str, np.ndarray],
    dataset: IntentDataset,
    horizon_s: float = PA_HORIZON_S,
    radius_m: float = PA_RADIUS_M,
    horizons_s: tuple[float, ...] | None = None,
) -> dict[str, object]:
    """The result document: LSTM scores at top level, baselines under their names, plus tables.

    ``by_horizon_s`` scores every lead in ``horizons_s`` (default: every predicted lead) at ``radius_m``.
    """
    layout = dataset.layout
    if horizons_s is None:
        horizons_s = tuple(float(x) for x in layout.lead_s)
    h = layout.horizon_index(horizon_s)
    result: dict[str, object] = score(errors["lstm"], h, radius_m).to_dict()
    for name in PREDICTORS[1:]:
        result[name] = score(errors[name], h, radius_m).to_dict()
    result.update({"horizon_s": float(horizon_s), "radius_m": float(radius_m), "samples": len(dataset)})
    result["next_step"] = {name: score(errors[name], 0, radius_m).to_dict() for name in PREDICTORS}
    table = {}
    for hz in horizons_s:
        if hz <= layout.horizon_steps * layout.dt_s:
            hi = layout.horizon_index(hz)
            table[f"{hz:g}"] = {name: score(errors[name], hi, radius_m).to_dict() for name in PREDICTORS}
    result["by_horizon_s"] = table
    mask = manoeuvre_mask(dataset, h)
    segments = {}
    for label, sel in (("straight", ~mask), ("manoeuvre", mask)):
        if sel.any():
            segments[label] = {"samples": int(sel.sum())} | {
                name: score(errors[name][sel], h, radius_m).to_dict() for name in PREDICTORS
            }
    result["by_segment"] = segments
    modes_now = dataset.mode[dataset.index[:, 0], dataset.index[:, 1]]
    by_mode = {}
    for code, label in enumerate(MODE_NAMES):
        sel = modes_now == code
        if sel.any():
            by_mode[label] = {"samples": int(sel.sum())} | {
                name: score(errors[name][sel], h, radius_m).to_dict() for name in PREDICTORS
            }
    result["by_mode"] = by_mode
    return result
