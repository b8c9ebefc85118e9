"""Autopilot personalities: which vehicles we fly, and how to get one into guided flight.

From the HEARTBEAT's ``autopilot`` and ``type`` fields:

- ArduPilot Copter (``MAV_AUTOPILOT_ARDUPILOTMEGA`` with a rotorcraft type; ``sim_vehicle``
  is one): GUIDED (custom mode 4) by COMMAND_LONG DO_SET_MODE, arm (400), takeoff (22), then
  wait for the altitude; its GUID_TIMEOUT holds the vehicle if the setpoint stream stops.
  Exit modes: LOITER (hold), LAND, RTL.
- Anything else: :class:`UnsupportedVehicle` naming the autopilot and the vehicle type.

The real-vehicle guard: a vehicle counts as simulated if it has a ``SIM_*`` parameter
(ArduPilot SITL's ``SIM_SPEEDUP``, ``sim_vehicle``'s ``SIM_SEED``).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import IcsrlError, LinkError
from icsrl_mav.link.session import Session
from icsrl_mav.link.telemetry import VehicleIdentity

COPTER_TYPES = frozenset(
    {
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_TYPE_HEXAROTOR,
        mav.MAV_TYPE_OCTOROTOR,
        mav.MAV_TYPE_TRICOPTER,
        mav.MAV_TYPE_COAXIAL,
        mav.MAV_TYPE_HELICOPTER,
        mav.MAV_TYPE_DODECAROTOR,
        mav.MAV_TYPE_DECAROTOR,
    }
)
SIM_PARAMS = ("SIM_SPEEDUP", "SIM_SEED")
"""One of them answers on a simulated ArduPilot (SITL) or on ``sim_vehicle``."""
EXIT_MODES = {"hold": mav.COPTER_MODE_LOITER, "land": mav.COPTER_MODE_LAND, "rtl": mav.COPTER_MODE_RTL}
ALTITUDE_TOLERANCE_M = 1.0
TAKEOFF_VEHICLE_S_PER_M = 2.0
"""Vehicle-time budget of a take-off: this much per metre of altitude, plus 10 s."""


class UnsupportedVehicle(IcsrlError):
    """The vehicle is not one we can fly (autopilot / type), or refused by the real-vehicle guard."""


def check_supported(vehicle: VehicleIdentity | None) -> VehicleIdentity:
    """The vehicle if we can fly it; :class:`UnsupportedVehicle` naming autopilot and type otherwise."""
    if vehicle is None:
        raise UnsupportedVehicle("no vehicle HEARTBEAT received")
    if vehicle.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and vehicle.vehicle_type in COPTER_TYPES:
        return vehicle
    raise UnsupportedVehicle(
        f"unsupported vehicle: autopilot {vehicle.autopilot_name}, type {vehicle.type_name} "
        "(supported: ArduPilot Copter; PX4 is planned, see docs/fly.md)"
    )


def is_simulated(session: Session) -> bool:
    """True if the vehicle has one of :data:`SIM_PARAMS`."""
    return any(session.param(name) is not None for name in SIM_PARAMS)


def guard_real_vehicle(session: Session, allow_real_vehicle: bool) -> bool:
    """Refuse a vehicle that does not look simulated unless allowed; returns whether it is simulated."""
    simulated = is_simulated(session)
    if not simulated and not allow_real_vehicle:
        raise UnsupportedVehicle(
            "this vehicle has no SIM_* parameters: it looks like a real aircraft. "
            "Refusing to fly it; pass --allow-real-vehicle if you mean it"
        )
    return simulated


def _accepted(session: Session, what: str, command: int, *params: float) -> None:
    ack = session.command(command, *params)
    if ack.result != mav.MAV_RESULT_ACCEPTED:
        texts = "; ".join(session.telemetry.texts[-3:])
        raise LinkError(f"{what} refused (MAV_RESULT {ack.result}){': ' + texts if texts else ''}")


def set_mode(session: Session, custom_mode: int) -> None:
    """DO_SET_MODE with a custom mode (ArduCopter numbering)."""
    _accepted(
        session,
        f"mode {custom_mode}",
        mav.MAV_CMD_DO_SET_MODE,
        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode,
    )


def wait_ready(session: Session, within_vehicle_s: float = 30.0, poll_s: float = 0.5) -> None:
    """Wait (vehicle time) until the vehicle is armable: ArduPilot reports MAV_STATE_STANDBY."""
    start = session.telemetry.t_s
    while True:
        v = session.telemetry.vehicle
        if v is not None and v.system_status in (mav.MAV_STATE_STANDBY, mav.MAV_STATE_ACTIVE):
            return
        if session.telemetry.t_s - start > within_vehicle_s:
            raise LinkError(f"vehicle not ready after {within_vehicle_s} s of vehicle time")
        session.advance(poll_s)


def take_off(session: Session, altitude_m: float, poll_s: float = 0.5) -> float:
    """GUIDED, arm, NAV_TAKEOFF to ``altitude_m`` above home; wait (vehicle time) until there.

    Returns the vehicle seconds the climb took. Raises :class:`LinkError` with the measured
    altitude if the budget (``TAKEOFF_VEHICLE_S_PER_M`` per metre + 10 s) runs out.
    """
    wait_ready(session)
    set_mode(session, mav.COPTER_MODE_GUIDED)
    _accepted(session, "arming", mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    _accepted(session, "take-off", mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)
    budget = TAKEOFF_VEHICLE_S_PER_M * altitude_m + 10.0
    start = session.telemetry.t_s
    while True:
        alt = -session.telemetry.down_m
        if alt >= altitude_m - ALTITUDE_TOLERANCE_M:
            return session.telemetry.t_s - start
        if session.telemetry.t_s - start > budget:
            raise LinkError(f"take-off reached {alt:.1f} m after {budget:.0f} s of vehicle time (< {altitude_m} m)")
        session.advance(poll_s)


def leave(session: Session, on_exit: str) -> None:
    """Hold, land or return (``EXIT_MODES``); never leaves the vehicle flying the last setpoint."""
    set_mode(session, EXIT_MODES[on_exit])
