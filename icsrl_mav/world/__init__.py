"""N infiltration worlds stepped at once in numpy: kinematics, hostiles, sensing, scoring.

No sockets, no torch, no gymnasium, and no Python loop over worlds or hostiles inside a step.
Arrays are shaped ``(N,)`` per world and ``(N, K)`` per hostile. Positions are
``[north_m, east_m]`` in the scenario's local frame (origin at the area's south-west corner);
headings are from north, clockwise, in radians.

One file per job; :class:`World` (``core.py``) composes them and is what callers use:

- ``kinematics.py``: the friendly's motion (paper Eq. 5-6) and command limits, shared with
  the planners (:func:`step_friendly`, :func:`clip_command`, :func:`wrap_angle`).
- ``hostiles.py``: the hostile kernel: patrol loops, detection, pursuit with lead
  (:func:`~icsrl_mav.world.hostiles.lead_pursuit_aim`, shared with the game-theory planner),
  search of the last sighting, turn-rate-limited steering; hostile-major float32 state.
- ``spawn.py``: a new episode: friendly start, defended-zone centre, patrol loops.
- ``target.py``: the dynamic target's random relocations.
- ``sensing.py``: which hostiles the friendly sees and their noisy measurements.
- ``scoring.py``: exposure and attack accounting, outcomes, reward terms and weights.

Every tuning number the scenario does not carry is a named module constant with a line on what
it is and whether it is the paper's or ours.
"""

from __future__ import annotations

from icsrl_mav.observation import DecisionInput, ObservationLayout
from icsrl_mav.world.core import World
from icsrl_mav.world.hostiles import INTERCEPT, PATROL, SEARCH, Hostiles, dead_reckoned_aim, lead_pursuit_aim
from icsrl_mav.world.kinematics import TWO_PI, clip_command, step_friendly, wrap_angle
from icsrl_mav.world.scoring import (
    OUT_OF_AREA,
    OUTCOMES,
    RUNNING,
    SHOT_DOWN,
    SUCCESS,
    TIMEOUT,
    EpisodeStats,
    RewardTerms,
    RewardWeights,
)

__all__ = [
    "INTERCEPT",
    "OUTCOMES",
    "OUT_OF_AREA",
    "PATROL",
    "RUNNING",
    "SEARCH",
    "SHOT_DOWN",
    "SUCCESS",
    "TIMEOUT",
    "TWO_PI",
    "DecisionInput",
    "EpisodeStats",
    "Hostiles",
    "ObservationLayout",
    "RewardTerms",
    "RewardWeights",
    "World",
    "clip_command",
    "dead_reckoned_aim",
    "lead_pursuit_aim",
    "step_friendly",
    "wrap_angle",
]
