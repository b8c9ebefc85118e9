"""The autopilot: ArduCopter-like modes, arming, take-off, guided setpoints, failsafes, physics.

No sockets and no wall clock: :meth:`Vehicle.handle` takes a decoded pymavlink message and
the channel (link) it came in on, :meth:`Vehicle.advance` moves vehicle time, and everything to
send is appended to the channels' outboxes (:mod:`sim_vehicle.channel`, drained by the server):
a reply to the asking channel, an event to all, each channel's streams at its own rates.
A vehicle driven without a server has one channel, :data:`DEFAULT_CHANNEL`, whose queue is
:attr:`Vehicle.outbox`. Same seed, same inputs -> same outputs.

The vehicle is composed of parts, each made once here: the :class:`~sim_vehicle.channel.Router`
(where messages go), the personality (:mod:`sim_vehicle.personality`: ArduPilot or PX4, chosen
from ``VehicleConfig.autopilot`` in :data:`PERSONALITIES`), the command protocol
(:mod:`sim_vehicle.commands`), the protocol services (:mod:`sim_vehicle.services`: parameters,
mission, MAVFTP, TIMESYNC) and the telemetry streams (:mod:`sim_vehicle.streams`). Each sees the
vehicle through a small protocol of its own, so none imports this module.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import NedFrame
from icsrl_mav.referee import FriendlyFix, Referee
from sim_vehicle import telemetry as tm
from sim_vehicle.ardupilot import ArduPilot
from sim_vehicle.channel import DEFAULT_CHANNEL as DEFAULT_CHANNEL
from sim_vehicle.channel import Router
from sim_vehicle.commands import ARM_FORCE_MAGIC as ARM_FORCE_MAGIC
from sim_vehicle.commands import DISARM_FORCE_MAGIC as DISARM_FORCE_MAGIC
from sim_vehicle.commands import CommandService
from sim_vehicle.config import VehicleConfig
from sim_vehicle.dynamics import KinematicState, Limits, Setpoint, hold_at, step
from sim_vehicle.params import ParamStore, initial_values
from sim_vehicle.personality import Autopilot
from sim_vehicle.px4 import Px4
from sim_vehicle.services import LinkServices, MissionService, ParamService
from sim_vehicle.setpoints import Decoded, decode_global, decode_local
from sim_vehicle.streams import STREAM_BY_ID as STREAM_BY_ID
from sim_vehicle.streams import STREAM_IDS as STREAM_IDS
from sim_vehicle.streams import Streams

# ArduCopter custom modes we fly.
STABILIZE, GUIDED, LOITER = mav.COPTER_MODE_STABILIZE, mav.COPTER_MODE_GUIDED, mav.COPTER_MODE_LOITER
RTL, LAND, BRAKE = mav.COPTER_MODE_RTL, mav.COPTER_MODE_LAND, mav.COPTER_MODE_BRAKE
MODE_NAMES = {STABILIZE: "STABILIZE", GUIDED: "GUIDED", LOITER: "LOITER", RTL: "RTL", LAND: "LAND", BRAKE: "BRAKE"}
NOT_ARMABLE = {RTL, LAND}

SEV_CRITICAL, SEV_WARNING, SEV_INFO = mav.MAV_SEVERITY_CRITICAL, mav.MAV_SEVERITY_WARNING, mav.MAV_SEVERITY_INFO
CLIP_REPORT_INTERVAL_S = 5.0
OUTPUT_BATCH = 16

GCS_FAILSAFE_MODES = {4: LAND, 5: LAND, 7: BRAKE}
"""FS_GCS_ENABLE -> mode (ArduCopter's numbering: 4 "SmartRTL or LAND" and 5 LAND land, 7 "BRAKE or
LAND" brakes; 1, 2, 3 and 6, RTL and its SmartRTL / mission variants, are RTL here)."""

PERSONALITIES: dict[str, type[ArduPilot] | type[Px4]] = {"ardupilot": ArduPilot, "px4": Px4}
"""``VehicleConfig.autopilot`` -> its personality (:mod:`sim_vehicle.personality`)."""


class Vehicle:
    """One simulated multicopter on one scenario world."""

    def __init__(self, config: VehicleConfig, lockstep: bool = False) -> None:
        self.config = config
        self.lockstep = lockstep
        self.frame = NedFrame(config.home)
        personality = PERSONALITIES[config.autopilot]
        self.params = ParamStore(initial_values(config), personality.param_specs)
        self.t_s = 0.0
        self._tick_count = 0
        self.state = KinematicState()
        self.armed = False
        self.mode = STABILIZE
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.setpoint: Setpoint = hold_at((0.0, 0.0, 0.0))
        self.setpoint_time_s = 0.0
        self.timed_out = False
        self.takeoff_alt_m: float | None = None
        self.rtl_phase = ""
        self._last_clip_report_s = -math.inf
        self._last_reject_report_s = -math.inf
        self.referee = self._new_referee(config.seed)
        """The scenario world the vehicle flies in (scores its trajectory while armed)."""
        self._limits: Limits | None = None
        self.output_hook: Callable[[], None] | None = None
        """Called after a physics tick that left ``OUTPUT_BATCH`` or more messages queued (the server
        sends them at once, so a client reads telemetry while a long lockstep step is still flown)."""
        self.gcs_last_seen_s: float | None = None
        """Vehicle time of the last HEARTBEAT from the ground station (SYSID_MYGCS); None: never."""
        self.gcs_failsafe = False
        # The parts, made once: where messages go, the personality, the protocol services, telemetry.
        self.router = Router(config.rates_hz)
        """The channels (one per link) and where each message goes."""
        self.autopilot: Autopilot = personality(self)
        """The personality (ArduPilot or PX4): what the vehicle looks like on the wire where they differ."""
        self.param_service = ParamService(self.params, self.autopilot, self.router, self)
        self.streams = Streams(self, self.router)
        commands = CommandService(self, self.router, self.streams.command_handlers())
        self._dispatch: dict[str, Callable[[mav.MAVLink_message], None]] = {
            **commands.handlers(),
            "SET_POSITION_TARGET_LOCAL_NED": self._on_local_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_global_target,
            "HEARTBEAT": self._on_heartbeat,
            **self.param_service.handlers(),
            **MissionService(self.router).handlers(),
            **LinkServices(self.router, lambda: self.t_s).handlers(),
        }
        if config.airborne_alt_m is not None:
            self._start_airborne(config.airborne_alt_m)

    def _new_referee(self, seed: int) -> Referee:
        key = self.config.seed_key
        return Referee(self.config.scenario, seed if key is None else np.random.SeedSequence([seed, key]))  # type: ignore[arg-type]

    def _start_airborne(self, alt_m: float) -> None:
        """Armed in GUIDED at ``alt_m``, flying the world's start velocity; episode clock from t = 0."""
        w = self.referee.world
        speed, heading = float(w.speed[0]), float(w.heading[0])
        s = self.state
        s.down_m, s.yaw_rad = -alt_m, heading
        s.vn_m_s, s.ve_m_s = speed * math.cos(heading), speed * math.sin(heading)
        self.armed, self.mode, self.landed_state = True, GUIDED, mav.MAV_LANDED_STATE_IN_AIR
        self.setpoint = Setpoint(vel_ned_m_s=(s.vn_m_s, s.ve_m_s, 0.0), hold_ned_m=s.pos)
        self.setpoint_time_s = 0.0
        self.referee.report(self._fix())  # the episode clock starts at vehicle time 0

    # ------------------------------------------------------------------------------------
    # state queries
    # ------------------------------------------------------------------------------------
    @property
    def time_boot_ms(self) -> int:
        return round(self.t_s * 1000.0) & 0xFFFFFFFF

    @property
    def ready(self) -> bool:
        return self.t_s >= self.config.ready_after_s

    @property
    def landed(self) -> bool:
        return self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND

    @property
    def limits(self) -> Limits:
        if self._limits is None:
            self._limits = self._make_limits()
        return self._limits

    def _make_limits(self) -> Limits:
        p = self.params
        return Limits(
            speed_xy_max_m_s=p["SIM_SPD_XY_MS"],
            speed_up_max_m_s=p["SIM_SPD_UP_MS"],
            speed_down_max_m_s=p["SIM_SPD_DN_MS"],
            accel_xy_max_m_s2=p["SIM_ACC_XY_MSS"],
            accel_z_max_m_s2=self.config.accel_z_max_m_s2,
            yaw_rate_max_rad_s=math.radians(p["SIM_YAWRATE_DPS"]),
            velocity_tc_s=p["SIM_VEL_TC_S"],
        )

    def system_status(self) -> int:
        if not self.ready:
            return mav.MAV_STATE_BOOT
        return mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY

    # ------------------------------------------------------------------------------------
    # output helpers
    # ------------------------------------------------------------------------------------
    @property
    def outbox(self) -> list[mav.MAVLink_message]:
        """The queue of :data:`DEFAULT_CHANNEL` (a vehicle driven without a server)."""
        return self.router.outbox

    def send(self, msg: mav.MAVLink_message) -> None:
        """Queue ``msg`` on every channel (:meth:`Router.send <sim_vehicle.channel.Router.send>`)."""
        self.router.send(msg)

    def text(self, severity: int, text: str) -> None:
        self.router.send(tm.statustext(severity, text))

    # ------------------------------------------------------------------------------------
    # time
    # ------------------------------------------------------------------------------------
    def advance(self, duration_s: float) -> None:
        """Fly ``duration_s`` of vehicle time in physics ticks (rounded to whole ticks)."""
        n = max(1, round(duration_s * self.config.physics_rate_hz))
        for _ in range(n):
            self.tick()

    def tick(self) -> None:
        """One physics step: mode logic, dynamics, world, telemetry."""
        dt = self.config.physics_dt_s
        sp = self._active_setpoint()
        if self.armed and not self.landed:
            step(self.state, sp, self.limits, dt)
        elif not self.armed and self.state.down_m < 0.0:
            self._fall(dt)
        self._tick_count += 1
        self.t_s = self._tick_count * dt
        self._update_flight_phase()
        self._check_gcs_failsafe()
        self._report_to_referee()
        self.streams.stream()
        if self.output_hook is not None and any(len(ch.outbox) >= OUTPUT_BATCH for ch in self.router.channels.values()):
            self.output_hook()

    def _fix(self) -> FriendlyFix:
        s = self.state
        return FriendlyFix.from_velocity(self.t_s, s.north_m, s.east_m, s.vn_m_s, s.ve_m_s, s.yaw_rad)

    def _report_to_referee(self) -> None:
        """The episode clock runs while armed: report each armed tick, pause it while disarmed."""
        if not self.armed:
            self.referee.pause()
            return
        for ev in self.referee.report(self._fix()):
            self.text(int(ev.severity), ev.text)

    def _fall(self, dt: float) -> None:
        s = self.state
        s.vn_m_s = s.ve_m_s = 0.0
        s.vd_m_s = min(s.vd_m_s + 9.80665 * dt, 30.0)
        s.down_m = min(0.0, s.down_m + s.vd_m_s * dt)
        if s.down_m >= 0.0:
            s.vd_m_s = 0.0
            self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND

    # ------------------------------------------------------------------------------------
    # modes and setpoints
    # ------------------------------------------------------------------------------------
    def _hold_here(self) -> Setpoint:
        s = self.state
        return hold_at((s.north_m, s.east_m, s.down_m))

    def _active_setpoint(self) -> Setpoint:
        if self.mode == GUIDED:
            timeout_s = self.params[self.autopilot.setpoint_timeout_param]
            if (
                not self.timed_out
                and self.setpoint.uses_velocity_or_accel
                and self.t_s - self.setpoint_time_s > timeout_s
            ):
                self.timed_out = True
                self.setpoint = self._stopping_point()
                self.autopilot.setpoint_lost()
            return self.setpoint
        if self.mode == LAND:
            n, e, _ = self.setpoint.hold_ned_m
            return Setpoint(
                pos_ned_m=(n, e, None), vel_ned_m_s=(None, None, self.params["SIM_LAND_SPD_MS"]), hold_ned_m=(n, e, 0.0)
            )
        if self.mode == RTL:
            return self._rtl_setpoint()
        return self.setpoint  # STABILIZE (no sticks), LOITER and BRAKE hold where they stop

    def _stopping_point(self) -> Setpoint:
        """Hold where the vehicle comes to rest braking at half its acceleration limit."""
        s = self.state
        a = 0.5 * self.limits.accel_xy_max_m_s2
        speed = s.ground_speed_m_s
        d = speed * speed / (2.0 * a) if speed > 0 else 0.0
        k = d / speed if speed > 0 else 0.0
        return hold_at((s.north_m + s.vn_m_s * k, s.east_m + s.ve_m_s * k, s.down_m), s.yaw_rad)

    def _rtl_setpoint(self) -> Setpoint:
        s = self.state
        rtl_alt = max(self.params["SIM_RTL_ALT_M"], -self.setpoint.hold_ned_m[2])
        if self.rtl_phase == "climb":
            n, e, _ = self.setpoint.hold_ned_m
            if -s.down_m >= rtl_alt - 0.5:
                self.rtl_phase = "return"
            return hold_at((n, e, -rtl_alt))
        if self.rtl_phase == "return":
            if math.hypot(s.north_m, s.east_m) < 1.0 and s.ground_speed_m_s < 0.5:
                self.rtl_phase = "land"
                self.text(SEV_INFO, "RTL: landing")
            return hold_at((0.0, 0.0, -rtl_alt))
        return Setpoint(pos_ned_m=(0.0, 0.0, None), vel_ned_m_s=(None, None, self.params["SIM_LAND_SPD_MS"]))

    def _update_flight_phase(self) -> None:
        s = self.state
        taking_off = self.landed_state == mav.MAV_LANDED_STATE_TAKEOFF and self.takeoff_alt_m is not None
        if taking_off and -s.down_m >= self.takeoff_alt_m - 0.5:
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
            self.takeoff_alt_m = None
            self.autopilot.takeoff_reached()
        landing = self.mode == LAND or (self.mode == RTL and self.rtl_phase == "land")
        if self.armed and not self.landed and landing:
            self.landed_state = mav.MAV_LANDED_STATE_LANDING
            if s.down_m >= -0.05:
                s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s = 0.0, 0.0, 0.0, 0.0
                self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
                self.armed = False
                self.text(SEV_INFO, "Landed, disarmed")

    def set_mode(self, mode: int) -> bool:
        if mode not in MODE_NAMES:
            return False
        if mode != self.mode:
            self.mode = mode
            self.setpoint = self._stopping_point()
            self.setpoint_time_s = self.t_s
            self.timed_out = False
            self.rtl_phase = "climb"
            self.takeoff_alt_m = None if mode != GUIDED else self.takeoff_alt_m
            if self.landed_state == mav.MAV_LANDED_STATE_TAKEOFF:
                self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
        return True

    def accept_setpoint(self, decoded: Decoded) -> None:
        if not self.autopilot.admits_setpoint(decoded):
            return  # PX4: outside OFFBOARD a setpoint only feeds the stream PX4 wants before OFFBOARD
        if self.mode != GUIDED or not self.armed or self.landed:
            return  # ArduCopter ignores guided targets unless flying in GUIDED
        self.setpoint = decoded.setpoint
        self.setpoint_time_s = self.t_s
        self.timed_out = False
        if self.landed_state == mav.MAV_LANDED_STATE_TAKEOFF:
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
            self.takeoff_alt_m = None
        if decoded.clipped and self.t_s - self._last_clip_report_s >= CLIP_REPORT_INTERVAL_S:
            self._last_clip_report_s = self.t_s
            self.text(SEV_WARNING, "Guided: clipped " + ", ".join(decoded.clipped))

    def reject_setpoint(self, reason: str) -> None:
        if self.t_s - self._last_reject_report_s >= CLIP_REPORT_INTERVAL_S:
            self._last_reject_report_s = self.t_s
            self.text(SEV_WARNING, f"Guided: setpoint rejected: {reason}")

    # ------------------------------------------------------------------------------------
    # incoming messages
    # ------------------------------------------------------------------------------------
    def handle(self, msg: mav.MAVLink_message, channel: int = DEFAULT_CHANNEL) -> None:
        """Act on one message from a ground station on ``channel`` (anything unknown is ignored);
        replies go to that channel."""
        handler = self._dispatch.get(msg.get_type())
        if handler is None:
            return
        # As ArduPilot routes: act on what is addressed to us or broadcast (0), ignore the rest.
        if getattr(msg, "target_system", 0) not in (0, self.config.system_id):
            return
        if getattr(msg, "target_component", 0) not in (0, self.config.component_id):
            return
        with self.router.handling(channel):
            handler(msg)

    def _on_heartbeat(self, msg: mav.MAVLink_message) -> None:
        if msg.get_srcSystem() != round(self.params["SYSID_MYGCS"]):
            return
        self.gcs_last_seen_s = self.t_s
        if self.gcs_failsafe:
            self.gcs_failsafe = False
            self.text(SEV_INFO, "GCS Failsafe Cleared")

    def _check_gcs_failsafe(self) -> None:
        """ArduCopter's GCS failsafe: no ground-station HEARTBEAT for FS_GCS_TIMEOUT while armed
        (and once one was seen) -> RTL, LAND or BRAKE (FS_GCS_ENABLE); disarm if still on the ground."""
        action = round(self.params["FS_GCS_ENABLE"])
        last = self.gcs_last_seen_s
        if action == 0 or last is None or self.gcs_failsafe or not self.armed:
            return
        if self.t_s - last <= self.params["FS_GCS_TIMEOUT"]:
            return
        self.gcs_failsafe = True
        if self.landed:
            self.text(SEV_CRITICAL, "GCS Failsafe: disarming")
            self.disarm(force=True)
            return
        mode = GCS_FAILSAFE_MODES.get(action, RTL)
        if self.mode in (RTL, LAND) or self.mode == mode:
            self.text(SEV_CRITICAL, f"GCS Failsafe: already in {MODE_NAMES[self.mode]}")
            return
        self.set_mode(mode)
        self.text(SEV_CRITICAL, f"GCS Failsafe: {MODE_NAMES[mode]}")

    def _on_local_target(self, msg: mav.MAVLink_message) -> None:
        result = decode_local(msg, self.state, self.limits)
        if isinstance(result, Decoded):
            self.accept_setpoint(result)
        else:
            self.reject_setpoint(result.reason)

    def _on_global_target(self, msg: mav.MAVLink_message) -> None:
        result = decode_global(msg, self.state, self.limits, self.frame)
        if isinstance(result, Decoded):
            self.accept_setpoint(result)
        else:
            self.reject_setpoint(result.reason)

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return mav.MAV_RESULT_ACCEPTED
        reason = None
        checks = self.params["ARMING_CHECK"] != 0
        if checks and not self.ready:
            reason = f"PreArm: waiting for GPS/EKF ({self.t_s:.1f}/{self.config.ready_after_s:.1f} s)"
        elif self.mode in NOT_ARMABLE:
            reason = f"Arm: mode {MODE_NAMES[self.mode]} not armable"
        elif checks and not self.referee.running:
            reason = f"PreArm: scenario over ({self.referee.outcome}); set SIM_SEED"
        if reason and not force:
            self.text(SEV_CRITICAL, reason)
            return mav.MAV_RESULT_FAILED
        self.armed = True
        self.referee.report(self._fix())  # starts the episode clock now (the first report only does that)
        self.setpoint = self._hold_here()
        self.setpoint_time_s = self.t_s
        self.text(SEV_INFO, "Arming motors")
        return mav.MAV_RESULT_ACCEPTED

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            self.text(SEV_CRITICAL, f"Disarm: not landed (alt {-self.state.down_m:.1f} m)")
            return mav.MAV_RESULT_FAILED
        self.armed = False
        self.takeoff_alt_m = None
        self.text(SEV_INFO, "Disarming motors")
        return mav.MAV_RESULT_ACCEPTED

    def begin_takeoff(self, alt_m: float) -> int:
        """Climb to ``alt_m`` above home from where the vehicle stands (both personalities' take-off,
        once they accepted the command)."""
        s = self.state
        self.takeoff_alt_m = alt_m
        self.landed_state = mav.MAV_LANDED_STATE_TAKEOFF
        self.setpoint = hold_at((s.north_m, s.east_m, -alt_m))
        self.setpoint_time_s = self.t_s
        self.timed_out = False
        self.text(SEV_INFO, f"Takeoff to {alt_m:.1f} m")
        return mav.MAV_RESULT_ACCEPTED

    def fly_to(self, lat_deg: float, lon_deg: float, alt_m: float, amsl: bool, yaw_deg: float) -> int:
        """Fly to a point in GUIDED, armed and flying (DO_REPOSITION): ``alt_m`` above home, or AMSL
        if ``amsl`` (NaN: the present altitude); ``yaw_deg`` from north (NaN: any); a MAV_RESULT."""
        if self.mode != GUIDED or not self.armed or self.landed:
            return mav.MAV_RESULT_FAILED
        s = self.state
        n, e, _ = self.frame.to_ned(lat_deg, lon_deg, self.config.home.alt_m)
        if not math.isfinite(alt_m):
            down = s.down_m
        elif amsl:
            down = -(alt_m - self.config.home.alt_m)
        else:
            down = -alt_m
        yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else None
        self.setpoint = Setpoint(pos_ned_m=(n, e, min(down, 0.0)), yaw_rad=yaw, hold_ned_m=s.pos)
        self.setpoint_time_s = self.t_s
        self.timed_out = False
        return mav.MAV_RESULT_ACCEPTED

    # --- parameters (:class:`~sim_vehicle.services.ParamService` asks) ----------------------
    def param_changing(self, name: str, value: float) -> bool:
        """A new SIM_SEED starts a new episode (disarmed only)."""
        if name != "SIM_SEED":
            return True
        if self.armed:
            self.text(SEV_WARNING, "SIM_SEED: disarm first")
            return False
        self.referee = self._new_referee(int(value))
        self.text(SEV_INFO, f"Scenario: new episode, seed {int(value)}")
        return True

    def param_changed(self, name: str) -> None:
        self._limits = None

    # ------------------------------------------------------------------------------------
    # telemetry (:class:`~sim_vehicle.streams.Streams` reads)
    # ------------------------------------------------------------------------------------
    def guided_target(self) -> Setpoint | None:
        """The setpoint flown in GUIDED, its timeout checked now; None unless armed in GUIDED."""
        return self._active_setpoint() if self.mode == GUIDED and self.armed else None

    def heartbeat(self) -> mav.MAVLink_message:
        guided_like = self.mode in (GUIDED, RTL, LAND)
        custom_mode, autopilot = self.autopilot.heartbeat_mode()
        return tm.heartbeat(custom_mode, self.armed, guided_like, self.system_status(), autopilot)
