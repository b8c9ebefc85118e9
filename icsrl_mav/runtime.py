"""The live loop: telemetry in, the pipeline at every decision step, setpoints out (the edge).

:func:`open_session` connects, identifies the vehicle (ArduPilot Copter, or a clear refusal),
applies the real-vehicle guard and picks the clock: a simulated vehicle that accepts the
lockstep step request (``sim_vehicle --lockstep``) is stepped, anything else runs on its own
clock. :func:`fly_mission` then flies one mission:

1. take off (unless the vehicle already flies in GUIDED, as ``sim_vehicle --airborne``);
2. every ``1 / rate_hz`` s: read telemetry; at each whole decision step of the decision clock
   build the decision with :class:`~icsrl_mav.pipeline.DecisionPipeline`; stream the velocity +
   yaw-rate setpoint from :class:`~icsrl_mav.pipeline.CommandIntegrator`;
3. end on the scenario's outcome, then hold, land or return (``on_exit``).

The decision clock is the time of the newest own fix (LOCAL_POSITION_NED, else
GLOBAL_POSITION_INT: ``Telemetry.fix_t_s``), not the newest ``time_boot_ms`` of any frame. A
decision is about the vehicle's state, so it is due once the state at its time is known, never
before: an ATTITUDE stamped 45 ms after the position (PX4) cannot fire it, and the in-process
referee (``--threats sim:SEED``), stepped by the same fixes at the top of each tick, has always
taken the fix a decision uses. A duplicated or reordered fix cannot move it back
(:class:`~icsrl_mav.link.telemetry.Telemetry` ignores an older fix); a lost fix delays the
decision to the next one; a jump forward skips the steps jumped (the decision after it is the
last step due). The decision is made at that fix's time; hostile reports are stamped with the fix
before them, so none is "from the future". A due decision whose scenario report has not
advanced since the last decision (its ``ep_t_s`` lost or late, or the referee's step just
after the decision time) waits up to :data:`EPISODE_WAIT_S` for it; then it is made on the
episode time carried forward by the decision steps
(:meth:`~icsrl_mav.pipeline.DecisionPipeline.episode_time`), so no link fault gives the tracker
one scan time twice.

Failsafes: no telemetry for more than 1 s, or a decision clock that has not moved for 1 s of wall
time (a stalled clock, or one that went back: a vehicle reboot) stops the setpoint stream (the
autopilot's own timeout then holds the vehicle: ArduPilot's GUID_TIMEOUT). A failed link (reset,
closed, a lockstep step without an answer) is a dropped link, reopened with a backoff
(:mod:`icsrl_mav.link.session`); if telemetry does not come back within ``link_lost_s`` (wall
time) the mission ends with :data:`EXIT_LINK_LOST`. SIGINT/SIGTERM end the loop and leave the
vehicle in the ``on_exit`` mode, never flying the last command.

Threats: ``mavlink`` reads hostiles from ADSB_VEHICLE and the scenario state from the vehicle
(``sim_vehicle``); ``sim:SEED`` runs the scenario's hostiles and the referee in this process
against the vehicle's reported position (for autopilots that know nothing of hostiles), and
logs them into the tlog as the ADSB_VEHICLE / NAMED_VALUE_FLOAT frames a vehicle would send
(source system 255), so replay sees them. ``mqtt://...`` (a :class:`ThreatFeed`, docs/mqtt.md) takes
the hostiles from an MQTT broker and the scenario state from the vehicle.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError, LinkError
from icsrl_mav.geo import NedFrame
from icsrl_mav.link import autopilot
from icsrl_mav.link.decisions import decision_frame, header_frame
from icsrl_mav.link.mavlink import connect
from icsrl_mav.link.session import LockstepSession, RealtimeSession, Session
from icsrl_mav.link.setpoint import velocity_target
from icsrl_mav.link.sim_threats import SimThreats
from icsrl_mav.link.telemetry import SIM_ICAO_BASE
from icsrl_mav.methods import Method
from icsrl_mav.pipeline import (
    CommandIntegrator,
    DecisionPipeline,
    DecisionRecord,
    HostileMeasurement,
    MissionState,
    PipelineConfig,
    mission_time_s,
    summarise_experts,
)
from icsrl_mav.referee import EXPOSED_TEXT, Referee
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import OUTCOMES, RUNNING, SUCCESS

EXIT_SUCCESS, EXIT_MISSION_FAILED, EXIT_BAD_ARGS, EXIT_LINK_LOST = 0, 1, 2, 3
OWN_STATE_MAX_AGE_S = 0.25
"""The own state a decision uses must be at most this old (vehicle time)."""
EPISODE_WAIT_S = 0.3
"""A due decision waits up to this long (decision clock) for the scenario's report of its step
(``ep_t_s`` advancing) before it is made on the episode time carried forward."""
CLOCK_STALL_WALL_S = 1.0
"""A real-time decision clock that has not moved for this long (wall) counts as no telemetry."""
LOCKSTEP_START_STREAMS = ("HOME_POSITION", "LOCAL_POSITION_NED", "ATTITUDE", "NAMED_VALUE_FLOAT", "ADSB_VEHICLE")


@dataclass(frozen=True)
class MissionOptions:
    """One mission (``icsrl fly`` maps its flags onto these fields)."""

    scenario: ScenarioConfig
    threats_seed: int | None = None
    """None: hostiles from ADSB_VEHICLE (``--threats mavlink``); a seed: ``--threats sim:SEED``."""
    scale: float = 1.0
    rate_hz: float = 20.0
    on_exit: str | None = "hold"
    """hold, land, rtl; None leaves the mode as it is (lockstep evaluation)."""
    takeoff_alt_m: float = 50.0
    link_lost_s: float = 10.0
    """Wall seconds without telemetry after which the link counts as lost for good."""
    max_mission_s: float | None = None
    """Vehicle-time cap on the mission (default: the scenario's time limit + 60 s)."""
    progress: bool = True
    target_ne_m: tuple[float, float] | None = None
    """``--target-ne``: the target at (north_m, east_m) from home, at vehicle scale (``--threats sim:SEED`` only)."""
    target_latlon: tuple[float, float] | None = None
    """``--target-latlon``: the target at (lat_deg, lon_deg), placed about the vehicle's HOME_POSITION."""
    measure_scale: bool = False
    """Fly a full-speed leg after the take-off and set the scale from the speed reached
    (:func:`measure_top_speed`; ``--threats sim:SEED`` only)."""

    def __post_init__(self) -> None:
        sim_only = {"target_ne_m": self.target_ne_m, "target_latlon": self.target_latlon}
        sim_only["measure_scale"] = self.measure_scale or None
        for name, value in sim_only.items():
            if value is not None and self.threats_seed is None:
                raise ConfigError(
                    f"MissionOptions: {name} needs threats_seed (--threats sim:SEED): sim_vehicle's own scenario "
                    "has its own target and scale"
                )
        if self.target_ne_m is not None and self.target_latlon is not None:
            raise ConfigError("MissionOptions: give target_ne_m or target_latlon, not both")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 200.0):
            raise ConfigError(f"MissionOptions: rate_hz must be in [1, 200], got {self.rate_hz}")
        if self.on_exit is not None and self.on_exit not in autopilot.EXIT_MODES:
            raise ConfigError(
                f"MissionOptions: on_exit must be one of {list(autopilot.EXIT_MODES)}, got {self.on_exit}"
            )
        if not self.takeoff_alt_m > 0:
            raise ConfigError(f"MissionOptions: takeoff_alt_m must be > 0, got {self.takeoff_alt_m}")


