"""The live decision pipeline: telemetry values in, one :class:`Decision` per decision step out.

Pure and synchronous (no sockets, no clock, no pymavlink): the link edge decodes MAVLink into
the values below, and the same code serves live flight, lockstep evaluation and replay.

Per decision step (whole multiples of the scenario's ``dt_s`` of vehicle time):

``(t_s, OwnState, [HostileMeasurement], MissionState)``
  -> :class:`DecisionPipeline` builds the :class:`~icsrl_mav.observation.DecisionInput` (N = 1)
  exactly as ``World.decision_input()`` does in-process: own state, target, episode time, time
  under attack, and the hostiles *measured in this step* in stable slots (one slot per ICAO
  address, kept while it lives)
  -> ``Method.decide`` -> :class:`DecisionRecord` (JSON-serialisable, the decision log's line).

The episode time a decision sees (``DecisionInput.t_s``, the scan time of an ICS-RL method's
tracker) always advances with the decision steps: it is the reported ``MissionState.episode_t_s``
where that advanced since the last decision, else the last decision's carried forward on the
decision steps (its NAMED_VALUE_FLOAT was lost, arrives late or out of order, or the referee
has not stepped yet: :meth:`DecisionPipeline.episode_time`; the live loop first waits a little
for the report, :meth:`DecisionPipeline.episode_advanced`). A method never sees one episode time
twice, so a link fault cannot end a mission in the tracker.

A method that needs track history or intent predictions (ICS-RL) keeps its own ``IntentStage``
inside; the pipeline gives every method the same measured input. A method with state sized by
the batch may offer ``prepare(n)``: the pipeline calls ``prepare(1)`` when it is made, so the
first decision does not build it.

Frames and units: reports are local NED from home (``north_m``, ``east_m``, m and m/s); the
method sees the scenario's area frame, ``world = local / scale + origin_ne_m``. ``scale`` K
(``--scale``) flies a geometrically similar mission: every distance and speed of the vehicle
is K times the scenario's, times unchanged, so reports are divided by K and the commanded
acceleration is multiplied by K (turn rates unchanged).

:class:`CommandIntegrator` turns the decision ``(a, w)`` into the velocity and yaw-rate setpoint
streamed between decisions: it integrates the scenario's own kinematics
(``world.kinematics.step_friendly``, paper Eq. 5-6, at the scenario's sub-step), so a vehicle
that tracks velocity setpoints flies the point-mass model the policy was trained on, and the
speed never drops below ``v_min``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.methods import Method
from icsrl_mav.observation import Decision, DecisionInput
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world.kinematics import clip_command, step_friendly

HOVER_SPEED_M_S = 0.1
"""Below this ground speed the course is the yaw (a hovering vehicle's velocity direction is noise)."""
STEP_TOLERANCE_S = 1e-6
"""Vehicle clocks tick in milliseconds: a decision time counts as reached this close to it."""


@dataclass(frozen=True)
class OwnState:
    """The vehicle as its autopilot reports it: local NED from home, at vehicle time ``t_s``."""

    t_s: float
    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float
    yaw_rad: float = 0.0

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.vn_m_s, self.ve_m_s)

    @property
    def course_rad(self) -> float:
        """Course over ground from north, clockwise; the yaw while hovering."""
        if self.speed_m_s > HOVER_SPEED_M_S:
            return math.atan2(self.ve_m_s, self.vn_m_s)
        return self.yaw_rad


@dataclass(frozen=True)
class HostileMeasurement:
    """One hostile as a sensor (ADSB_VEHICLE) reported it: local NED from home, at ``t_s``."""

    icao: int
    t_s: float
    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float


@dataclass(frozen=True)
class MissionState:
    """The scenario around the vehicle: target (local NED from home), episode clocks."""

    target_north_m: float
    target_east_m: float
    episode_t_s: float
    attack_time_s: float = 0.0


