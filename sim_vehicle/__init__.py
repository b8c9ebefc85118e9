"""A lightweight MAVLink SITL vehicle (ArduCopter semantics) on one world of ``icsrl_mav.world``.

Run it with ``python -m sim_vehicle`` or ``icsrl sim``; see ``docs/sim_vehicle.md``.

Layers, outermost first:

- ``server``, ``links``, ``signing``, ``limits``: sockets (one bounded queue per link), MAVLink2
  signing, per-link rate limits, the real-time / lockstep clock, the tlog (the only I/O).
- ``channel``: one link's view of the vehicle (its stream rates, its queue of replies).
- ``vehicle``: the autopilot: decodes nothing itself, takes pymavlink messages and vehicle
  time, keeps modes/arming/setpoints, emits messages. Deterministic for a seed. Composed of
  ``commands`` (the command protocol), ``services`` (parameters, mission, MAVFTP, TIMESYNC),
  ``streams`` (telemetry) and a personality chosen once (``personality``: ``ardupilot`` or ``px4``).
- ``dynamics``: multicopter point-mass model tracking position/velocity/acceleration setpoints
  under speed, acceleration and yaw-rate limits (pure math).
- ``setpoints``, ``telemetry``, ``params``, ``config``: the wire in, the wire out, parameters.

The scenario world comes from :class:`icsrl_mav.referee.Referee` (home = the world's start
position; it steps the hostiles, reports scenario events and the hostiles the sensor sees), the
tlog format from :mod:`icsrl_mav.link.tlog`. ``testing`` runs the vehicle for tests and
benchmarks (in a thread or a subprocess); the ground-station side is :mod:`icsrl_mav.link`.
The vehicle imports no policy (agents, intent, tracking) and no ground-station code. Security
(signing, per-link routing and rate limits, failsafes): ``docs/security.md``.
"""

from __future__ import annotations

from sim_vehicle.config import VehicleConfig

__all__ = ["VehicleConfig"]
