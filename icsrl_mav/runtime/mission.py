"""One mission on an open session (:func:`~icsrl_mav.link.opening.open_session`), as a small loop object.

:class:`Mission` has three parts, and :func:`fly_mission` calls them:

1. :meth:`Mission.start`: take off (unless the vehicle already flies in GUIDED, as
   ``sim_vehicle --airborne``), place the referee (``--threats sim:SEED``), wait for the state;
2. :meth:`Mission.tick`, every ``1 / rate_hz`` s: read telemetry; at each whole decision step of
   the decision clock build the decision with :class:`~icsrl_mav.pipeline.DecisionPipeline`;
   stream the velocity + yaw-rate setpoint from :class:`~icsrl_mav.pipeline.CommandIntegrator`;
3. :meth:`Mission.finish`: once the loop ends on the scenario's outcome (or a failsafe, a signal),
   the summary, then hold, land or return (``on_exit``).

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
against the vehicle's reported position (for autopilots that know nothing of hostiles,
:class:`~icsrl_mav.link.sim_threats.SimThreats`), and logs them into the tlog as the
ADSB_VEHICLE / NAMED_VALUE_FLOAT frames a vehicle would send (source system 255), so replay sees
them. ``mqtt://...`` (a :class:`~icsrl_mav.runtime.hooks.ThreatFeed`, docs/mqtt.md) takes the
hostiles from an MQTT broker and the scenario state from the vehicle.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from typing import IO

from icsrl_mav.errors import EXIT_LINK_LOST, EXIT_MISSION_FAILED, EXIT_SUCCESS, LinkError
from icsrl_mav.geo import NedFrame
from icsrl_mav.link import autopilot
from icsrl_mav.link.decisions import decision_frame, header_frame
from icsrl_mav.link.opening import request_lockstep_state
from icsrl_mav.link.session import Session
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
    OwnState,
    PipelineConfig,
    mission_time_s,
    summarise_experts,
)
from icsrl_mav.referee import EXPOSED_TEXT
from icsrl_mav.runtime.hooks import MissionPublisher, ThreatFeed
from icsrl_mav.runtime.options import MissionOptions, MissionResult
from icsrl_mav.runtime.scale import measured_scale
from icsrl_mav.runtime.signals import Stop
from icsrl_mav.world import OUTCOMES, RUNNING, SUCCESS

OWN_STATE_MAX_AGE_S = 0.25
"""The own state a decision uses must be at most this old (vehicle time)."""
EPISODE_WAIT_S = 0.3
"""A due decision waits up to this long (decision clock) for the scenario's report of its step
(``ep_t_s`` advancing) before it is made on the episode time carried forward."""
CLOCK_STALL_WALL_S = 1.0
"""A real-time decision clock that has not moved for this long (wall) counts as no telemetry."""
STATE_WAIT_S = 5.0
"""Vehicle seconds :meth:`Mission.start` waits for the own and the scenario state (and a home)."""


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


def _say_on_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class Mission:
    """One mission with ``method`` on ``session`` (module docstring): :meth:`start`, then
    :meth:`tick` until it returns False, then :meth:`finish` (also after an error)."""

    pipeline: DecisionPipeline
    integrator: CommandIntegrator
    clock: StallWatch
    start_t: float
    """The decision clock at the mission start (vehicle time)."""
    limit_s: float

    def __init__(
        self,
        session: Session,
        method: Method,
        options: MissionOptions,
        *,
        decision_log: IO[str] | None = None,
        stop: Stop | None = None,
        say: Callable[[str], None] | None = None,
        header: str = "",
        feed: ThreatFeed | None = None,
        publisher: MissionPublisher | None = None,
    ) -> None:
        self.session, self.method, self.options = session, method, options
        self.tel = session.telemetry
        self.decision_log, self.header, self.feed, self.publisher = decision_log, header, feed, publisher
        self.stop = stop if stop is not None else Stop()
        self.say = say or _say_on_stderr
        self.result = MissionResult(lockstep=session.lockstep, scale=options.scale)
        self.tick_s = 1.0 / options.rate_hz
        self.threats: SimThreats | None = None
        self.stale_since: float | None = None
        """Wall time the link went down (None while it is up)."""
        self.drops_seen = session.link_drops
        self._hold_target = session.target

    # --- start ------------------------------------------------------------------------------------
    def start(self) -> None:
        """Take off, place the referee, wait for the state; then the mission clock starts."""
        session, tel, options = self.session, self.tel, self.options
        # 1. the telemetry streams (a lockstep vehicle: the current state at once)
        if session.lockstep:
            request_lockstep_state(session)
        else:
            refused = autopilot.request_streams(session)
            if refused:
                self.say(f"fly: stream requests refused: {', '.join(refused)}")
            session.advance(0.5)
        # 2. take off, unless already flying in GUIDED (sim_vehicle --airborne)
        v = tel.vehicle
        if not (v is not None and v.armed and autopilot.in_guided(v) and -tel.down_m > 1.0):
            self._take_off()
        # 3. --threats sim:SEED: the scale measured if asked, the referee started where the vehicle is
        if options.threats_seed is not None:
            self._start_referee()
        # 4. the own state, the scenario state and the local origin
        origin = self._wait_for_state()
        # 5. the pipeline, the command integrator and the decision clock start
        options = self.options  # the scale may have been measured
        c = options.scenario
        self.result.origin_ne_m = origin
        config = PipelineConfig(c, origin, scale=options.scale, icao_base=SIM_ICAO_BASE)
        self.pipeline = DecisionPipeline(config, self.method)
        self.integrator = CommandIntegrator(c, options.scale)
        own = tel.own
        assert own is not None
        self.integrator.start(own.speed_m_s / options.scale, own.course_rad)
        self.start_t = own.t_s  # the decision clock (module docstring)
        self.pipeline.start(self.start_t)
        self.clock = StallWatch(self.start_t, enabled=not session.lockstep)
        session.log_only(header_frame(self.header.replace("K=?", f"K={options.scale!r}")))
        self.limit_s = options.max_mission_s if options.max_mission_s is not None else c.time_limit_s + 60.0
        self.drops_seen = session.link_drops
        self.say(
            f"fly: mission started at t={self.start_t:.2f} s, scale {options.scale:g}, "
            f"{'lockstep' if session.lockstep else 'real time'}"
        )

    def _take_off(self) -> None:
        options, tel = self.options, self.tel
        climb_s = autopilot.take_off(self.session, options.takeoff_alt_m)
        self.say(f"fly: took off to {options.takeoff_alt_m:.0f} m in {climb_s:.1f} s (vehicle time)")
        self._hold_target = self.session.target
        autopilot.enter_offboard(self.session, self._send_hold, self.tick_s)
        if autopilot.is_px4(tel.vehicle):
            self.say("fly: PX4 in OFFBOARD after a 1.2 s setpoint stream")

    def _send_hold(self) -> None:
        target = self._hold_target
        self.session.send(velocity_target(0.0, 0.0, 0.0, 0.0, target_system=target[0], target_component=target[1]))
        self.result.setpoints_sent += 1

    def _start_referee(self) -> None:
        session, tel = self.session, self.tel
        assert self.options.threats_seed is not None
        if self.options.measure_scale:
            self.options, sent = measured_scale(session, self.options, self.tick_s, self.say)
            self.result.setpoints_sent += sent
            self.result.scale = self.options.scale
        options = self.options
        threats = self.threats = SimThreats(options.scenario, options.threats_seed, options.scale)
        if tel.own is not None:
            threats.start_at(tel.own.north_m, tel.own.east_m)
        target = self._target_local()
        if target is not None:
            area = threats.set_target(*target)
            self.say(
                f"fly: target {target[0]:.0f} m north, {target[1]:.0f} m east of home "
                f"(area frame {area[0]:.0f}, {area[1]:.0f} m at full scale)"
            )
        threats.report(session)

    def _target_local(self) -> tuple[float, float] | None:
        """The target from home (local NED, vehicle scale) from ``--target-ne`` or ``--target-latlon``."""
        options, tel = self.options, self.tel
        if options.target_ne_m is not None:
            return options.target_ne_m
        if options.target_latlon is None:
            return None
        until = tel.t_s + STATE_WAIT_S
        while tel.home is None and tel.t_s < until:
            self.session.advance(self.tick_s)
        if tel.home is None:
            raise LinkError("--target-latlon needs the vehicle's HOME_POSITION: none within 5 s (give --target-ne)")
        north, east, _ = NedFrame(tel.home).to_ned(*options.target_latlon, tel.home.alt_m)
        return north, east

    def _wait_for_state(self) -> tuple[float, float]:
        """The local origin, once the own and the scenario state are known too (UnsupportedVehicle
        if they are not within :data:`STATE_WAIT_S`)."""
        tel = self.tel
        origin = tel.origin_ne_m()
        wait_until = tel.t_s + STATE_WAIT_S
        while (tel.own is None or tel.mission() is None or origin is None) and tel.t_s < wait_until:
            self.session.advance(self.tick_s)
            if self.threats is not None:
                self.threats.report(self.session)
            origin = tel.origin_ne_m()
        if tel.own is None or tel.mission() is None or origin is None:
            got = (("own position", tel.own), ("target", tel.mission()), ("origin", origin))
            missing = ", ".join(name for name, value in got if value is None)
            hint = (
                "the vehicle sends no LOCAL_POSITION_NED"
                if self.threats is not None
                else "--threats mavlink needs sim_vehicle's scenario telemetry; "
                "fly other autopilots with --threats sim:SEED"
            )
            raise autopilot.UnsupportedVehicle(f"no {missing} within 5 s of vehicle time: {hint}")
        return origin

    # --- the loop ---------------------------------------------------------------------------------
    def tick(self) -> bool:
        """One pass of the loop (every ``1 / rate_hz`` s of vehicle time); False once the mission ended."""
        # 1. a signal, or the feed's operator, ends it
        if self._interrupted():
            return False
        # 2. what arrived: the referee's step, the feed's reports; the vehicle state to the publisher
        self._take_reports()
        # 3. no telemetry (or a stalled clock): no setpoints; lost for good after link_lost_s
        t = self.tel.fix_t_s
        if self._link_down(t):
            return self._wait_for_link()
        if self.stale_since is not None:
            return self._resume()
        # 4. the scenario's outcome, or the time limit, ends it
        if self._ended(t):
            return False
        # 5. the decision, when one is due
        self._decide_if_due(t)
        # 6. the setpoint, then the next tick
        self._send_setpoint()
        self.session.advance(self.tick_s)
        return True

    def _interrupted(self) -> bool:
        feed_stop = None if self.feed is None else self.feed.stop_reason
        if self.stop.signal is None and not feed_stop:
            return False
        result = self.result
        result.outcome = "interrupted"
        result.reason = f"signal {self.stop.signal}" if self.stop.signal is not None else str(feed_stop)
        result.exit_code = EXIT_MISSION_FAILED
        return True

    def _take_reports(self) -> None:
        session = self.session
        if self.threats is not None:
            for text in self.threats.report(session):
                self.say(f"fly: {text}")
        if self.feed is not None:
            for text in self.feed.report(session):
                self.say(f"fly: {text}")
        if self.publisher is not None:
            self.publisher.vehicle(session)

    def _link_down(self, t: float) -> bool:
        """Whether the link is down now; a drop (even one already reconnected) starts the wait."""
        session = self.session
        stalled = self.clock.stalled(t)
        link_down = session.stale or stalled
        if link_down or session.link_drops != self.drops_seen:
            self.drops_seen = session.link_drops
            if self.stale_since is None:
                self.stale_since = time.monotonic()
                why = "decision clock stalled" if stalled and not session.stale else "no telemetry"
                self.say(f"fly: {why} for 1 s: setpoint stream stopped (the vehicle's own timeout holds it)")
        return link_down

    def _wait_for_link(self) -> bool:
        assert self.stale_since is not None
        if time.monotonic() - self.stale_since > self.options.link_lost_s:
            result = self.result
            result.outcome, result.reason = "link_lost", f"no telemetry for {self.options.link_lost_s} s"
            result.exit_code = EXIT_LINK_LOST
            return False
        self.session.advance(self.tick_s)
        return True

    def _resume(self) -> bool:
        """Telemetry is back: go on if the vehicle is still armed in guided mode."""
        assert self.stale_since is not None
        gap_s, self.stale_since = time.monotonic() - self.stale_since, None
        self.session.advance(0.5)  # a fresh HEARTBEAT and state before judging the vehicle
        v, own = self.tel.vehicle, self.tel.own
        if v is None or not v.armed or not autopilot.in_guided(v) or own is None:
            self.result.outcome, self.result.reason = "aborted", "vehicle left GUIDED or disarmed during a link loss"
            return False
        self.integrator.start(own.speed_m_s / self.options.scale, own.course_rad)  # it stopped: start again from it
        self.say(f"fly: telemetry back after {gap_s:.1f} s; armed in guided mode: resuming")
        return True

    def _ended(self, t: float) -> bool:
        result = self.result
        outcome = int(self.tel.scenario.get("outcome", RUNNING))
        if outcome != RUNNING:
            result.outcome = OUTCOMES[outcome]
            result.exit_code = EXIT_SUCCESS if outcome == SUCCESS else EXIT_MISSION_FAILED
            return True
        if t - self.start_t > self.limit_s:
            result.outcome, result.reason = "timeout", f"mission ran {self.limit_s:.0f} s of vehicle time"
            return True
        return False

    def _decide_if_due(self, t: float) -> None:
        tel, pipeline = self.tel, self.pipeline
        step = pipeline.step_at(t)
        own, mission = tel.own, tel.mission()
        assert mission is not None
        waiting = step is not None and t - pipeline.decision_time(step) < EPISODE_WAIT_S
        if waiting and not pipeline.episode_advanced(mission.episode_t_s):
            step = None  # the step's scenario report is lost or late: wait a little for it
        if step is None or own is None or not tel.t_s - own.t_s <= OWN_STATE_MAX_AGE_S:
            return
        hostiles = tel.hostiles_at(t) if self.feed is None else self.feed.hostiles_at(t)
        record = pipeline.decide(t, own, hostiles, mission, step)
        a, w = record.command
        self.integrator.command(record.t_s, a, w)
        self._record(t, own, hostiles, record)
        if self.options.progress and record.step % 10 == 0:
            self.say(_progress(record, mission))

    def _record(self, t: float, own: OwnState, hostiles: list[HostileMeasurement], record: DecisionRecord) -> None:
        """The decision into the result, the decision log, the publisher and the tlog."""
        result = self.result
        result.records.append(record)
        result.track.append((t, own.north_m, own.east_m))
        reported = {m.icao: m for m in hostiles}
        for h in record.hostiles:
            m = reported[h["icao"]]
            result.hostile_tracks.setdefault(h["slot"], []).append((t, m.north_m, m.east_m))
        if self.decision_log is not None:
            self.decision_log.write(json.dumps(record.to_json()) + "\n")
        if self.publisher is not None:
            self.publisher.decision(record)
        self.session.log_only(decision_frame(record))

    def _send_setpoint(self) -> None:
        tel = self.tel
        sp = self.integrator.setpoint(tel.t_s)
        target = self.session.target
        self.session.send(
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
        self.result.setpoints_sent += 1

    # --- finish -----------------------------------------------------------------------------------
    def finish(self) -> MissionResult:
        """The result's summary fields, then the exit mode (not after a lost link)."""
        result, tel, threats, options = self.result, self.tel, self.threats, self.options
        result.decisions = len(result.records)
        result.expert_usage = summarise_experts(result.records)
        result.link_drops = self.session.link_drops
        if threats is not None:
            result.exposure_events = int(threats.referee.stats().exposure_events[0])
            result.mission_time_s = mission_time_s(result.records, threats.referee.episode_time_s)
        else:
            result.exposure_events = sum(t == EXPOSED_TEXT for t in tel.texts)
            result.mission_time_s = mission_time_s(result.records, tel.scenario.get("ep_t_s"))
        if result.exit_code != EXIT_LINK_LOST and options.on_exit is not None:
            try:
                autopilot.leave(self.session, options.on_exit)
                self.say(f"fly: vehicle left in {options.on_exit.upper()}")
            except LinkError as exc:
                self.say(f"fly: could not set the exit mode: {exc}")
        return result


def fly_mission(
    session: Session,
    method: Method,
    options: MissionOptions,
    *,
    decision_log: IO[str] | None = None,
    stop: Stop | None = None,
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
    mission = Mission(
        session,
        method,
        options,
        decision_log=decision_log,
        stop=stop,
        say=say,
        header=header,
        feed=feed,
        publisher=publisher,
    )
    try:
        mission.start()
        while mission.tick():
            pass
    finally:
        mission.finish()
    return mission.result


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
