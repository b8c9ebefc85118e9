"""Autopilot personalities: which vehicles we fly, and how to get one into guided flight.

From the HEARTBEAT's ``autopilot`` and ``type`` fields:

- ArduPilot Copter (``MAV_AUTOPILOT_ARDUPILOTMEGA`` with a rotorcraft type; ``sim_vehicle``
  is one): GUIDED (custom mode 4) by COMMAND_LONG DO_SET_MODE, arm (400), takeoff (22), then
  wait for the altitude; its GUID_TIMEOUT holds the vehicle if the setpoint stream stops.
  Exit modes: LOITER (hold), LAND, RTL.
- PX4 multicopters (``MAV_AUTOPILOT_PX4``): arm, NAV_TAKEOFF (param7 = altitude AMSL), wait for
  the altitude; at the mission start, stream setpoints above 2 Hz for at least 1 s, then
  OFFBOARD (main mode 6 in DO_SET_MODE's param2), as PX4 requires; its COM_OF_LOSS_T failsafe
  holds the vehicle if the stream stops. Exit modes: AUTO.LOITER, AUTO.LAND, AUTO.RTL.
- Anything else: :class:`UnsupportedVehicle` naming the autopilot and the vehicle type.

The real-vehicle guard: a vehicle counts as simulated if it has a ``SIM_*`` parameter
(ArduPilot SITL's ``SIM_SPEEDUP``, ``sim_vehicle``'s ``SIM_SEED``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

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
SIM_PARAMS = ("SIM_SPEEDUP", "SIM_SEED", "SIH_VEHICLE_TYPE", "SIM_BAT_DRAIN")
"""Parameters only a simulator has: ArduPilot SITL and ``sim_vehicle`` (SIM_*), PX4's SIH
simulator (SIH_*) and PX4 SITL's simulated battery (SIM_BAT_DRAIN). One answer is enough."""
SIM_GUARD_S = 2.5
"""Wall seconds the real-vehicle guard waits for any of them (asked all at once, twice)."""
EXIT_MODES = {"hold": mav.COPTER_MODE_LOITER, "land": mav.COPTER_MODE_LAND, "rtl": mav.COPTER_MODE_RTL}
ALTITUDE_TOLERANCE_M = 1.0
TAKEOFF_VEHICLE_S_PER_M = 2.0
"""Vehicle-time budget of a take-off: this much per metre of altitude, plus 10 s."""


class UnsupportedVehicle(IcsrlError):
    """The vehicle is not one we can fly (autopilot / type), or refused by the real-vehicle guard."""


class CommandRefused(IcsrlError):
    """The vehicle refused a command of the sequence (mode, arming, take-off): the mission is not flown."""


PX4_AUTO, PX4_OFFBOARD = 4, 6
PX4_SUB_LOITER, PX4_SUB_RTL, PX4_SUB_LAND = 3, 5, 6
PX4_EXIT_MODES = {"hold": (PX4_AUTO, PX4_SUB_LOITER), "land": (PX4_AUTO, PX4_SUB_LAND), "rtl": (PX4_AUTO, PX4_SUB_RTL)}
OFFBOARD_PRESTREAM_S = 1.2
"""Vehicle seconds of setpoints streamed before asking for OFFBOARD (PX4 wants at least 1 s)."""


def is_px4(vehicle: VehicleIdentity | None) -> bool:
    return vehicle is not None and vehicle.autopilot == mav.MAV_AUTOPILOT_PX4


def px4_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(vehicle: VehicleIdentity) -> str:
    """The name of ``vehicle``'s HEARTBEAT custom mode: PX4's (``OFFBOARD``, ``LOITER``, ...) or
    ArduPilot's for its vehicle type (``GUIDED``, ``LAND``, ...); the number where it has none."""
    from pymavlink import mavutil

    if is_px4(vehicle):
        return str(mavutil.interpret_px4_mode(0, vehicle.custom_mode))
    names = mavutil.mode_mapping_bynumber(vehicle.vehicle_type) or {}
    return str(names.get(vehicle.custom_mode, vehicle.custom_mode))


