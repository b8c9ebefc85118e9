"""The live loop: telemetry in, the pipeline at every decision step, setpoints out (the edge).

One job a module:

- ``options``: :class:`MissionOptions` (what ``icsrl fly``'s flags ask) and :class:`MissionResult`;
- ``mission``: :class:`~icsrl_mav.runtime.mission.Mission`, the loop object (start, tick, finish),
  and :func:`fly_mission`, which runs it;
- ``scale``: the scale K of a slower vehicle, from its speed-limit parameter or measured;
- ``hooks``: what a mission can be given besides the vehicle (a threat feed, publishers);
- ``signals``: SIGINT/SIGTERM end the loop at its next tick (:func:`stop_on_signals`).

The session a mission flies on comes from :func:`~icsrl_mav.link.opening.open_session` (link/);
``--threats sim:SEED``'s referee is :class:`~icsrl_mav.link.sim_threats.SimThreats`. The
lockstep evaluation through MAVLink (``icsrl evaluate --via-mavlink``) drives missions from
:mod:`icsrl_mav.commands._via_mavlink`. The names below are importable from here.
"""

from icsrl_mav.errors import EXIT_BAD_ARGS, EXIT_LINK_LOST, EXIT_MISSION_FAILED, EXIT_SUCCESS
from icsrl_mav.link.opening import open_session
from icsrl_mav.runtime.hooks import MissionPublisher, ThreatFeed, fan_out
from icsrl_mav.runtime.mission import EPISODE_WAIT_S, OWN_STATE_MAX_AGE_S, Mission, StallWatch, fly_mission
from icsrl_mav.runtime.options import MissionOptions, MissionResult
from icsrl_mav.runtime.signals import Stop, stop_on_signals

__all__ = [
    "EPISODE_WAIT_S",
    "EXIT_BAD_ARGS",
    "EXIT_LINK_LOST",
    "EXIT_MISSION_FAILED",
    "EXIT_SUCCESS",
    "OWN_STATE_MAX_AGE_S",
    "Mission",
    "MissionOptions",
    "MissionPublisher",
    "MissionResult",
    "StallWatch",
    "Stop",
    "ThreatFeed",
    "fan_out",
    "fly_mission",
    "open_session",
    "stop_on_signals",
]