@dataclass
class MissionResult:
    """How a mission ended (``--json`` writes :meth:`summary`)."""

    outcome: str = "aborted"
    exit_code: int = EXIT_MISSION_FAILED
    mission_time_s: float = 0.0
    exposure_events: int | None = None
    decisions: int = 0
    setpoints_sent: int = 0
    link_drops: int = 0
    expert_usage: dict[str, int] = field(default_factory=dict)
    reason: str = ""
    records: list[DecisionRecord] = field(default_factory=list)
    track: list[tuple[float, float, float]] = field(default_factory=list)
    """(t_s, north_m, east_m) of the vehicle, local NED at vehicle scale, once per decision."""
    hostile_tracks: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    origin_ne_m: tuple[float, float] = (0.0, 0.0)
    lockstep: bool = False
    scale: float = 1.0

    def summary(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome,
            "exit_code": self.exit_code,
            "mission_time_s": self.mission_time_s,
            "exposure_events": self.exposure_events,
            "decisions": self.decisions,
            "setpoints_sent": self.setpoints_sent,
            "link_drops": self.link_drops,
            "expert_usage": self.expert_usage,
            "scale": self.scale,
            "lockstep": self.lockstep,
            "reason": self.reason,
        }


# --- connecting ---------------------------------------------------------------------------------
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


