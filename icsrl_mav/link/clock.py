"""Vehicle time as telemetry tells it, and waits measured in it.

A real-time vehicle (ArduPilot SITL at a speed-up, ``sim_vehicle --speedup K``, a real
autopilot) stamps its messages with ``time_boot_ms``. :class:`VehicleClock` follows the largest
stamp seen; :func:`wait_for` gives a condition a budget in vehicle seconds, so a wait means the
same on a loaded machine as on an idle one. Its wall-clock cap only catches a vehicle that
stopped sending altogether, and is reported as an error, not as "condition not met".
"""

from __future__ import annotations

import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mavlink import mavutil

RECV_POLL_S = 0.2
"""Longest a single read blocks, so the wall-clock cap is checked this often."""


class VehicleClock:
    """The vehicle's time from the ``time_boot_ms`` of the messages passed to :meth:`update`."""

    def __init__(self) -> None:
        self.time_boot_ms = 0

    def update(self, msg: mav.MAVLink_message) -> None:
        t = getattr(msg, "time_boot_ms", None)
        if t is not None and t > self.time_boot_ms:
            self.time_boot_ms = t

    @property
    def t_s(self) -> float:
        return self.time_boot_ms / 1000.0


def wait_for(
    conn: mavutil.mavfile,
    clock: VehicleClock,
    done: Callable[[mav.MAVLink_message], bool],
    within_vehicle_s: float,
    wall_cap_s: float,
) -> mav.MAVLink_message | None:
    """The first message with ``done(msg)`` within ``within_vehicle_s`` of vehicle time, else None.

    Every message read updates ``clock``. Raises :class:`LinkError` if ``wall_cap_s`` of wall
    time pass first (the vehicle stopped talking, or runs far slower than expected): that says
    nothing about the condition, so it is not answered with None.
    """
    start_s = clock.t_s
    wall_deadline = time.monotonic() + wall_cap_s
    while time.monotonic() < wall_deadline:
        msg = conn.recv_match(blocking=True, timeout=RECV_POLL_S)  # None on timeout
        if msg is None:
            continue
        clock.update(msg)
        if done(msg):
            return msg
        if clock.t_s - start_s > within_vehicle_s:
            return None
    raise LinkError(
        f"wall-clock cap {wall_cap_s} s reached after {clock.t_s - start_s:.1f} s of vehicle time "
        f"(waiting up to {within_vehicle_s} s of vehicle time)"
    )