def in_guided(vehicle: VehicleIdentity | None) -> bool:
    """Flying on our setpoints: ArduPilot GUIDED, PX4 OFFBOARD."""
    if vehicle is None:
        return False
    if is_px4(vehicle):
        return px4_mode(vehicle.custom_mode)[0] == PX4_OFFBOARD
    return vehicle.custom_mode == mav.COPTER_MODE_GUIDED


def check_supported(vehicle: VehicleIdentity | None) -> VehicleIdentity:
    """The vehicle if we can fly it; :class:`UnsupportedVehicle` naming autopilot and type otherwise."""
    if vehicle is None:
        raise UnsupportedVehicle("no vehicle HEARTBEAT received")
    known = vehicle.autopilot in (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_AUTOPILOT_PX4)
    if known and vehicle.vehicle_type in COPTER_TYPES:
        return vehicle
    raise UnsupportedVehicle(
        f"unsupported vehicle: autopilot {vehicle.autopilot_name}, type {vehicle.type_name} "
        "(supported: ArduPilot and PX4 multicopters)"
    )


def is_simulated(session: Session) -> bool:
    """True if the vehicle answers for one of :data:`SIM_PARAMS` within :data:`SIM_GUARD_S`."""
    return session.first_param(SIM_PARAMS, SIM_GUARD_S) is not None


def guard_real_vehicle(session: Session, allow_real_vehicle: bool) -> bool:
    """Refuse a vehicle that does not look simulated unless allowed; returns whether it is simulated."""
    simulated = is_simulated(session)
    if not simulated and not allow_real_vehicle:
        raise UnsupportedVehicle(
            f"this vehicle answered for none of {', '.join(SIM_PARAMS)} within {SIM_GUARD_S:g} s: it looks "
            "like a real aircraft (or the link drops its answers, or it signs its frames and no "
            "--signing-key-file was given). Refusing to fly it; pass --allow-real-vehicle if you mean it"
        )
    return simulated


ARM_RETRY_S = 2.0
ARM_BUDGET_S = 30.0
"""Arming is retried every 2 s of vehicle time for up to 30 s (pre-arm checks that pass late)."""


