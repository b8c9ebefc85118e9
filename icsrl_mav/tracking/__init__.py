"""Hostile tracking: NCV Kalman filters fed by timestamped scans.

- :mod:`~icsrl_mav.tracking.model`: the motion model (F, Q, H);
- :mod:`~icsrl_mav.tracking.batched`: the filter equations over arrays of tracks;
- :class:`TrackManager`: tracks with ids from scans of :class:`Detection` values (association,
  gating, birth, coasting, deletion, rejections), one world: for detections without ids (another
  sensor's), and the reference the tests hold :class:`BatchTracker` to; fly, replay and evaluation
  do not use it;
- :class:`BatchTracker`: one track per hostile slot in ``N`` worlds at once: what fly, replay and
  evaluation feed (the ids come with the reports).
"""

from __future__ import annotations

from icsrl_mav.tracking.batch_tracker import BatchTracker, BatchUpdate
from icsrl_mav.tracking.config import TrackerConfig
from icsrl_mav.tracking.manager import Detection, Rejection, ScanResult, TrackManager, TrackSnapshot
from icsrl_mav.tracking.model import MAX_DT_S, STATE_NAMES, cv_extrapolate, process_noise, transition

__all__ = [
    "MAX_DT_S",
    "STATE_NAMES",
    "BatchTracker",
    "BatchUpdate",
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