@dataclass(frozen=True)
class PipelineConfig:
    """One live decision loop's configuration (``icsrl fly`` maps its flags onto it)."""

    scenario: ScenarioConfig
    origin_ne_m: tuple[float, float] = (0.0, 0.0)
    """Area-frame position of home: ``world = local / scale + origin_ne_m``."""
    scale: float = 1.0
    """K: the vehicle flies every distance and speed K times the scenario's (times unchanged)."""
    max_report_age_s: float | None = None
    """A hostile report this old or older at the decision time is not a measurement of this step
    (None: one decision step, ``scenario.dt_s``, so the previous step's report never counts)."""
    icao_base: int | None = None
    """If given, ICAO ``icao_base + k`` (k < K) always sits in slot k (``sim_vehicle``'s numbering,
    so slots equal the in-process world's); other addresses take the lowest free slot."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ConfigError(f"PipelineConfig: scale must be a positive number, got {self.scale}")
        if self.max_report_age_s is not None and not self.max_report_age_s > 0:
            raise ConfigError(f"PipelineConfig: max_report_age_s must be > 0, got {self.max_report_age_s}")

    @property
    def report_age_s(self) -> float:
        return self.scenario.dt_s if self.max_report_age_s is None else self.max_report_age_s


class HostileSlots:
    """Stable slots for ICAO addresses: a hostile keeps its slot while it is reported.

    A slot whose hostile has not been reported for ``forget_after_s`` is freed for a newcomer
    (only needed when more than K addresses are seen).
    """

    def __init__(self, k: int, icao_base: int | None = None, forget_after_s: float = 30.0) -> None:
        self.k = k
        self.icao_base = icao_base
        self.forget_after_s = forget_after_s
        self.slot_of: dict[int, int] = {}
        self.last_seen_s: dict[int, float] = {}

    def slot(self, icao: int, t_s: float) -> int | None:
        """The slot of ``icao`` (assigned on first sight), or None when every slot is taken."""
        found = self.slot_of.get(icao)
        if found is None:
            found = self._assign(icao, t_s)
            if found is None:
                return None
        self.last_seen_s[icao] = max(t_s, self.last_seen_s.get(icao, t_s))
        return found

    def _assign(self, icao: int, t_s: float) -> int | None:
        fixed = None if self.icao_base is None else icao - self.icao_base
        taken = {s: a for a, s in self.slot_of.items()}
        if fixed is not None and 0 <= fixed < self.k and fixed not in taken:
            choice: int | None = fixed
        else:
            reserved = set(range(self.k)) if self.icao_base is not None else set()
            free = [s for s in range(self.k) if s not in taken]
            preferred = [s for s in free if s not in reserved] or free
            choice = preferred[0] if preferred else None
        if choice is None:  # every slot taken: reuse the one silent for longest, if it is old enough
            icao_old = min(self.slot_of, key=lambda a: self.last_seen_s[a])
            if t_s - self.last_seen_s[icao_old] < self.forget_after_s:
                return None
            choice = self.slot_of.pop(icao_old)
            del self.last_seen_s[icao_old]
        self.slot_of[icao] = choice
        return choice


@dataclass(frozen=True)
class DecisionRecord:
    """One decision: what the method saw and answered (one line of the decision log)."""

    t_s: float
    """Vehicle time of the decision (a whole decision step)."""
    step: int
    """Decision step index: ``round(t_s / dt_s)`` since the pipeline's start time."""
    x: DecisionInput
    """The method's input (N = 1, area frame, full scale)."""
    decision: Decision
    hostiles: tuple[dict[str, Any], ...] = ()
    """The reports used: icao, slot, age_s."""
    rejected: tuple[dict[str, Any], ...] = ()
    """Reports not used this step, with the reason."""
    scale: float = 1.0
    episode_carried_s: float = 0.0
    """How far the episode time was carried past the reported one (0: as reported; see
    :meth:`DecisionPipeline.episode_time`)."""

    @property
    def command(self) -> tuple[float, float]:
        a, w = self.decision.command[0]
        return float(a), float(w)

    @property
    def expert(self) -> int | None:
        return None if self.decision.expert is None else int(self.decision.expert[0])

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable dict (floats as Python floats, so a log round-trips bit-exactly)."""
        x, d = self.x, self.decision
        valid = np.flatnonzero(x.hostile_valid[0])
        out: dict[str, Any] = {
            "t_s": self.t_s,
            "step": self.step,
            "scale": self.scale,
            "own": {
                "north_m": float(x.pos_m[0, 0]),
                "east_m": float(x.pos_m[0, 1]),
                "vn_m_s": float(x.vel_m_s[0, 0]),
                "ve_m_s": float(x.vel_m_s[0, 1]),
                "speed_m_s": float(x.speed_m_s[0]),
                "heading_rad": float(x.heading_rad[0]),
            },
            "target": [float(x.target_m[0, 0]), float(x.target_m[0, 1])],
            "episode_t_s": float(x.t_s[0]),
            "attack_time_s": float(x.attack_time_s[0]),
            "hostiles": [
                {
                    **meta,
                    "north_m": float(x.hostile_pos_m[0, meta["slot"], 0]),
                    "east_m": float(x.hostile_pos_m[0, meta["slot"], 1]),
                    "vn_m_s": float(x.hostile_vel_m_s[0, meta["slot"], 0]),
                    "ve_m_s": float(x.hostile_vel_m_s[0, meta["slot"], 1]),
                }
                for meta in self.hostiles
                if meta["slot"] in valid
            ],
            "rejected": list(self.rejected),
            "command": list(self.command),
            "action": None if d.action is None else int(d.action[0]),
            "expert": self.expert,
        }
        if self.episode_carried_s:
            out["episode_carried_s"] = self.episode_carried_s
        for key, value in d.info.items():
            out[key] = _jsonable_row(value)
        return out


def _jsonable_row(value: Any) -> Any:
    """Row 0 of a per-row diagnostic array as nested lists (other values as they are, if simple)."""
    if isinstance(value, np.ndarray):
        return value[0].tolist() if value.ndim >= 1 and value.shape[0] == 1 else value.tolist()
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    return repr(value)


class DecisionPipeline:
    """Builds each decision step's :class:`DecisionInput` from reports and asks the method."""

    def __init__(self, config: PipelineConfig, method: Method) -> None:
        self.config = config
        self.method = method
        self.slots = HostileSlots(config.scenario.n_hostiles, config.icao_base)
        self.start_t_s: float | None = None
        self.last_step = -1
        self.last_episode_t_s: float | None = None
        """The episode time the last decision saw (None before the first)."""
        self.method.reset(None)
        prepare = getattr(method, "prepare", None)  # a method with state per batch size builds it now
        if prepare is not None:
            prepare(1)

    @property
    def dt_s(self) -> float:
        return self.config.scenario.dt_s

    def start(self, t_s: float) -> None:
        """Decisions fall at ``t_s + j * dt_s`` of vehicle time from now on."""
        self.start_t_s = t_s
        self.last_step = -1
        self.last_episode_t_s = None

    def step_at(self, t_s: float) -> int | None:
        """The decision step due at vehicle time ``t_s`` (a new whole step), else None."""
        if self.start_t_s is None:
            self.start(t_s)
        assert self.start_t_s is not None
        j = math.floor((t_s - self.start_t_s) / self.dt_s + STEP_TOLERANCE_S / self.dt_s)
        return j if j > self.last_step else None

    def decision_time(self, step: int) -> float:
        assert self.start_t_s is not None
        return self.start_t_s + step * self.dt_s

    def episode_advanced(self, reported_s: float) -> bool:
        """Whether the reported episode time is later than the one the last decision saw (always
        true before the first): false while the scenario's report of a new step is lost or late."""
        return self.last_episode_t_s is None or reported_s > self.last_episode_t_s + STEP_TOLERANCE_S

    def episode_time(self, step: int, reported_s: float) -> float:
        """The episode time decision ``step`` sees: the reported one where it advanced since the last
        decision (:meth:`episode_advanced`), else the last decision's carried forward by the decision
        steps since (whole steps of ``dt_s``). Strictly later than the last decision's either way, so
        the tracker of a method never gets one scan time twice; and a carried time never outlives
        the next report that advances, so it cannot drift from the scenario's clock.

        Pure: :meth:`decide` calls it and remembers the answer.
        """
        if self.last_episode_t_s is None or step <= self.last_step or self.episode_advanced(reported_s):
            return reported_s
        return self.last_episode_t_s + (step - self.last_step) * self.dt_s

    def build_input(
        self, t_s: float, own: OwnState, hostiles: Iterable[HostileMeasurement], mission: MissionState
    ) -> tuple[DecisionInput, tuple[dict[str, Any], ...], tuple[dict[str, Any], ...]]:
        """The DecisionInput at ``t_s`` (area frame, full scale), the reports used and those rejected.

        A hostile counts as measured at ``t_s`` when its latest report is at most
        ``max_report_age_s`` old (and not from the future); its position is moved to ``t_s`` with
        its reported velocity (an age of 0 leaves it exactly as reported).

        Every value is checked as a Python float, before and after the change of frame (a finite
        report can overflow there): a bad hostile report is rejected as non-finite, a bad own or
        mission value raises :class:`InputError` naming it. The arrays are then finite and shaped by
        construction (``DecisionInput.validate``'s checks, without its pass over the arrays).
        """
        c = self.config
        k, inv = c.scenario.n_hostiles, 1.0 / c.scale
        ox, oy = c.origin_ne_m
        latest: dict[int, HostileMeasurement] = {}
        for h in hostiles:
            if h.icao not in latest or h.t_s >= latest[h.icao].t_s:
                latest[h.icao] = h
        valid = [False] * k
        h_pos, h_vel = [(0.0, 0.0)] * k, [(0.0, 0.0)] * k
        used: list[dict[str, Any]] = []
        rejected: list[dict[str, Any]] = []
        for icao in sorted(latest):
            h = latest[icao]
            age = t_s - h.t_s
            reason = None
            lead = max(age, 0.0)
            vn, ve = h.vn_m_s * inv, h.ve_m_s * inv
            n_m = h.north_m * inv + ox
            e_m = h.east_m * inv + oy
            if lead > 0.0:
                n_m, e_m = n_m + vn * lead, e_m + ve * lead
            if not all(math.isfinite(v) for v in (h.t_s, h.north_m, h.east_m, h.vn_m_s, h.ve_m_s, n_m, e_m, vn, ve)):
                reason = "non-finite"
            elif age < -STEP_TOLERANCE_S:
                reason = f"from the future ({-age:.3f} s)"
            elif age > c.report_age_s - STEP_TOLERANCE_S:
                reason = f"stale ({age:.3f} s >= {c.report_age_s} s)"
            slot = None if reason else self.slots.slot(icao, h.t_s)
            if reason is None and slot is None:
                reason = f"no free slot (K = {k})"
            if reason is not None or slot is None:
                rejected.append({"icao": int(icao), "reason": reason})
                continue
            valid[slot] = True
            h_pos[slot] = (n_m, e_m)
            h_vel[slot] = (vn, ve)
            used.append({"icao": int(icao), "slot": int(slot), "age_s": float(age)})
        own_values = {
            "pos_m": (own.north_m * inv + ox, own.east_m * inv + oy),
            "vel_m_s": (own.vn_m_s * inv, own.ve_m_s * inv),
            "speed_m_s": (own.speed_m_s * inv,),
            "heading_rad": (own.course_rad,),
            "target_m": (mission.target_north_m * inv + ox, mission.target_east_m * inv + oy),
            "t_s": (mission.episode_t_s,),
            "attack_time_s": (mission.attack_time_s,),
        }
        for name, values in own_values.items():
            if not all(math.isfinite(v) for v in values):
                raise InputError(f"pipeline.{name}: non-finite value in row(s) [0] ({values})")
        x = DecisionInput(
            t_s=np.array(own_values["t_s"]),
            pos_m=np.array([own_values["pos_m"]]),
            vel_m_s=np.array([own_values["vel_m_s"]]),
            speed_m_s=np.array(own_values["speed_m_s"]),
            heading_rad=np.array(own_values["heading_rad"]),
            target_m=np.array([own_values["target_m"]]),
            attack_time_s=np.array(own_values["attack_time_s"]),
            hostile_id=np.arange(k, dtype=np.int64)[None, :],
            hostile_valid=np.array([valid]),
            hostile_pos_m=np.array([h_pos]),
            hostile_vel_m_s=np.array([h_vel]),
        )
        return x, tuple(used), tuple(rejected)

    def decide(
        self,
        t_s: float,
        own: OwnState,
        hostiles: Iterable[HostileMeasurement],
        mission: MissionState,
        step: int | None = None,
    ) -> DecisionRecord:
        """Decide at vehicle time ``t_s`` (the caller checks :meth:`step_at` first), as decision
        ``step`` (None: the step due at ``t_s``, or the one after the last).

        Raises :class:`InputError` on a non-finite own state (nothing is decided then).
        """
        values = (own.north_m, own.east_m, own.vn_m_s, own.ve_m_s, own.yaw_rad, t_s)
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"pipeline: non-finite own state at t={t_s} s: {own}")
        if step is None:
            step = self.step_at(t_s)
        if step is None or step <= self.last_step:
            step = self.last_step + 1
        episode_t_s = self.episode_time(step, mission.episode_t_s)
        carried_s = episode_t_s - mission.episode_t_s
        if carried_s:
            mission = dataclasses.replace(mission, episode_t_s=episode_t_s)
        self.last_step = step
        if math.isfinite(episode_t_s):
            self.last_episode_t_s = episode_t_s
        x, used, rejected = self.build_input(t_s, own, hostiles, mission)
        decision = self.method.decide(x)
        return DecisionRecord(t_s, step, x, decision, used, rejected, self.config.scale, carried_s)