def arm(session: Session) -> None:
    """Arm, retrying while the vehicle refuses for up to ``ARM_BUDGET_S`` of vehicle time."""
    start = session.telemetry.t_s
    while True:
        try:
            _accepted(session, "arming", mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            return
        except CommandRefused:
            if session.telemetry.t_s - start > ARM_BUDGET_S:
                raise
        session.advance(ARM_RETRY_S)


def _accepted(session: Session, what: str, command: int, *params: float) -> None:
    ack = session.command(command, *params)
    if ack.result != mav.MAV_RESULT_ACCEPTED:
        texts = "; ".join(session.telemetry.texts[-3:])
        raise CommandRefused(f"{what} refused (MAV_RESULT {ack.result}){': ' + texts if texts else ''}")


def set_mode(session: Session, custom_mode: int) -> None:
    """DO_SET_MODE with a custom mode (ArduCopter numbering)."""
    _accepted(
        session,
        f"mode {custom_mode}",
        mav.MAV_CMD_DO_SET_MODE,
        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode,
    )


def wait_ready(session: Session, within_vehicle_s: float = 120.0, poll_s: float = 0.5) -> None:
    """Wait (vehicle time) until the vehicle is armable: STANDBY, a local position, and the
    PREARM_CHECK health bit where SYS_STATUS reports it (ArduPilot SITL sets its EKF origin about
    40 s after start).

    PX4 after a flight that ended in LAND stays disarmed in OFFBOARD (or LAND) and reports
    STANDBY again only once back in Hold: such a vehicle is put in Hold (AUTO.LOITER) first.
    """
    tel = session.telemetry
    start = tel.t_s
    put_in_hold = False
    while True:
        v = tel.vehicle
        standby = v is not None and v.system_status in (mav.MAV_STATE_STANDBY, mav.MAV_STATE_ACTIVE)
        if standby and tel.own is not None and tel.prearm_ok is not False:
            return
        if v is not None and not standby and not put_in_hold and is_px4(v) and not v.armed:
            if px4_mode(v.custom_mode) != PX4_EXIT_MODES["hold"]:
                set_px4_mode(session, *PX4_EXIT_MODES["hold"])
            put_in_hold = True
        if tel.t_s - start > within_vehicle_s:
            raise CommandRefused(
                f"vehicle not ready to arm after {within_vehicle_s:.0f} s of vehicle time (status "
                f"{None if v is None else v.system_status}, position {'yes' if tel.own else 'no'}, "
                f"prearm {tel.prearm_ok})"
            )
        session.advance(poll_s)


def take_off(session: Session, altitude_m: float, poll_s: float = 0.5) -> float:
    """GUIDED, arm, NAV_TAKEOFF to ``altitude_m`` above home; wait (vehicle time) until there.

    Returns the vehicle seconds the climb took. Raises :class:`LinkError` with the measured
    altitude if the budget (``TAKEOFF_VEHICLE_S_PER_M`` per metre + 10 s) runs out.
    """
    wait_ready(session)
    if is_px4(session.telemetry.vehicle):
        home = session.telemetry.home
        if home is None:
            raise LinkError("PX4 take-off needs the home position (HOME_POSITION not received)")
        arm(session)
        _accepted(
            session, "take-off", mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, home.alt_m + altitude_m
        )
    else:
        set_mode(session, mav.COPTER_MODE_GUIDED)
        arm(session)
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


def set_px4_mode(session: Session, main: int, sub: int) -> None:
    _accepted(
        session, f"PX4 mode {main}/{sub}", mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub
    )


def enter_offboard(session: Session, send_hold: Callable[[], None], tick_s: float) -> None:
    """PX4: stream ``send_hold`` every ``tick_s`` for ``OFFBOARD_PRESTREAM_S`` of vehicle time, then
    OFFBOARD. ArduPilot (already in GUIDED): nothing to do."""
    if not is_px4(session.telemetry.vehicle):
        return
    if tick_s > 0.5:
        raise LinkError(f"PX4 needs setpoints above 2 Hz before OFFBOARD; the stream runs every {tick_s} s")
    start = session.telemetry.t_s
    while session.telemetry.t_s - start < OFFBOARD_PRESTREAM_S:
        send_hold()
        session.advance(tick_s)
    send_hold()
    set_px4_mode(session, PX4_OFFBOARD, 0)


def leave(session: Session, on_exit: str) -> None:
    """Hold, land or return; never leaves the vehicle flying the last setpoint."""
    if is_px4(session.telemetry.vehicle):
        set_px4_mode(session, *PX4_EXIT_MODES[on_exit])
    else:
        set_mode(session, EXIT_MODES[on_exit])


TOP_SPEED_PARAMS = (("SIM_SPD_XY_MS", 1.0), ("WPNAV_SPEED", 0.01), ("MPC_XY_VEL_MAX", 1.0))
"""Where a vehicle tells its horizontal top speed, with the factor to m/s: sim_vehicle, ArduCopter
(cm/s; measured on SITL it also flies faster setpoints at about this speed), PX4."""


def vehicle_top_speed(session: Session) -> tuple[str, float] | None:
    """``(parameter, m/s)`` of the vehicle's horizontal speed limit, or None if it reports none."""
    for name, factor in TOP_SPEED_PARAMS:
        value = session.param(name)
        if value is not None and value > 0:
            return name, value * factor
    return None


STREAMS_HZ = {
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 10.0,
    "ATTITUDE": 10.0,
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
}
"""What the live loop needs, asked for by SET_MESSAGE_INTERVAL: ArduPilot and PX4 send a ground
station only the streams it asks for (or their SRx_/MAV_ defaults)."""


def request_streams(session: Session) -> list[str]:
    """Ask for :data:`STREAMS_HZ` and for HOME_POSITION once; returns the requests refused."""
    refused = []
    for name, rate_hz in STREAMS_HZ.items():
        msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name}")
        try:
            ack = session.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
        except LinkError:
            refused.append(f"{name} (no answer)")
            continue
        if ack.result != mav.MAV_RESULT_ACCEPTED:
            refused.append(f"{name} (MAV_RESULT {ack.result})")
    try:
        session.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    except LinkError:
        refused.append("HOME_POSITION (no answer)")
    return refused