# --- the mission ----------------------------------------------------------------------------------
class StallWatch:
    """Whether the decision clock has stood still for :data:`CLOCK_STALL_WALL_S` of wall time
    (real time only: a lockstep vehicle's clock moves only when stepped)."""

    def __init__(self, t_s: float, *, enabled: bool = True) -> None:
        self.t_s = t_s
        self.enabled = enabled
        self.moved_wall = time.monotonic()

    def stalled(self, t_s: float) -> bool:
        now = time.monotonic()
        if t_s > self.t_s:
            self.t_s, self.moved_wall = t_s, now
        return self.enabled and now - self.moved_wall > CLOCK_STALL_WALL_S


class _Stop:
    """Set by SIGINT/SIGTERM: the loop ends at its next tick and the exit mode is set."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __call__(self, signum: int, frame: object) -> None:
        self.signal = signum


@contextmanager
def stop_on_signals() -> Iterator[_Stop]:
    stop = _Stop()
    try:
        previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: no handlers (tests driving a mission from a thread)
        yield stop
        return
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _lockstep_start(session: LockstepSession) -> None:
    """Ask for the current state at once (a lockstep vehicle sends nothing until stepped)."""
    for name in LOCKSTEP_START_STREAMS:
        session.command(mav.MAV_CMD_REQUEST_MESSAGE, getattr(mav, f"MAVLINK_MSG_ID_{name}"))


class ThreatFeed(Protocol):
    """Hostiles from outside the MAVLink link (``--threats mqtt://``, :class:`~icsrl_mav.link.mqtt.MqttThreats`)."""

    def report(self, session: Session) -> list[str]:
        """Take what arrived (once per loop tick); the texts to say."""
        ...

    def hostiles_at(self, t_s: float) -> list[HostileMeasurement]:
        """The latest reports, local NED, on the vehicle clock, for a decision at ``t_s``."""
        ...

    @property
    def stop_reason(self) -> str | None:
        """Set when the feed's operator asked to end the mission (it ends as on SIGTERM)."""
        ...


class MissionPublisher(Protocol):
    """Decisions and vehicle state also go here (``--publish mqtt://``, link.mqtt.MqttPublisher;
    ``--gcs``, link.gcs.GcsForwarder)."""

    def decision(self, record: DecisionRecord) -> None: ...

    def vehicle(self, session: Session) -> None: ...


class _FanOut:
    def __init__(self, publishers: list[MissionPublisher]) -> None:
        self.publishers = publishers

    def decision(self, record: DecisionRecord) -> None:
        for p in self.publishers:
            p.decision(record)

    def vehicle(self, session: Session) -> None:
        for p in self.publishers:
            p.vehicle(session)


def fan_out(*publishers: MissionPublisher | None) -> MissionPublisher | None:
    """One publisher for those given (None for none, the one itself for one)."""
    given = [p for p in publishers if p is not None]
    return None if not given else given[0] if len(given) == 1 else _FanOut(given)


def fly_mission(
    session: Session,
    method: Method,
    options: MissionOptions,
    *,
    decision_log: IO[str] | None = None,
    stop: _Stop | None = None,
    say: Callable[[str], None] | None = None,
    header: str = "",
    feed: ThreatFeed | None = None,
    publisher: MissionPublisher | None = None,
) -> MissionResult:
    """Fly one mission with ``method`` on ``session``; the vehicle is left in ``options.on_exit``.

    ``header`` (``METHOD seed S SCENARIO K=SCALE``) is logged into the tlog at the start, for replay
    (``K=?`` becomes the scale flown, for a measured one).
    ``feed`` replaces the vehicle's ADSB_VEHICLE as the source of hostiles (the scenario state still
    comes from the vehicle); ``publisher`` gets every decision and the vehicle state each tick."""
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    stop = stop or _Stop()
    c = options.scenario
    tel = session.telemetry
    result = MissionResult(lockstep=session.lockstep, scale=options.scale)
    tick_s = 1.0 / options.rate_hz
    threats: SimThreats | None = None
    try:
        if session.lockstep:
            _lockstep_start(session)
        else:
            refused = autopilot.request_streams(session)
            if refused:
                say(f"fly: stream requests refused: {', '.join(refused)}")
            session.advance(0.5)
        v = tel.vehicle
        airborne = v is not None and v.armed and autopilot.in_guided(v) and -tel.down_m > 1.0
        if not airborne:
            climb_s = autopilot.take_off(session, options.takeoff_alt_m)
            say(f"fly: took off to {options.takeoff_alt_m:.0f} m in {climb_s:.1f} s (vehicle time)")
            target = session.target

            def send_hold() -> None:
                session.send(velocity_target(0.0, 0.0, 0.0, 0.0, target_system=target[0], target_component=target[1]))
                result.setpoints_sent += 1

            autopilot.enter_offboard(session, send_hold, tick_s)
            if autopilot.is_px4(tel.vehicle):
                say("fly: PX4 in OFFBOARD after a 1.2 s setpoint stream")
        if options.threats_seed is not None:
            if options.measure_scale:
                options = _measure_scale(session, options, tick_s, say, result)
                result.scale = options.scale
            threats = SimThreats(c, options.threats_seed, options.scale)
            if tel.own is not None:
                threats.start_at(tel.own.north_m, tel.own.east_m)
            target = _target_local(session, options, tick_s)
            if target is not None:
                area = threats.set_target(*target)
                say(
                    f"fly: target {target[0]:.0f} m north, {target[1]:.0f} m east of home "
                    f"(area frame {area[0]:.0f}, {area[1]:.0f} m at full scale)"
                )
            threats.report(session)
        origin = tel.origin_ne_m()
        wait_until = tel.t_s + 5.0
        while (tel.own is None or tel.mission() is None or origin is None) and tel.t_s < wait_until:
            session.advance(tick_s)
            if threats is not None:
                threats.report(session)
            origin = tel.origin_ne_m()
        if tel.own is None or tel.mission() is None or origin is None:
            raise autopilot.UnsupportedVehicle(
                "no own state or no scenario state from the vehicle within 5 s: --threats mavlink needs sim_vehicle's "
                "scenario telemetry; fly other autopilots with --threats sim:SEED"
            )
        result.origin_ne_m = origin
        pipeline = DecisionPipeline(PipelineConfig(c, origin, scale=options.scale, icao_base=SIM_ICAO_BASE), method)
        integrator = CommandIntegrator(c, options.scale)
        own = tel.own
        integrator.start(own.speed_m_s / options.scale, own.course_rad)
        start_t = own.t_s  # the decision clock (module docstring)
        pipeline.start(start_t)
        clock = StallWatch(start_t, enabled=not session.lockstep)
        session.log_only(header_frame(header.replace("K=?", f"K={options.scale!r}")))
        limit_s = options.max_mission_s if options.max_mission_s is not None else c.time_limit_s + 60.0
        stale_since: float | None = None
        drops_seen = session.link_drops
        say(
            f"fly: mission started at t={start_t:.2f} s, scale {options.scale:g}, "
            f"{'lockstep' if session.lockstep else 'real time'}"
        )
        while True:
            feed_stop = None if feed is None else feed.stop_reason
            if stop.signal is not None or feed_stop:
                result.outcome = "interrupted"
                result.reason = f"signal {stop.signal}" if stop.signal is not None else str(feed_stop)
                result.exit_code = EXIT_MISSION_FAILED
                break
            if threats is not None:
                for text in threats.report(session):
                    say(f"fly: {text}")
            if feed is not None:
                for text in feed.report(session):
                    say(f"fly: {text}")
            if publisher is not None:
                publisher.vehicle(session)
            t = tel.fix_t_s
            stalled = clock.stalled(t)
            link_down = session.stale or stalled
            if link_down or session.link_drops != drops_seen:  # a drop, even one already reconnected
                drops_seen = session.link_drops
                if stale_since is None:
                    stale_since = time.monotonic()
                    why = "decision clock stalled" if stalled and not session.stale else "no telemetry"
                    say(f"fly: {why} for 1 s: setpoint stream stopped (the vehicle's own timeout holds it)")
            if link_down:
                assert stale_since is not None
                if time.monotonic() - stale_since > options.link_lost_s:
                    result.outcome, result.reason = "link_lost", f"no telemetry for {options.link_lost_s} s"
                    result.exit_code = EXIT_LINK_LOST
                    return result
                session.advance(tick_s)
                continue
            if stale_since is not None:
                gap_s, stale_since = time.monotonic() - stale_since, None
                session.advance(0.5)  # a fresh HEARTBEAT and state before judging the vehicle
                v, own = tel.vehicle, tel.own
                if v is None or not v.armed or not autopilot.in_guided(v) or own is None:
                    result.outcome, result.reason = "aborted", "vehicle left GUIDED or disarmed during a link loss"
                    break
                integrator.start(own.speed_m_s / options.scale, own.course_rad)  # it stopped: start again from it
                say(f"fly: telemetry back after {gap_s:.1f} s; armed in guided mode: resuming")
                continue
            outcome = int(tel.scenario.get("outcome", RUNNING))
            if outcome != RUNNING:
                result.outcome = OUTCOMES[outcome]
                result.exit_code = EXIT_SUCCESS if outcome == SUCCESS else EXIT_MISSION_FAILED
                break
            if t - start_t > limit_s:
                result.outcome, result.reason = "timeout", f"mission ran {limit_s:.0f} s of vehicle time"
                break
            step = pipeline.step_at(t)
            own, mission = tel.own, tel.mission()
            assert mission is not None
            waiting = step is not None and t - pipeline.decision_time(step) < EPISODE_WAIT_S
            if waiting and not pipeline.episode_advanced(mission.episode_t_s):
                step = None  # the step's scenario report is lost or late: wait a little for it
            if step is not None and own is not None and tel.t_s - own.t_s <= OWN_STATE_MAX_AGE_S:
                hostiles = tel.hostiles_at(t) if feed is None else feed.hostiles_at(t)
                record = pipeline.decide(t, own, hostiles, mission, step)
                a, w = record.command
                integrator.command(record.t_s, a, w)
                result.records.append(record)
                result.track.append((t, own.north_m, own.east_m))
                reported = {m.icao: m for m in hostiles}
                for h in record.hostiles:
                    m = reported[h["icao"]]
                    result.hostile_tracks.setdefault(h["slot"], []).append((t, m.north_m, m.east_m))
                if decision_log is not None:
                    decision_log.write(json.dumps(record.to_json()) + "\n")
                if publisher is not None:
                    publisher.decision(record)
                session.log_only(decision_frame(record))
                if options.progress and record.step % 10 == 0:
                    say(_progress(record, mission))
            sp = integrator.setpoint(tel.t_s)
            target = session.target
            session.send(
                velocity_target(
                    sp.vn_m_s,
                    sp.ve_m_s,
                    0.0,
                    sp.yaw_rate_rad_s,
                    target_system=target[0],
                    target_component=target[1],
                    time_boot_ms=tel.time_boot_ms,
                )
            )
            result.setpoints_sent += 1
            session.advance(tick_s)
        return result
    finally:
        result.decisions = len(result.records)
        result.expert_usage = summarise_experts(result.records)
        result.link_drops = session.link_drops
        if threats is not None:
            result.exposure_events = int(threats.referee.stats().exposure_events[0])
            result.mission_time_s = mission_time_s(result.records, threats.referee.episode_time_s)
        else:
            result.exposure_events = sum(t == EXPOSED_TEXT for t in tel.texts)
            result.mission_time_s = mission_time_s(result.records, tel.scenario.get("ep_t_s"))
        if result.exit_code != EXIT_LINK_LOST and options.on_exit is not None:
            try:
                autopilot.leave(session, options.on_exit)
                say(f"fly: vehicle left in {options.on_exit.upper()}")
            except LinkError as exc:
                say(f"fly: could not set the exit mode: {exc}")


MEASURE_LEG_S = 10.0
"""Vehicle seconds of the full-speed leg that measures a vehicle's top speed."""
MEASURE_STEADY_S = 2.0
"""The top speed is the median ground speed over the leg's last this many seconds."""


def measure_top_speed(
    session: Session, speed_m_s: float, bearing_rad: float, tick_s: float, leg_s: float = MEASURE_LEG_S
) -> tuple[float, int]:
    """Stream a ``speed_m_s`` velocity setpoint along ``bearing_rad`` for ``leg_s`` of vehicle time;
    returns (the median ground speed over the last :data:`MEASURE_STEADY_S`, setpoints sent)."""
    import statistics

    tel = session.telemetry
    vn, ve = speed_m_s * math.cos(bearing_rad), speed_m_s * math.sin(bearing_rad)
    start, samples, sent = tel.t_s, [], 0
    while tel.t_s - start < leg_s:
        target = session.target
        session.send(velocity_target(vn, ve, 0.0, 0.0, target_system=target[0], target_component=target[1]))
        sent += 1
        session.advance(tick_s)
        own = tel.own
        if own is not None and tel.t_s - start >= leg_s - MEASURE_STEADY_S:
            samples.append(own.speed_m_s)
    if not samples:
        raise LinkError(f"no own state during the {leg_s:.0f} s speed-measuring leg")
    return statistics.median(samples), sent


def _measure_scale(
    session: Session, options: MissionOptions, tick_s: float, say: Callable[[str], None], result: MissionResult
) -> MissionOptions:
    """``--scale`` not given and no speed-limit parameter: fly a leg towards the target, K from it."""
    import dataclasses

    c = options.scenario
    assert options.threats_seed is not None
    tn, te = Referee(c, options.threats_seed).target_ne_m  # its bearing is the same at every scale
    top, sent = measure_top_speed(session, c.v_max_m_s, math.atan2(te, tn), tick_s)
    result.setpoints_sent += sent
    scale = float(f"{min(1.0, top / c.v_max_m_s):.3g}")
    say(
        f"fly: scale K = {scale:.3g} (measured: {top:.2f} m/s over the last {MEASURE_STEADY_S:g} s of a "
        f"{MEASURE_LEG_S:g} s leg at {c.v_max_m_s:g} m/s; v_max {c.v_max_m_s:g} m/s)"
    )
    return dataclasses.replace(options, scale=scale)


def _target_local(session: Session, options: MissionOptions, tick_s: float) -> tuple[float, float] | None:
    """The target from home (local NED, vehicle scale) from ``--target-ne`` or ``--target-latlon``."""
    if options.target_ne_m is not None:
        return options.target_ne_m
    if options.target_latlon is None:
        return None
    tel = session.telemetry
    until = tel.t_s + 5.0
    while tel.home is None and tel.t_s < until:
        session.advance(tick_s)
    if tel.home is None:
        raise LinkError("--target-latlon needs the vehicle's HOME_POSITION: none within 5 s (give --target-ne)")
    north, east, _ = NedFrame(tel.home).to_ned(*options.target_latlon, tel.home.alt_m)
    return north, east


def _progress(record: DecisionRecord, mission: MissionState) -> str:
    x = record.x
    to_t = x.target_m[0] - x.pos_m[0]
    a, w = record.command
    names = record.decision.info.get("experts")
    expert = "" if record.expert is None else f" expert {names[record.expert] if names else record.expert}"
    return (
        f"fly: t={mission.episode_t_s:5.0f} s  target {math.hypot(*to_t):6.0f} m  speed {x.speed_m_s[0]:4.1f} m/s  "
        f"hostiles {int(x.hostile_valid.sum())}  attack {mission.attack_time_s:4.1f} s  a={a:+.2f} w={w:+.3f}{expert}"
    )


# --- lockstep evaluation ------------------------------------------------------------------------
EVAL_RATE_HZ = 5.0
"""Setpoint rate of a lockstep evaluation: the command is constant over a decision step (the
scenario has one sub-step), so 5 Hz flies the same path as 20 Hz with 4x fewer round trips."""
EVAL_ALT_M = 50.0


def run_episodes_via_mavlink(
    make_method: Callable[[ScenarioConfig, int], Method],
    config: ScenarioConfig,
    episodes: int,
    seed: int,
    *,
    rate_hz: float = EVAL_RATE_HZ,
    progress: bool = False,
) -> tuple[Any, list[MissionResult]]:
    """``run_episodes(make_method, config, episodes, seed, batch=1)``, every episode through MAVLink.

    Episode ``i`` is flown on a lockstep ``sim_vehicle`` whose world is seeded like batch ``i`` of
    that in-process run (``seed_key = i``), starting airborne at the world's start velocity with a
    point-mass velocity loop (``SIM_VEL_TC_S = 0``), so both paths fly the same kinematics; the
    method (seed ``seed + i``) sees only what the pipeline decodes from telemetry. Returns an
    :class:`~icsrl_mav.evaluate.EvaluationResult` (statistics from the vehicle's referee; no
    returns; decision time per step includes the MAVLink round trips) and the missions.
    """
    import numpy as np
    from tqdm import tqdm

    from icsrl_mav.evaluate import EvaluationResult
    from icsrl_mav.metrics import concat_stats
    from sim_vehicle.config import VehicleConfig
    from sim_vehicle.testing import SimThread

    parts, missions = [], []
    decide_s = 0.0
    options = MissionOptions(config, on_exit=None, rate_hz=rate_hz, progress=False)
    bar = tqdm(total=episodes, desc="episodes (MAVLink)", unit="ep", disable=not progress, leave=False)
    for i in range(episodes):
        vc = VehicleConfig(
            scenario=config, seed=seed, seed_key=i, airborne_alt_m=EVAL_ALT_M, velocity_tc_s=0.0, ready_after_s=0.0
        )
        method = make_method(config, seed + i)
        with SimThread(vc, lockstep=True) as sim:
            session = open_session(sim.address)
            try:
                t0 = time.perf_counter()
                missions.append(fly_mission(session, method, options, say=lambda text: None))
                decide_s += time.perf_counter() - t0
            finally:
                session.close()
            parts.append(sim.vehicle.referee.stats())
        bar.update(1)
    bar.close()
    stats = concat_stats(parts)
    decisions = sum(m.decisions for m in missions)
    result = EvaluationResult(stats=stats, returns=np.empty(0), decision_s_per_step=decide_s / max(decisions, 1))
    records = [r for m in missions for r in m.records]
    if any(r.expert is not None for r in records):  # an ensemble: its usage, by name, as in-process
        usage = summarise_experts(records)
        result.expert_steps = np.array(list(usage.values()), dtype=np.int64)
        result.expert_names = tuple(usage)
    return result, missions
