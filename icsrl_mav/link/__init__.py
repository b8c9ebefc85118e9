"""The ground-station edge: every socket the library opens, and MAVLink bytes made into values.

- ``mavlink``: :func:`~icsrl_mav.link.mavlink.connect` opens the ecosystem's connection strings
  (``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P``, ``tcpin:H:P``, a serial path, a ``.tlog`` file).
- ``lockstep``: :class:`~icsrl_mav.link.lockstep.LockstepClient` drives a lockstep vehicle
  (``sim_vehicle --lockstep``) one step request at a time.
- ``clock``: :class:`~icsrl_mav.link.clock.VehicleClock` and :func:`~icsrl_mav.link.clock.wait_for`,
  waits measured in vehicle time for real-time vehicles.
- ``setpoint``: SET_POSITION_TARGET_LOCAL_NED type masks (from pymavlink's enums) and builders.
- ``tlog``: the ``.tlog`` format, writer and reader (no sockets; the vehicle writes its log with it).

Nothing here imports agents, torch, tracking or the vehicle. Submodules are imported one by one
(``from icsrl_mav.link.mavlink import connect``), so reading a tlog does not open pymavlink's
connection machinery.
"""
