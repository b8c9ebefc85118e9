"""A lightweight MAVLink SITL vehicle (ArduCopter semantics) on one world of ``icsrl_mav.world``.

Run it with ``python -m sim_vehicle`` or ``icsrl sim``; see ``docs/sim_vehicle.md``.

Layers, outermost first:

- ``server``: sockets, the real-time / lockstep clock, the tlog (the only I/O).
- ``vehicle``: the autopilot: decodes nothing itself, takes pymavlink messages and vehicle
  time, keeps modes/arming/setpoints, emits messages. Deterministic for a seed.
- ``dynamics``: multicopter point-mass model tracking position/velocity/acceleration setpoints
  under speed, acceleration and yaw-rate limits (pure math).
- ``scenario_link``: places the vehicle in the world (home = the world's start position),
  steps the hostiles, reports scenario events and the hostiles the sensor sees.
"""

from __future__ import annotations

from sim_vehicle.config import VehicleConfig

__all__ = ["VehicleConfig"]
