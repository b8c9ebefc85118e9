"""Hostile intent prediction: an LSTM over Kalman track histories (paper Sec. "Intent Analysis")."""

from __future__ import annotations

from icsrl_mav.intent.features import FEATURE_NAMES, IntentLayout
from icsrl_mav.intent.metrics import PredictionScores, displacement_errors, score

__all__ = ["FEATURE_NAMES", "IntentLayout", "PredictionScores", "displacement_errors", "score"]
