"""The referee: scores a friendly trajectory reported from outside against one world of hostiles.

A vehicle with its own dynamics (``sim_vehicle``, or ArduPilot / PX4 flown by ``icsrl fly``,
which know no hostiles) reports where the friendly is; the referee keeps one
:class:`~icsrl_mav.world.World` of the scenario and steps it with that state
(``World.step_external``) once per scenario decision step (``config.dt_s``) of vehicle time.
It reports what happens there: events (exposed, cleared, under attack, success, failed), the
hostiles the friendly's sensor sees, the target and the outcome. No I/O, no pymavlink: the
caller turns events into STATUSTEXT and hostiles into ADSB_VEHICLE (or anything else).

Frames: reports and answers are in local NED metres from home (``north_m``, ``east_m``). The
world's area frame has its origin at the area's south-west corner; home is the world's friendly
start position, so ``world = local + origin_ne_m`` with ``origin_ne_m = world.pos[0]`` right
after the world's reset.

Time: :meth:`Referee.report` takes fixes stamped in vehicle time. The episode clock runs
between reports and stands still from :meth:`Referee.pause` until the next report (the vehicle
pauses it while disarmed, so time on the ground before take-off is not part of the episode).
At each decision-step boundary the world is stepped with the latest fix (sample and hold), so
report at least once per decision step; a report that crosses several boundaries steps the
world several times. Once the episode has an outcome the world is frozen: its statistics stay
those of the episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, StrEnum

import numpy as np

from icsrl_mav.errors import InputError
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import OUTCOMES, RUNNING, SUCCESS, EpisodeStats, World

HOVER_SPEED_M_S = 0.1
"""Below this ground speed the course is taken from the heading: a hovering vehicle's velocity
direction is noise."""
STEP_TOLERANCE_S = 1e-9
"""A step boundary counts as reached this close before it (vehicle clocks tick in float steps)."""


SCENARIO_TEXT_PREFIX = "Scenario:"
"""How every STATUSTEXT of the scenario's referee starts (the vehicle's, or fly's own)."""
EXPOSED_TEXT = f"{SCENARIO_TEXT_PREFIX} exposed to a hostile"
"""The STATUSTEXT of an exposure event (the vehicle's; fly and replay count them where no referee runs here)."""


class Severity(IntEnum):
    """How much an event matters: the syslog levels of RFC 5424, which MAVLink's ``MAV_SEVERITY``
    uses, so ``int(severity)`` is a STATUSTEXT severity as it stands."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class EventKind(StrEnum):
    EXPOSED = "exposed"
    """The friendly entered some hostile's detection radius (it was inside none the step before)."""
    CLEARED = "cleared"
    """The friendly left the last detection radius it was inside."""
    UNDER_ATTACK = "under_attack"
    """The friendly entered some hostile's attack radius (time under attack starts to count)."""
    SUCCESS = "success"
    FAILED = "failed"
    """Shot down, out of the area or out of time: the outcome's name is in the text."""


@dataclass(frozen=True)
class FriendlyFix:
    """The friendly as its autopilot reports it, in local NED from home, at vehicle time ``t_s``."""

    t_s: float
    north_m: float
    east_m: float
    speed_m_s: float
    """Ground speed."""
    course_rad: float
    """Course over ground, from north, clockwise."""

    @classmethod
    def from_velocity(
        cls, t_s: float, north_m: float, east_m: float, vn_m_s: float, ve_m_s: float, yaw_rad: float
    ) -> FriendlyFix:
        """A fix from a NED velocity (``LOCAL_POSITION_NED``); the course is the yaw while hovering."""
        speed = math.hypot(vn_m_s, ve_m_s)
        course = math.atan2(ve_m_s, vn_m_s) if speed > HOVER_SPEED_M_S else yaw_rad
        return cls(t_s, north_m, east_m, speed, course)


@dataclass(frozen=True)
class HostileReport:
    """One hostile as the friendly's sensor measures it (with the world's noise), local NED."""

    index: int
    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float


@dataclass(frozen=True)
class ScenarioEvent:
    """Something worth telling the operator, e.g. as a STATUSTEXT carrying ``text``."""

    kind: EventKind
    severity: Severity
    text: str
    step: int
    """The world's decision step (1 = the first) at the end of which it happened."""
    episode_t_s: float


