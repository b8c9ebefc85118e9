"""Opening a session on a vehicle: connect, identify it, apply the real-vehicle guard, pick the clock.

A simulated vehicle that accepts the lockstep step request (``sim_vehicle --lockstep``) is
stepped (:class:`~icsrl_mav.link.session.LockstepSession`); anything else runs on its own clock
(:class:`~icsrl_mav.link.session.RealtimeSession`).
"""

from __future__ import annotations

from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link import autopilot
from icsrl_mav.link.mavlink import connect
from icsrl_mav.link.session import LockstepSession, RealtimeSession, Session

LOCKSTEP_START_STREAMS = ("HOME_POSITION", "LOCAL_POSITION_NED", "ATTITUDE", "NAMED_VALUE_FLOAT", "ADSB_VEHICLE")


def open_session(
    address: str,
    *,
    allow_real_vehicle: bool = False,
    tlog_path: Path | None = None,
    heartbeat_wall_s: float = 10.0,
    signing_key: bytes | None = None,
) -> Session:
    """Connect, check the vehicle and the guard, and return the right session (lockstep or not).
    With ``signing_key`` the link is MAVLink2-signed both ways (``link.mavlink.enable_signing``).

    Raises :class:`~icsrl_mav.link.autopilot.UnsupportedVehicle` (an unsupported autopilot or
    type, or a real vehicle without ``allow_real_vehicle``) and :class:`LinkError`.
    """
    conn = connect(address, wait_heartbeat_s=heartbeat_wall_s, signing_key=signing_key)
    session: Session = RealtimeSession(conn, tlog_path, address=address)
    try:
        heartbeat = conn.messages.get("HEARTBEAT")
        if heartbeat is not None:
            session.take(heartbeat)  # the frame pymavlink's wait consumed
        autopilot.check_supported(session.telemetry.vehicle)
        simulated = autopilot.guard_real_vehicle(session, allow_real_vehicle)
        if simulated and hasattr(conn.port, "recv"):
            try:
                ack = session.command(mav.MAV_CMD_USER_1, 1, 0.05)  # the lockstep step request
            except LinkError:
                ack = None  # a simulator that does not answer it: not a lockstep vehicle
            if ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED:
                telemetry, tlog = session.telemetry, session.tlog
                session.tlog = None
                session = LockstepSession(conn, address=address)
                session.telemetry, session.tlog = telemetry, tlog
    except BaseException:
        session.close()
        raise
    return session


def request_lockstep_state(session: Session) -> None:
    """Ask for the current state at once (a lockstep vehicle sends nothing until stepped)."""
    for name in LOCKSTEP_START_STREAMS:
        session.command(mav.MAV_CMD_REQUEST_MESSAGE, getattr(mav, f"MAVLINK_MSG_ID_{name}"))
