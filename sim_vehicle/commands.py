"""The command protocol: COMMAND_LONG, COMMAND_INT and SET_MODE, read and acknowledged.

:class:`CommandService` turns each MAV_CMD into a call on the vehicle (arm, a mode, take-off
through the personality, "go here", a lockstep step) and answers with COMMAND_ACK on the link
that asked; an unknown command is MAV_RESULT_UNSUPPORTED. It reads the wire (which param is
what, degE7 or degrees); what a command does is the vehicle's (:mod:`sim_vehicle.vehicle`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.channel import Router
from sim_vehicle.config import LOCKSTEP_STEP_CMD, VehicleConfig
from sim_vehicle.personality import Autopilot

CommandHandler = Callable[[tuple[float, ...], mav.MAVLink_message], "int | None"]
"""A MAV_CMD handler: (its seven params, the message) -> MAV_RESULT to acknowledge (None: it
acknowledged itself)."""

ARM_FORCE_MAGIC = 2989
DISARM_FORCE_MAGIC = 21196
MAX_STEP_REQUEST_S = 600.0
"""Longest vehicle time one lockstep request may ask for."""
GLOBAL_AMSL_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)


class Commanded(Protocol):
    """The vehicle as commands drive it."""

    config: VehicleConfig
    lockstep: bool
    autopilot: Autopilot

    @property
    def time_boot_ms(self) -> int: ...

    def set_mode(self, mode: int) -> bool: ...

    def arm(self, force: bool = False) -> int: ...

    def disarm(self, force: bool = False) -> int: ...

    def fly_to(self, lat_deg: float, lon_deg: float, alt_m: float, amsl: bool, yaw_deg: float) -> int:
        """Fly to a point in GUIDED (NaN ``alt_m``: at the present altitude; NaN ``yaw_deg``: any yaw)."""
        ...

    def advance(self, duration_s: float) -> None: ...

    def text(self, severity: int, text: str) -> None: ...


class CommandService:
    """COMMAND_LONG / COMMAND_INT (one table of MAV_CMD handlers) and SET_MODE."""

    def __init__(self, vehicle: Commanded, router: Router, more: dict[int, CommandHandler]) -> None:
        """``more``: further commands served by other parts (the telemetry's message requests)."""
        self.vehicle = vehicle
        self.router = router
        v = vehicle
        self.table: dict[int, CommandHandler] = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self.on_arm,
            mav.MAV_CMD_NAV_TAKEOFF: lambda p, m: v.autopilot.takeoff(p),
            mav.MAV_CMD_DO_SET_MODE: self.on_set_mode_command,
            mav.MAV_CMD_NAV_LAND: lambda p, m: _result(v.set_mode(mav.COPTER_MODE_LAND)),
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, m: _result(v.set_mode(mav.COPTER_MODE_RTL)),
            **more,
            mav.MAV_CMD_DO_REPOSITION: self.on_reposition,
            LOCKSTEP_STEP_CMD: self.on_step,
        }

    def handlers(self) -> dict[str, Callable[[mav.MAVLink_message], None]]:
        return {"COMMAND_LONG": self.on_command_long, "COMMAND_INT": self.on_command_int, "SET_MODE": self.on_set_mode}

    def ack(self, src: mav.MAVLink_message, command: int, result: int, result_param2: int = 0) -> None:
        self.router.reply(
            mav.MAVLink_command_ack_message(
                command, result, 0, result_param2, src.get_srcSystem(), src.get_srcComponent()
            )
        )

    def on_set_mode(self, msg: mav.MAVLink_message) -> None:
        result = self.vehicle.autopilot.set_custom_mode(int(msg.custom_mode))
        # ArduPilot acknowledges SET_MODE with a COMMAND_ACK whose command is the message id (PX4 too).
        self.ack(msg, mav.MAVLINK_MSG_ID_SET_MODE, result)

    def on_command_long(self, msg: mav.MAVLink_message) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self.command(msg, int(msg.command), params)

    def on_command_int(self, msg: mav.MAVLink_message) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self.command(msg, int(msg.command), params)

    def command(self, msg: mav.MAVLink_message, command: int, p: tuple[float, ...]) -> None:
        handler = self.table.get(command)
        if handler is None:
            self.ack(msg, command, mav.MAV_RESULT_UNSUPPORTED)
            return
        result = handler(p, msg)
        if result is not None:
            self.ack(msg, command, result)

    def on_set_mode_command(self, p: tuple[float, ...], msg: mav.MAVLink_message) -> int:
        if not math.isfinite(p[0]) or not math.isfinite(p[1]) or not int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        return self.vehicle.autopilot.set_mode_command(p)

    def on_arm(self, p: tuple[float, ...], msg: mav.MAVLink_message) -> int:
        if p[0] == 1.0:
            return self.vehicle.arm(force=p[1] == ARM_FORCE_MAGIC)
        if p[0] == 0.0:
            return self.vehicle.disarm(force=p[1] == DISARM_FORCE_MAGIC)
        return mav.MAV_RESULT_DENIED

    def on_reposition(self, p: tuple[float, ...], msg: mav.MAVLink_message) -> int:
        """DO_REPOSITION (a ground station's "go here"): fly to lat/lon/alt in GUIDED, as ArduCopter.

        COMMAND_INT carries degE7 in x/y and its frame; COMMAND_LONG degrees, altitude relative.
        """
        if msg.get_type() == "COMMAND_INT":
            lat, lon, frame = p[4] * 1e-7, p[5] * 1e-7, int(msg.frame)
        else:
            lat, lon, frame = p[4], p[5], mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return mav.MAV_RESULT_DENIED
        if math.isfinite(p[1]) and int(p[1]) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            self.vehicle.set_mode(mav.COPTER_MODE_GUIDED)
        return self.vehicle.fly_to(lat, lon, p[6], frame in GLOBAL_AMSL_FRAMES, p[3])

    def on_step(self, p: tuple[float, ...], msg: mav.MAVLink_message) -> int | None:
        """Lockstep: advance ``p1`` steps (default 1) of ``p2`` seconds (default scenario dt_s)."""
        v = self.vehicle
        if not v.lockstep:
            v.text(mav.MAV_SEVERITY_WARNING, "Step: vehicle not in lockstep")
            return mav.MAV_RESULT_DENIED
        steps = int(p[0]) if math.isfinite(p[0]) and p[0] >= 1 else 1
        step_s = p[1] if math.isfinite(p[1]) and p[1] > 0 else v.config.scenario.dt_s
        if steps * step_s > MAX_STEP_REQUEST_S:
            v.text(mav.MAV_SEVERITY_WARNING, f"Step: {steps} x {step_s:g} s exceeds {MAX_STEP_REQUEST_S:g} s")
            return mav.MAV_RESULT_DENIED
        with self.router.world_news():  # what the ticks report is nobody's reply
            for _ in range(steps):
                v.advance(step_s)
        self.ack(msg, LOCKSTEP_STEP_CMD, mav.MAV_RESULT_ACCEPTED, result_param2=v.time_boot_ms)
        return None


def _result(ok: bool) -> int:
    return mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_FAILED
