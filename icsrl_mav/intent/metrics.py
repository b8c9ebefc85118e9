"""Prediction accuracy metrics, defined once (docs/architecture.md, "Metrics").

For predictions ``(B, K, 2)`` and true positions ``(B, K, 2)`` over leads dt..K dt and a horizon
index ``h`` (lead ``(h + 1) dt``):

- ADE: mean over samples and over leads 1..h+1 of the Euclidean error (m);
- FDE: mean over samples of the error at the horizon lead (m);
- PA: share of samples whose horizon error is at most ``radius_m``.

The defaults of the horizon and the radius (docs/architecture.md: H = 5 s, r = 25 m) are
:data:`PA_HORIZON_S` and :data:`PA_RADIUS_M`; every command and test reads them from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icsrl_mav.errors import ConfigError, InputError

PA_HORIZON_S = 5.0
"""Default horizon H (s) of PA and FDE."""
PA_RADIUS_M = 25.0
"""Default radius r (m) of PA: a prediction within r of the true position at H counts as accurate."""


@dataclass(frozen=True)
class PredictionScores:
    """PA (share in [0, 1]), ADE and FDE (m) of one predictor at one horizon."""

    pa: float
    ade_m: float
    fde_m: float

    def to_dict(self) -> dict[str, float]:
        return {"pa": self.pa, "ade_m": self.ade_m, "fde_m": self.fde_m}


def displacement_errors(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Euclidean errors ``(B, K)`` in metres."""
    predicted, truth = np.asarray(predicted, dtype=float), np.asarray(truth, dtype=float)
    if predicted.shape != truth.shape or predicted.shape[-1] != 2:
        raise InputError(f"displacement_errors: shapes {predicted.shape} and {truth.shape} must match (..., 2)")
    return np.linalg.norm(predicted - truth, axis=-1)


def score(errors_m: np.ndarray, horizon_index: int, radius_m: float) -> PredictionScores:
    """Scores from errors ``(B, K)`` at horizon index ``horizon_index`` (0-based lead)."""
    if errors_m.ndim != 2 or not 0 <= horizon_index < errors_m.shape[1]:
        raise ConfigError(f"score: horizon index {horizon_index} outside errors of shape {errors_m.shape}")
    if errors_m.shape[0] == 0:
        raise InputError("score: no samples")
    final = errors_m[:, horizon_index]
    return PredictionScores(
        pa=float(np.mean(final <= radius_m)),
        ade_m=float(np.mean(errors_m[:, : horizon_index + 1])),
        fde_m=float(np.mean(final)),
    )
