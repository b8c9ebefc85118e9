"""Telemetry: each link's streams at its own rates, and the messages a ground station asks for.

:class:`Streams` builds stream messages from the vehicle's state (:mod:`sim_vehicle.telemetry`
encodes them), queues the due ones on each channel every physics tick, and serves
REQUEST_MESSAGE, SET_MESSAGE_INTERVAL and GET_MESSAGE_INTERVAL (a rate set on one link changes
that link's streams only).
"""

from __future__ import annotations

import math
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import NedFrame
from icsrl_mav.referee import Referee
from sim_vehicle import telemetry as tm
from sim_vehicle.channel import Router
from sim_vehicle.commands import CommandHandler
from sim_vehicle.config import DEFAULT_RATES_HZ, VehicleConfig
from sim_vehicle.dynamics import KinematicState, Setpoint
from sim_vehicle.params import ParamStore

STREAM_IDS: dict[str, int] = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
STREAM_BY_ID = {v: k for k, v in STREAM_IDS.items()}


class Observed(Protocol):
    """The vehicle as its telemetry reads it."""

    t_s: float
    state: KinematicState
    armed: bool
    mode: int
    landed_state: int
    config: VehicleConfig
    frame: NedFrame
    referee: Referee
    params: ParamStore

    @property
    def time_boot_ms(self) -> int: ...

    @property
    def ready(self) -> bool: ...

    def guided_target(self) -> Setpoint | None:
        """The setpoint flown in GUIDED, its timeout checked now; None unless armed in GUIDED."""
        ...

    def heartbeat(self) -> mav.MAVLink_message: ...


class Streams:
    """The vehicle's telemetry streams and message requests, per channel."""

    def __init__(self, vehicle: Observed, router: Router) -> None:
        self.vehicle = vehicle
        self.router = router

    def command_handlers(self) -> dict[int, CommandHandler]:
        return {
            mav.MAV_CMD_REQUEST_MESSAGE: self.on_request_message,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self.on_set_message_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self.on_get_message_interval,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda p, m: self.send_requested(
                mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            ),
            mav.MAV_CMD_GET_HOME_POSITION: lambda p, m: self.send_requested(mav.MAVLINK_MSG_ID_HOME_POSITION),
        }

    def stream(self) -> None:
        """Queue each channel's due streams (once per physics tick)."""
        t_s = self.vehicle.t_s
        for channel in self.router.channels.values():
            for name in channel.due(t_s):
                channel.outbox.extend(self.build(name))

    def build(self, name: str) -> list[mav.MAVLink_message]:
        """The message(s) of stream ``name`` now (none where it has nothing to say)."""
        v = self.vehicle
        s, t_ms = v.state, v.time_boot_ms
        if name == "HEARTBEAT":
            return [v.heartbeat()]
        if name == "SYS_STATUS":
            return [tm.sys_status(v.ready, max(0, 100 - int(v.referee.episode_time_s / 12)))]
        if name == "SYSTEM_TIME":
            return [tm.system_time(v.config.epoch_unix_s, v.t_s)]
        if name == "GPS_RAW_INT":
            return [tm.gps_raw_int(v.frame, s, v.t_s, v.ready)]
        if name == "GLOBAL_POSITION_INT":
            return [tm.global_position_int(v.frame, s, t_ms)]
        if name == "LOCAL_POSITION_NED":
            return [tm.local_position_ned(s, t_ms)]
        if name == "ATTITUDE":
            return [tm.attitude(s, t_ms)]
        if name == "VFR_HUD":
            return [tm.vfr_hud(v.frame, s, v.armed)]
        if name == "HOME_POSITION":
            return [tm.home_position(v.frame, v.t_s)] if v.ready else []
        if name == "EXTENDED_SYS_STATE":
            return [tm.extended_sys_state(v.landed_state)]
        if name == "POSITION_TARGET_LOCAL_NED":
            setpoint = v.guided_target()
            return [] if setpoint is None else [tm.position_target_local_ned(setpoint, t_ms)]
        if name == "NAMED_VALUE_FLOAT":
            return list(tm.scenario_values(v.referee, t_ms))
        if name == "ADSB_VEHICLE":
            alt = v.params["SIM_ADSB_ALT_M"]
            return [tm.adsb_vehicle(v.frame, h, alt) for h in v.referee.visible_hostiles()]
        return []

    def on_request_message(self, p: tuple[float, ...], msg: mav.MAVLink_message) -> int:
        if not math.isfinite(p[0]):
            return mav.MAV_RESULT_DENIED
        return self.send_requested(int(p[0]))

    def send_requested(self, msg_id: int) -> int:
        """Reply with message ``msg_id`` (AUTOPILOT_VERSION or a stream's); a MAV_RESULT."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.router.reply(tm.autopilot_version(uid=self.vehicle.config.system_id))
            return mav.MAV_RESULT_ACCEPTED
        name = STREAM_BY_ID.get(msg_id)
        if name is None:
            return mav.MAV_RESULT_DENIED
        for m in self.build(name):
            self.router.reply(m)
        return mav.MAV_RESULT_ACCEPTED

    def on_set_message_interval(self, p: tuple[float, ...], msg: mav.MAVLink_message) -> int:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return mav.MAV_RESULT_DENIED
        name = STREAM_BY_ID.get(int(p[0]))
        channel = self.router.asking_channel()
        if name is None or channel is None:
            return mav.MAV_RESULT_DENIED
        v = self.vehicle
        channel.set_interval_us(name, p[1], v.t_s, v.config.physics_dt_s)  # this link's stream only
        return mav.MAV_RESULT_ACCEPTED

    def on_get_message_interval(self, p: tuple[float, ...], msg: mav.MAVLink_message) -> int:
        name = STREAM_BY_ID.get(int(p[0])) if math.isfinite(p[0]) else None
        channel = self.router.asking_channel()
        if name is None or channel is None:
            return mav.MAV_RESULT_DENIED
        interval = channel.intervals_s[name]
        self.router.reply(mav.MAVLink_message_interval_message(int(p[0]), int(interval * 1e6) if interval else -1))
        return mav.MAV_RESULT_ACCEPTED