class Referee:
    """One world of ``config`` seeded with ``seed``, its origin offset, its clock and its events.

    :attr:`world` may be read (hostile positions, statistics) but is stepped only here.
    """

    def __init__(self, config: ScenarioConfig, seed: int | np.random.SeedSequence) -> None:
        self.config = config
        self.seed = seed
        self.world = World(config, n=1, seed=seed)
        self.origin_ne_m = self.world.pos[0].copy()
        """World position of the local NED origin, ``[north_m, east_m]``: home, unless the mission
        starts elsewhere (:meth:`start_at`)."""
        self.steps = 0
        """Decision steps the world has been stepped."""
        self._banked_s = 0.0  # episode time accrued before the last pause
        self._resumed_at_s: float | None = None  # vehicle time the clock (re)started; None = paused
        self._last_fix: FriendlyFix | None = None
        self._was_exposed = False
        self._was_attacked = False
        self._reported_outcome = RUNNING

    def start_at(self, north_m: float, east_m: float) -> None:
        """The mission starts with the vehicle at local (``north_m``, ``east_m``) (full scale), not at
        the local origin: a second flight from where the first one landed. The world's start
        position is put there; call it before the first :meth:`report`."""
        if self.steps or self._last_fix is not None:
            raise InputError("Referee.start_at: the mission has started already")
        self.origin_ne_m = self.world.pos[0] - np.array([north_m, east_m], dtype=np.float64)

    # --- state ------------------------------------------------------------------------------
    @property
    def outcome_code(self) -> int:
        """Index into ``icsrl_mav.world.OUTCOMES`` (0 = running)."""
        return int(self.world.outcome[0])

    @property
    def outcome(self) -> str:
        return OUTCOMES[self.outcome_code]

    @property
    def running(self) -> bool:
        return self.outcome_code == RUNNING

    @property
    def episode_time_s(self) -> float:
        """Scenario time of the world (decision steps x ``dt_s``)."""
        return float(self.world.t_s[0])

    @property
    def attack_time_s(self) -> float:
        return float(self.world.attack_time_s[0])

    @property
    def target_ne_m(self) -> tuple[float, float]:
        """Target centre from home (north_m, east_m); it moves in the dynamic scenario."""
        t = self.world.target[0] - self.origin_ne_m
        return float(t[0]), float(t[1])

    def stats(self) -> EpisodeStats:
        """The episode's statistics so far (outcome, exposure events and time, attack time, ...)."""
        return self.world.episode_stats()

    def visible_hostiles(self) -> list[HostileReport]:
        """Hostiles inside the friendly's sensor range at the last step, as measured, in local NED."""
        w = self.world
        meas_pos, meas_vel = w.meas_pos[0], w.meas_vel[0]
        reports = []
        for j in np.flatnonzero(w.visible[0]):
            p = meas_pos[j] - self.origin_ne_m
            v = meas_vel[j]
            reports.append(HostileReport(int(j), float(p[0]), float(p[1]), float(v[0]), float(v[1])))
        return reports

    # --- clock ------------------------------------------------------------------------------
    def pause(self) -> None:
        """Stop the episode clock until the next :meth:`report` (idempotent)."""
        if self._resumed_at_s is not None and self._last_fix is not None:
            self._banked_s += self._last_fix.t_s - self._resumed_at_s
        self._resumed_at_s = None

    def report(self, fix: FriendlyFix) -> list[ScenarioEvent]:
        """Take the friendly's latest fix; step the world at every decision-step boundary it passes.

        The first report after construction or :meth:`pause` only starts the clock. Raises
        :class:`InputError` (and changes nothing) for a non-finite fix, a negative speed, or a fix
        older than the last.
        """
        _check(fix, self._last_fix)
        if self._resumed_at_s is None:
            self._resumed_at_s = fix.t_s
        self._last_fix = fix
        clock_s = self._banked_s + (fix.t_s - self._resumed_at_s)
        dt_s = self.config.dt_s
        events: list[ScenarioEvent] = []
        while self.running and clock_s >= (self.steps + 1) * dt_s - STEP_TOLERANCE_S:
            events.extend(self._step(fix, dt_s))
        return events

    # --- one decision step --------------------------------------------------------------------
    def _step(self, fix: FriendlyFix, dt_s: float) -> list[ScenarioEvent]:
        before = self.world.episode_stats()
        pos = np.array([[fix.north_m, fix.east_m]]) + self.origin_ne_m
        self.world.step_external(pos, np.array([fix.speed_m_s]), np.array([fix.course_rad]), dt_s)
        self.steps += 1
        return self._events(before, self.world.episode_stats())

    def _events(self, before: EpisodeStats, after: EpisodeStats) -> list[ScenarioEvent]:
        # Exposed (attacked) on a step = its exposure (attack) time grew during the step.
        exposed = bool(after.exposure_time_s[0] > before.exposure_time_s[0])
        attacked = bool(after.attack_time_s[0] > before.attack_time_s[0])
        t = float(after.time_s[0])
        found: list[tuple[EventKind, Severity, str]] = []
        if exposed and not self._was_exposed:
            found.append((EventKind.EXPOSED, Severity.WARNING, EXPOSED_TEXT))
        elif self._was_exposed and not exposed:
            found.append((EventKind.CLEARED, Severity.INFO, "Scenario: no longer exposed"))
        if attacked and not self._was_attacked:
            attack_s = float(after.attack_time_s[0])
            text = f"Scenario: under attack ({attack_s:.0f}/{self.config.t_safe_s:.0f} s)"
            found.append((EventKind.UNDER_ATTACK, Severity.CRITICAL, text))
        self._was_exposed, self._was_attacked = exposed, attacked
        outcome = int(after.outcome[0])
        if outcome != self._reported_outcome:
            self._reported_outcome = outcome
            if outcome == SUCCESS:
                found.append((EventKind.SUCCESS, Severity.NOTICE, f"Scenario: target reached t={t:.0f}s"))
            else:
                text = f"Scenario: failed ({OUTCOMES[outcome]}) t={t:.0f}s"
                found.append((EventKind.FAILED, Severity.CRITICAL, text))
        return [ScenarioEvent(kind, sev, text, self.steps, t) for kind, sev, text in found]


def _check(fix: FriendlyFix, last: FriendlyFix | None) -> None:
    values = {
        "t_s": fix.t_s,
        "north_m": fix.north_m,
        "east_m": fix.east_m,
        "speed_m_s": fix.speed_m_s,
        "course_rad": fix.course_rad,
    }
    bad = [f"{name}={value}" for name, value in values.items() if not math.isfinite(value)]
    if bad:
        raise InputError(f"Referee.report: non-finite friendly fix ({', '.join(bad)})")
    if fix.speed_m_s < 0.0:
        raise InputError(f"Referee.report: negative ground speed {fix.speed_m_s} m/s")
    if last is not None and fix.t_s < last.t_s:
        raise InputError(f"Referee.report: fix at t={fix.t_s} s is older than the last one (t={last.t_s} s)")
