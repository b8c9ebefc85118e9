"""Hostile tracking: a filterpy Kalman track manager (NCV model) fed by timestamped scans."""

from __future__ import annotations

from icsrl_mav.tracking.manager import Detection, Rejection, ScanResult, TrackerConfig, TrackManager, TrackSnapshot
from icsrl_mav.tracking.model import STATE_NAMES, cv_extrapolate, process_noise, transition

__all__ = [
    "STATE_NAMES",
    "Detection",
    "Rejection",
    "ScanResult",
    "TrackManager",
    "TrackSnapshot",
    "TrackerConfig",
    "cv_extrapolate",
    "process_noise",
    "transition",
]
