"""Hostile intent prediction: an LSTM over Kalman track histories (paper Sec. "Intent Analysis").

The pieces, from data to decision: ``dataset`` (rollouts -> samples), ``features``, ``model``,
``train``, ``metrics``/``evaluate`` (PA, ADE, FDE against the filter's CV forecast), and at run
time ``predictor`` (a loaded checkpoint), ``history`` (the window ring) and ``stage``
(:class:`~icsrl_mav.intent.stage.IntentStage`: DecisionInput -> tracked + predicted hostiles).
Importing this package does not import torch; ``predictor`` and ``stage`` do.
"""

from __future__ import annotations

from icsrl_mav.intent.features import FEATURE_NAMES, IntentLayout
from icsrl_mav.intent.metrics import PA_HORIZON_S, PA_RADIUS_M, PredictionScores, displacement_errors, score

__all__ = [
    "FEATURE_NAMES",
    "PA_HORIZON_S",
    "PA_RADIUS_M",
    "IntentLayout",
    "PredictionScores",
    "displacement_errors",
    "score",
]