@dataclass
class VelocitySetpoint:
    """What the link streams: local NED velocity (vehicle scale) and yaw rate."""

    vn_m_s: float
    ve_m_s: float
    yaw_rate_rad_s: float


@dataclass
class CommandIntegrator:
    """(a, w) -> the velocity + yaw-rate setpoint between decisions, by the scenario's kinematics.

    At each decision the command is integrated over one decision step in the scenario's
    sub-steps (``step_friendly``, semi-implicit Euler: the velocity of sub-step j is flown
    during it); :meth:`setpoint` answers the velocity in force at a vehicle time. Speeds stay in
    ``[v_min, v_max]``; velocities are multiplied by ``scale`` for the vehicle.
    """

    config: ScenarioConfig
    scale: float = 1.0
    speed_m_s: float = 0.0
    heading_rad: float = 0.0
    t0_s: float = 0.0
    plan: list[tuple[float, float]] = field(default_factory=list)
    turn_rate_rad_s: float = 0.0

    def start(self, speed_m_s: float, heading_rad: float) -> None:
        """Start from the vehicle's speed (full scale, clipped to [v_min, v_max]) and course."""
        c = self.config
        self.speed_m_s = min(max(speed_m_s, c.v_min_m_s), c.v_max_m_s)
        self.heading_rad = heading_rad
        self.plan = []

    def command(self, t_s: float, accel_m_s2: float, turn_rate_rad_s: float) -> None:
        """A new decision at vehicle time ``t_s`` (full-scale units); plans the next decision step."""
        c = self.config
        h = c.dt_s / c.substeps
        pos = np.zeros(2)
        speed, heading = np.array(self.speed_m_s), np.array(self.heading_rad)
        _, w = clip_command(c, np.array(accel_m_s2), np.array(turn_rate_rad_s), speed)
        self.plan = []
        for _ in range(c.substeps):
            pos, speed, heading = step_friendly(c, pos, speed, heading, np.array(accel_m_s2), w, h)
            self.plan.append((float(speed), float(heading)))
        self.turn_rate_rad_s = float(w)
        self.t0_s = t_s
        self.speed_m_s, self.heading_rad = self.plan[-1]

    def setpoint(self, t_s: float) -> VelocitySetpoint:
        """The setpoint in force at vehicle time ``t_s`` (the last sub-step after the plan ends)."""
        c = self.config
        if not self.plan:
            speed, heading, rate = self.speed_m_s, self.heading_rad, 0.0
        else:
            h = c.dt_s / c.substeps
            j = min(max(int((t_s - self.t0_s) / h + STEP_TOLERANCE_S), 0), len(self.plan) - 1)
            speed, heading = self.plan[j]
            rate = self.turn_rate_rad_s
        v = speed * self.scale
        return VelocitySetpoint(v * math.cos(heading), v * math.sin(heading), rate)


def expert_names(records: Iterable[DecisionRecord]) -> tuple[str, ...] | None:
    """The ensemble's expert names from decision records (``Decision.info["experts"]``), None for a
    method without named experts."""
    for r in records:
        names = r.decision.info.get("experts")
        if names is not None:
            return tuple(str(n) for n in names)
    return None


def summarise_experts(records: Iterable[DecisionRecord]) -> dict[str, int]:
    """Decisions won by each expert (ensembles), by the ensemble's expert names in expert order
    (``{"nav": n, "main": m, "eva": k}``; ``Decision.info["experts"]``), an expert that never won
    with 0; ``"expert E"`` for an index the method does not name. Empty for a method without experts."""
    records = list(records)
    names = expert_names(records) or ()
    counts: dict[str, int] = dict.fromkeys(names, 0)
    for r in records:
        if r.expert is not None:
            name = names[r.expert] if 0 <= r.expert < len(names) else f"expert {r.expert}"
            counts[name] = counts.get(name, 0) + 1
    return counts


def mission_time_s(records: Sequence[DecisionRecord], episode_time_s: float | None) -> float:
    """The one mission time of a flight (fly, demo, replay and their figures): the scenario's episode
    clock when it is known (the referee's ``episode_time_s``, or the vehicle's ``ep_t_s``), else the
    span of the decisions (0 without any)."""
    if episode_time_s is not None:
        return float(episode_time_s)
    return records[-1].t_s - records[0].t_s if records else 0.0


def format_expert_usage(counts: Mapping[str, int]) -> str:
    """``nav 12 / main 40 / eva 50 decisions`` (:func:`summarise_experts`'s counts; ``none`` if empty)."""
    if not counts:
        return "none"
    return " / ".join(f"{name} {n}" for name, n in counts.items()) + " decisions"


def record_from_json(line: Mapping[str, Any]) -> tuple[float, tuple[float, float], int | None]:
    """``(t_s, command, expert)`` of a decision-log line (what replay compares)."""
    return float(line["t_s"]), (float(line["command"][0]), float(line["command"][1])), line.get("expert")
