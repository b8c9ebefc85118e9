"""Replay a flight log: rebuild own state and tracks over time, re-run the pipeline at the decisions.

Logs read (:func:`log_records`): a ``.tlog`` (ours, MAVProxy's, QGroundControl's, any ground
station's) and an ArduPilot dataflash ``.bin`` (:mod:`icsrl_mav.link.dataflash` turns it into
the frames the vehicle streamed). The format comes from the file's first bytes, never its name
(:func:`detect_format`); the readers stream, so memory does not grow with the log.

Our own tlogs (``icsrl fly``, ``icsrl demo``) also hold two kinds of records logged but never
sent (source system 255), both written and read by :mod:`icsrl_mav.link.decisions`:

- a STATUSTEXT ``icsrl fly: METHOD seed S SCENARIO K=SCALE`` at the mission start;
- one MEMORY_VECT per decision (``DECISION_RECORD_TYPE``): vehicle time, a, w, expert as
  float64, right after the decision.

:func:`replay_log` feeds the frames in log order into a fresh
:class:`~icsrl_mav.link.telemetry.Telemetry`. Where the decisions are:

- **recorded in the log** (ours): at each record a fresh pipeline (same method, same seed) decides
  at the recorded time from the state the live loop had then; bit-exact;
- **given apart** (``decisions``: a ``decisions.jsonl`` of ``icsrl fly`` next to a ``.bin`` or
  another station's tlog of the same flight): each is re-run just before the first frame stamped
  later than its time, which is when a lockstep loop decides; the vehicle's other log quantises
  and samples its state otherwise, so matches are close rather than guaranteed;
- **nowhere**: no decisions, the flight's metrics only (:class:`FlightMetrics`).

The hostiles and scenario state come from the log (``sim_vehicle``'s ADSB_VEHICLE and
NAMED_VALUE_FLOAT, or those ``--threats sim:SEED`` logged), or, with ``threats_seed``, from the
scenario's referee run here against the log's own state from the first decision on, as
``icsrl fly --threats sim:SEED`` runs it (:class:`~icsrl_mav.link.sim_threats.SimThreats`, one
step for both; an autopilot's own log knows no hostiles). A log cut
short or corrupt ends the replay with the reader's error (its byte offset) in
:attr:`ReplayResult.error`, after replaying what was readable.

A log whose vehicle clock restarts (the vehicle rebooted mid-log, or two logs concatenated) is
replayed up to the restart and stops there cleanly with :class:`ClockRestart` in
:attr:`ReplayResult.error`, naming the byte offset of the first record whose time went back: the
own state, the tracks and the decisions of one boot cannot continue into another (a second
flight is replayed from its own log, or cut off with ``tests/data/cut_tlog.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError, InputError, LinkError
from icsrl_mav.link.autopilot import mode_name
from icsrl_mav.link.dataflash import FMT_TYPE, HEAD, DataflashTruncated, dataflash_frames
from icsrl_mav.link.decisions import MissionHeader, RecordedDecision, decode_decision, parse_header
from icsrl_mav.link.mavlink import GCS_SYSTEM_ID, ConnectionSpec
from icsrl_mav.link.sim_threats import SimThreats
from icsrl_mav.link.telemetry import SIM_ICAO_BASE, Telemetry
from icsrl_mav.link.tlog import (
    MAGIC_V1,
    MAGIC_V2,
    STAMP,
    V2_SIGNED_FLAG,
    TlogRecord,
    TlogTruncated,
    frame_length,
    read_tlog_records,
)
from icsrl_mav.link.ulog import MAGIC as ULOG_MAGIC
from icsrl_mav.link.ulog import UlogTruncated, ulog_frames
from icsrl_mav.methods import Method
from icsrl_mav.pipeline import DecisionPipeline, DecisionRecord, OwnState, PipelineConfig
from icsrl_mav.scenario import ScenarioConfig

SNIFF_BYTES = 1024
"""How much of a file's start :func:`detect_format` reads (room for three tlog records)."""


def _looks_dataflash(head: bytes) -> bool:
    """A dataflash log starts with its first FMT message: 0xA3 0x95 0x80."""
    return head.startswith(HEAD + bytes([FMT_TYPE]))


def _looks_tlog(head: bytes) -> bool:
    """A tlog starts with an 8-byte timestamp and a MAVLink frame (0xFE, or 0xFD with no
    incompatibility flag but signing); so do the next records, up to three, that ``head`` holds
    (random bytes pass each check with a chance of about 1/128, 1/16,000 for a v2 frame)."""
    offset = 0
    for _ in range(3):
        start = offset + STAMP.size
        if start + 2 >= len(head):
            return offset > 0
        magic = head[start]
        if magic not in (MAGIC_V1, MAGIC_V2) or (magic == MAGIC_V2 and head[start + 2] & ~V2_SIGNED_FLAG):
            return False
        offset = start + (frame_length(head, start) or 0)
    return True


def _looks_ulog(head: bytes) -> bool:
    """A PX4 ULog starts with its magic, ``ULog\x01\x12\x35``."""
    return head.startswith(ULOG_MAGIC)


LOG_FORMATS: dict[str, tuple[Callable[[bytes], bool], Callable[[Path], Iterator[tuple[int, TlogRecord]]]]] = {
    "dataflash": (_looks_dataflash, dataflash_frames),
    "ulog": (_looks_ulog, ulog_frames),
    "tlog": (_looks_tlog, read_tlog_records),
}
"""The log formats replay reads, in the order :func:`detect_format` tries them: name -> (a test
of the file's first :data:`SNIFF_BYTES` bytes, the reader of ``(byte offset, record)``). A third
format (PX4 ULog: ``ULog\x01\x12\x35``) adds its entry here."""


def detect_format(path: Path | str) -> str | None:
    """The format of the log at ``path`` from its content (:data:`LOG_FORMATS`): ``"tlog"``,
    ``"dataflash"``, or None for anything else (an empty file included). The file name's
    extension plays no part. :class:`InputError` if it cannot be read."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(SNIFF_BYTES)
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    return next((name for name, (test, _) in LOG_FORMATS.items() if test(head)), None)


def _unknown_format(path: Path) -> InputError:
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as exc:
        return InputError(f"cannot read {path}: {exc}")
    if not head:
        return InputError(
            f"{path} holds no MAVLink frames (the file is empty); expected a .tlog, a dataflash .bin or a .ulg"
        )
    shown = " ".join(f"{b:02x}" for b in head)
    return InputError(
        f"{path} is not a tlog or dataflash log: it starts {shown} (a tlog starts with an 8-byte timestamp "
        "and 0xfd or 0xfe, a dataflash log with a3 95 80; nor a PX4 ULog, 55 4c 6f 67 01 12 35)"
    )


def log_records(path: Path | str) -> Iterator[tuple[int, TlogRecord]]:
    """``(byte offset, record)`` of every frame of a ``.tlog`` or of a dataflash ``.bin`` (the
    format from the content: :func:`detect_format`), then the reader's error for a log cut short or
    corrupt (its byte offset). :class:`InputError` (at once) for a file in neither format."""
    path = Path(path)
    kind = detect_format(path)
    if kind is None:
        raise _unknown_format(path)
    return LOG_FORMATS[kind][1](path)


class ClockRestart(LinkError):
    """The log's vehicle time went back (a reboot, or logs concatenated): ``offset`` is the byte
    where the record that went back starts; the replay stops before it (module docstring)."""

    def __init__(self, path: Path | str, offset: int, what: str, before_s: float, after_s: float) -> None:
        super().__init__(
            f"{path}: vehicle time went back at byte {offset}: {what} at t={after_s:.3f} s after t={before_s:.3f} s "
            "(the vehicle rebooted or logs were joined); the replay stops there"
        )
        self.path, self.offset, self.before_s, self.after_s = path, offset, before_s, after_s


CLOCK_RESTART_S = 5.0
"""A sender's ``time_boot_ms`` going back more than this below the latest it sent is a clock
restart (streams of one sender interleave by well under a second)."""


@dataclass
class ReplayedDecision:
    t_s: float
    recorded: tuple[float, float, int | None]
    replayed: tuple[float, float, int | None]

    close: bool = False
    """Same expert, and a and w each within :data:`CLOSE_FRACTION` of their range (2 a_max, 2 w_max)."""

    @property
    def match(self) -> bool:
        return self.recorded == self.replayed

    def to_json(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "match": self.match,
            "close": self.close,
            "recorded": list(self.recorded),
            "replayed": list(self.replayed),
        }


CLOSE_FRACTION = 0.01
"""A replayed command counts as close within 1% of the command's range (the scenario's limits)."""


@dataclass
class FlightMetrics:
    """What a log says of the flight itself, decisions or not (own state, vehicle time)."""

    first_t_s: float | None = None
    last_t_s: float | None = None
    distance_m: float = 0.0
    """Horizontal path length, local NED."""
    max_speed_m_s: float = 0.0
    max_altitude_m: float = 0.0
    """Highest point above home (the local frame's origin)."""
    modes: list[int] = field(default_factory=list)
    """HEARTBEAT custom modes in the order flown (consecutive repeats dropped)."""
    mode_names: list[str] = field(default_factory=list)
    """Their names (``GUIDED``, ``OFFBOARD``, ..., :func:`~icsrl_mav.link.autopilot.mode_name`)."""
    track: list[tuple[float, float, float]] = field(default_factory=list)
    """``(t_s, north_m, east_m)`` local NED, at most every :data:`TRACK_EVERY_S`; at most
    :data:`MAX_TRACK_POINTS` (a longer flight keeps every other point and doubles the spacing)."""
    profile: list[tuple[float, float, float]] = field(default_factory=list)
    """``(t_s, speed_m_s, altitude_m)`` at the times of :attr:`track`: horizontal ground speed and
    height above home (the local frame's origin)."""
    _last: OwnState | None = None
    _track_every_s: float | None = None

    def add(self, own: OwnState, down_m: float) -> None:
        if self._last is not None and own.t_s <= self._last.t_s:
            return
        if self._last is not None:
            step_m = math.hypot(own.north_m - self._last.north_m, own.east_m - self._last.east_m)
            if step_m <= MAX_FLOWN_SPEED_M_S * (own.t_s - self._last.t_s):
                self.distance_m += step_m  # a faster jump is a change of frame (home arriving after a fix)
        if self.first_t_s is None:
            self.first_t_s = own.t_s
        every = self._track_every_s or TRACK_EVERY_S
        if not self.track or own.t_s - self.track[-1][0] >= every:
            self.track.append((own.t_s, own.north_m, own.east_m))
            self.profile.append((own.t_s, own.speed_m_s, -down_m))
            if len(self.track) > MAX_TRACK_POINTS:
                self.track, self._track_every_s = self.track[::2], 2 * every
                self.profile = self.profile[::2]
        self.last_t_s = own.t_s
        self.max_speed_m_s = max(self.max_speed_m_s, own.speed_m_s)
        self.max_altitude_m = max(self.max_altitude_m, -down_m)
        self._last = own

    def mode(self, custom_mode: int, name: str) -> None:
        if not self.modes or self.modes[-1] != custom_mode:
            self.modes.append(custom_mode)
            self.mode_names.append(name)

    def summary(self) -> dict[str, Any]:
        duration = None if self.first_t_s is None or self.last_t_s is None else self.last_t_s - self.first_t_s
        return {
            "duration_s": duration,
            "first_t_s": self.first_t_s,
            "distance_m": self.distance_m,
            "max_speed_m_s": self.max_speed_m_s,
            "max_altitude_m": self.max_altitude_m,
            "modes": self.modes,
            "mode_names": self.mode_names,
        }


TRACK_EVERY_S = 0.5
MAX_TRACK_POINTS = 100_000
"""The drawn track's bound: 14 hours of flight at :data:`TRACK_EVERY_S` (memory stays bounded)."""
MAX_FLOWN_SPEED_M_S = 150.0
"""A position jump faster than this is not flown (a log that starts mid-flight converts its first
GLOBAL_POSITION_INT about that fix until HOME_POSITION arrives)."""


@dataclass
class ReplayResult:
    frames: int = 0
    header: MissionHeader | None = None
    decisions: list[ReplayedDecision] = field(default_factory=list)
    records: list[DecisionRecord] = field(default_factory=list)
    outcome: str | None = None
    """The scenario's outcome (None: the log has no scenario state and no referee ran)."""
    flight: FlightMetrics = field(default_factory=FlightMetrics)
    error: LinkError | None = None
    """Why the replay stopped early (a truncated or corrupt log), after replaying what was readable."""
    exposure_events: int | None = None
    """Exposure events of the scenario (the referee's, or the vehicle's ``Scenario: exposed`` texts
    in a log that carries the scenario state); None where neither is known."""
    mission_time_s: float | None = None
    """The mission time (:func:`~icsrl_mav.pipeline.mission_time_s`: the scenario's clock, else the
    decisions' span); None for a log with neither."""
    expert_usage: dict[str, int] = field(default_factory=dict)
    """Decisions won by each expert, by name (:func:`~icsrl_mav.pipeline.summarise_experts`)."""
    waypoints: Any = None
    """The referee's patrol loops ``(K, 4, 2)`` when one ran (``threats_seed``)."""

    @property
    def matched(self) -> int:
        return sum(d.match for d in self.decisions)

    @property
    def close(self) -> int:
        return sum(d.close for d in self.decisions)

    def command_error(self) -> dict[str, float] | None:
        """Largest |replayed - recorded| of a and w over the decisions (None without decisions)."""
        if not self.decisions:
            return None
        da = max(abs(d.replayed[0] - d.recorded[0]) for d in self.decisions)
        dw = max(abs(d.replayed[1] - d.recorded[1]) for d in self.decisions)
        return {"max_abs_a_m_s2": da, "max_abs_w_rad_s": dw}

    def summary(self) -> dict[str, Any]:
        n = len(self.decisions)
        cut = self.error.offset if isinstance(self.error, TlogTruncated | DataflashTruncated | UlogTruncated) else None
        restart = self.error.offset if isinstance(self.error, ClockRestart) else None
        return {
            "decisions": n,
            "matched": self.matched,
            "match_rate": self.matched / n if n else None,
            "close": self.close,
            "command_error": self.command_error(),
            "outcome": self.outcome,
            "exposure_events": self.exposure_events,
            "mission_time_s": self.mission_time_s,
            "expert_usage": self.expert_usage,
            "frames": self.frames,
            "method": None if self.header is None else self.header.method,
            "flight": self.flight.summary(),
            "error": None if self.error is None else str(self.error),
            "truncated_at_byte": cut,
            "clock_restart_at_byte": restart,
            "per_decision": [d.to_json() for d in self.decisions],
        }


def check_has_frames(path: Path | str) -> None:
    """Raise :class:`InputError` unless ``path`` holds at least one MAVLink message (an empty file,
    random text, a file in another format): replaying such a file reports nothing."""
    path = Path(path)
    records = log_records(path)  # InputError: empty, or in no format replay reads
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    try:
        for _, record in records:
            if any(msg.get_type() != "BAD_DATA" for msg in _messages(parser, record.frame)):
                return
    except LinkError as exc:
        why = f"it stops being a log at its start: {exc}"
    else:
        size = path.stat().st_size
        why = "the file is empty" if size == 0 else f"none in its {size} bytes"
    raise InputError(f"{path} holds no MAVLink frames ({why}); expected a .tlog or an ArduPilot dataflash .bin")


def read_header(path: Path | str) -> MissionHeader | None:
    """The mission header of one of our tlogs (None if it has none, or for a dataflash log)."""
    if detect_format(path) != "tlog":
        return None
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    try:
        for _, record in read_tlog_records(path):
            for msg in _messages(parser, record.frame):
                if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == GCS_SYSTEM_ID:
                    header = parse_header(_text(msg))
                    if header is not None:
                        return header
    except LinkError:
        return None
    return None


def _messages(parser: mav.MAVLink, frame: bytes) -> list[mav.MAVLink_message]:
    """What ``parser.parse_buffer(frame)`` returns (BAD_DATA included), for one record's frame.

    A well-formed frame on an empty parser buffer is decoded at once (the same ``decode``
    ``parse_buffer`` calls, without its byte-by-byte state machine: most of a replay's parsing
    time); anything else takes ``parse_buffer`` itself, so damaged frames read exactly as before."""
    if parser.buf_len() == 0 and len(frame) > 2 and (frame[0] == MAGIC_V1 or not frame[2] & ~V2_SIGNED_FLAG):
        try:
            msg = parser.decode(bytearray(frame))
        except mav.MAVError:
            pass
        else:
            parser.total_bytes_received += len(frame)
            parser.total_packets_received += 1
            return [msg]
    return parser.parse_buffer(frame) or []


def _text(msg: mav.MAVLink_message) -> str:
    raw = msg.text
    return (raw.decode(errors="replace") if isinstance(raw, bytes) else raw).rstrip("\x00")


def replay_log(
    path: Path | str,
    make_method: Callable[[], Method] | None,
    config: ScenarioConfig,
    scale: float = 1.0,
    *,
    decisions: list[RecordedDecision] | None = None,
    threats_seed: int | None = None,
    target: tuple[str, tuple[float, float]] | None = None,
) -> ReplayResult:
    """Replay ``path`` (module docstring). ``make_method`` None: no decisions are re-run.

    ``target`` (``("ne", (north_m, east_m))`` or ``("latlon", (lat_deg, lon_deg))``) moves the
    referee's target as ``fly --target-ne`` / ``--target-latlon`` did (with ``threats_seed``)."""
    from icsrl_mav.world import OUTCOMES

    builder = ResultBuilder(make_method, config, scale, decisions, threats_seed, target)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    clock = _ClockWatch(path)
    try:
        for offset, record in log_records(path):
            for msg in _messages(parser, record.frame):
                if msg.get_type() != "BAD_DATA":
                    clock.check(offset, msg)
                    builder.take(msg)
        builder.finish()
    except LinkError as exc:
        builder.result.error = exc
    out = builder.result
    builder.scenario_metrics()
    code = builder.outcome_code()
    if code is not None:
        out.outcome = OUTCOMES[code] if 0 <= code < len(OUTCOMES) else str(code)
    return out


replay_tlog = replay_log
"""The name of :func:`replay_log` from when it read our tlogs only."""


class _ClockWatch:
    """Raises :class:`ClockRestart` at the first message whose sender's clock went back: its
    ``time_boot_ms`` more than :data:`CLOCK_RESTART_S` below the latest of that sender (system,
    component), or one of our decision records not later than the previous one (the pipeline
    decides forward in time only)."""

    def __init__(self, path: Path | str) -> None:
        self.path = path
        self.latest_ms: dict[tuple[int, int], int] = {}
        self.decision_s: float | None = None

    def check(self, offset: int, msg: mav.MAVLink_message) -> None:
        t_ms = getattr(msg, "time_boot_ms", None)
        if isinstance(t_ms, int):
            key = (msg.get_srcSystem(), msg.get_srcComponent())
            latest = self.latest_ms.get(key)
            if latest is None or t_ms > latest:
                self.latest_ms[key] = t_ms
            elif latest - t_ms > CLOCK_RESTART_S * 1000:
                raise ClockRestart(self.path, offset, msg.get_type(), latest / 1000, t_ms / 1000)
        elif msg.get_srcSystem() == GCS_SYSTEM_ID and msg.get_type() == "MEMORY_VECT":
            decision = decode_decision(msg)
            if decision is not None:
                if self.decision_s is not None and not decision.t_s > self.decision_s:  # NaN too
                    raise ClockRestart(self.path, offset, "a decision record", self.decision_s, decision.t_s)
                self.decision_s = decision.t_s


class ResultBuilder:
    """Feeds frames to the telemetry and re-runs decisions (one replay)."""

    def __init__(
        self,
        make_method: Callable[[], Method] | None,
        config: ScenarioConfig,
        scale: float,
        decisions: list[RecordedDecision] | None = None,
        threats_seed: int | None = None,
        target: tuple[str, tuple[float, float]] | None = None,
    ) -> None:
        if target is not None and threats_seed is None:
            raise ConfigError(
                "a replay target (--target-ne, --target-latlon) moves the referee's: give --threats sim:SEED"
            )
        self.target = target
        self.make_method, self.config, self.scale = make_method, config, scale
        # with a referee here, the vehicle's own scenario frames (sim_vehicle's) are not the mission's, as in fly
        self.telemetry = Telemetry(
            scenario_sources=frozenset({GCS_SYSTEM_ID}), scenario_exclusive=threats_seed is not None
        )
        self.pipeline: DecisionPipeline | None = None
        self.result = ReplayResult()
        self.pending = list(reversed(decisions)) if decisions is not None else None
        """Decisions given apart, next one last (None: the log's own records are used)."""
        self.threats: SimThreats | None = None
        if threats_seed is not None:  # the same referee and encoder as icsrl fly
            self.threats = SimThreats(config, threats_seed, scale)
            self.result.waypoints = self.threats.referee.world.h_waypoints[0]
            self.encoder = mav.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=0)
        self._started = False
        self._logged_start: dict[str, float] = {}
        """``st_n_m``/``st_e_m`` of fly's referee (SimThreats.start_at); absent in older logs: 0."""
        self._ticks = False
        """True once the log shows fly's loop ticks (our setpoints, records): the referee is then
        given the own state once a tick, where fly gave it; else at every own-state update."""
        self._reported: OwnState | None = None

    def take(self, msg: mav.MAVLink_message) -> None:
        self.result.frames += 1
        tel = self.telemetry
        if msg.get_srcSystem() == GCS_SYSTEM_ID:
            kind = msg.get_type()
            if kind in TICK_FRAMES:
                self._ticks = True
                if self._started and tel.own is not None and tel.own is not self._reported:
                    self._report()  # fly reported to its referee first thing in a tick
            if kind == "STATUSTEXT" and self.result.header is None:
                self.result.header = parse_header(_text(msg))
                if self.result.header is not None:
                    return
            decision = decode_decision(msg) if kind == "MEMORY_VECT" else None
            if decision is not None:
                if self.pending is None:
                    self._decide(decision)
                return
            if self.threats is not None and kind in ("ADSB_VEHICLE", "NAMED_VALUE_FLOAT"):
                if kind == "NAMED_VALUE_FLOAT" and not self._started:
                    name = msg.name.decode() if isinstance(msg.name, bytes) else msg.name
                    if name.rstrip("\x00") in ("st_n_m", "st_e_m"):  # where fly's referee started
                        self._logged_start[name.rstrip("\x00")] = float(msg.value)
                return  # a referee runs here: the flight's own logged threats would be a second one
        t_ms = getattr(msg, "time_boot_ms", None)
        if self.pending and t_ms is not None and msg.get_srcSystem() != GCS_SYSTEM_ID:
            while self.pending and t_ms / 1000.0 > self.pending[-1].t_s:
                self._decide(self.pending.pop())
        own_before = tel.own
        tel.update(msg)
        if _from_vehicle(msg, tel) and msg.get_type() == "HEARTBEAT" and tel.vehicle is not None:
            self.result.flight.mode(tel.vehicle.custom_mode, mode_name(tel.vehicle))
        if tel.own is not None and tel.own is not own_before:
            self.result.flight.add(tel.own, tel.down_m)
            if self._started and not self._ticks:
                self._report()

    def finish(self) -> None:
        """The log ended: decisions left run on the last state (a log that stops at the last one)."""
        while self.pending:
            d = self.pending.pop()
            if self.telemetry.own is None or d.t_s - self.telemetry.own.t_s > 1.0:
                break
            self._decide(d)

    def scenario_metrics(self) -> None:
        """Mission time, exposure events and expert usage once the log is read, as ``icsrl fly``
        computes them (``runtime.mission.Mission.finish``)."""
        from icsrl_mav.pipeline import mission_time_s, summarise_experts
        from icsrl_mav.referee import EXPOSED_TEXT, SCENARIO_TEXT_PREFIX

        out, scenario = self.result, self.telemetry.scenario
        out.expert_usage = summarise_experts(out.records)
        if self.threats is not None:
            clock = self.threats.referee.episode_time_s if self._started else None
        else:
            clock = scenario.get("ep_t_s")
            texts = self.telemetry.texts
            if "exp_n" in scenario:  # fly's referee logged its count (SimThreats.frames)
                out.exposure_events = int(scenario["exp_n"])
            elif scenario and any(t.startswith(SCENARIO_TEXT_PREFIX) for t in texts):
                out.exposure_events = sum(t == EXPOSED_TEXT for t in texts)  # the vehicle played the scenario
        if clock is not None or out.records:
            out.mission_time_s = mission_time_s(out.records, clock)

    def outcome_code(self) -> int | None:
        if self.threats is not None:
            return self.threats.referee.outcome_code if self._started else None
        code = self.telemetry.scenario.get("outcome")
        return None if code is None else int(code)

    def _report(self) -> None:
        """Give the referee the own state (:meth:`SimThreats.step`, as fly does); its hostiles and
        state become telemetry."""
        tel, threats = self.telemetry, self.threats
        if threats is None or tel.own is None:
            return
        self._reported = tel.own
        if threats.step(tel, self._pack, GCS_SYSTEM_ID) is None:
            return  # an older fix than the last (a log's streams interleaved): skipped, as fly does
        self.result.exposure_events = int(threats.referee.stats().exposure_events[0])

    def _pack(self, msg: mav.MAVLink_message) -> bytes:
        """A referee frame packed as fly's session packs it (our ids)."""
        return msg.pack(self.encoder)

    def _place_target(self) -> None:
        from icsrl_mav.geo import NedFrame

        if self.target is None or self.threats is None:
            return
        kind, (a, b) = self.target
        if kind == "latlon":
            home = self.telemetry.home
            if home is None:
                raise LinkError(
                    "--target-latlon needs the vehicle's home: no HOME_POSITION (or ORGN) before the mission"
                )
            a, b, _ = NedFrame(home).to_ned(a, b, home.alt_m)
        try:
            self.threats.set_target(a, b)
        except ConfigError as exc:
            raise LinkError(str(exc)) from None

    def _decide(self, recorded: RecordedDecision) -> None:
        tel = self.telemetry
        t_s = recorded.t_s
        if self.threats is not None and not self._started:
            self._started = True
            start = self._logged_start
            self.threats.start_at(start.get("st_n_m", 0.0), start.get("st_e_m", 0.0))
            # the referee's clock starts with the mission, as in fly: at the own state the first decision sees
            self._place_target()
            self._report()
        if self.make_method is None:
            return
        if self.pipeline is None:
            origin = tel.origin_ne_m() or (0.0, 0.0)
            config = PipelineConfig(self.config, origin, scale=self.scale, icao_base=SIM_ICAO_BASE)
            self.pipeline = DecisionPipeline(config, self.make_method())
            self.pipeline.start(t_s)
        mission, own = tel.mission(), tel.own
        if mission is None or own is None:
            what = "own state" if own is None else "scenario state (replay it with --threats sim:SEED)"
            raise LinkError(f"decision at t={t_s} s before any {what} in the log")
        record = self.pipeline.decide(t_s, own, tel.hostiles_at(t_s), mission)
        self.result.records.append(record)
        ra, rw = record.command
        c = self.config
        close = (
            record.expert == recorded.expert
            and abs(ra - recorded.a) <= CLOSE_FRACTION * 2 * c.a_max_m_s2
            and abs(rw - recorded.w) <= CLOSE_FRACTION * 2 * c.w_max_rad_s
        )
        recorded_cmd = (recorded.a, recorded.w, recorded.expert)
        self.result.decisions.append(ReplayedDecision(t_s, recorded_cmd, (ra, rw, record.expert), close))


TICK_FRAMES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "MEMORY_VECT", "NAMED_VALUE_FLOAT", "ADSB_VEHICLE"})
"""What our loop logs or sends in each tick, after reporting to its referee (not HEARTBEAT: it is
sent while reading)."""


def _from_vehicle(msg: mav.MAVLink_message, tel: Telemetry) -> bool:
    """True for a frame of the vehicle the telemetry follows."""
    return tel.target_system is not None and msg.get_srcSystem() == tel.target_system


@dataclass(frozen=True)
class PublishResult:
    frames: int
    log_s: float
    """Log time from the first frame to the last."""
    wall_s: float
    error: LinkError | None = None


def check_publish(address: str, speed: float) -> ConnectionSpec:
    """The parsed ``--publish`` address; :class:`ConfigError` for anything but ``udpout:`` or a bad speed."""
    from icsrl_mav.link.mavlink import parse_connection

    if not (math.isfinite(speed) and speed > 0):
        raise ConfigError(f"--speed must be a positive number, got {speed}")
    try:
        spec = parse_connection(address)
    except LinkError as exc:
        raise ConfigError(f"--publish: {exc}") from None
    if spec.kind != "udpout":
        raise ConfigError(f"--publish {address}: expected udpout:HOST:PORT (a ground station listening there)")
    return spec


def publish_log(
    path: Path | str, address: str, speed: float = 1.0, *, say: Callable[[str], None] | None = None
) -> PublishResult:
    """Re-send every frame of the log to ``address`` (``udpout:HOST:PORT``) at ``speed`` times the
    pace it was logged at, as pymavlink's ``mavplayback`` does, so a ground station can watch.

    Frames go out as they were logged (ids, sequence numbers and signatures untouched); a frame is
    sent when ``(its stamp - the first stamp) / speed`` of wall time has passed since the start (a
    late frame is sent at once, and the schedule does not slip). A log cut short is published up
    to the cut; the reader's error comes back in :attr:`PublishResult.error`.
    """
    import time

    from icsrl_mav.link.mavlink import connect

    conn = connect(check_publish(address, speed), wait_heartbeat_s=None)
    frames, first_us, last_us, error = 0, None, None, None
    start = time.monotonic()
    try:
        for _, record in log_records(path):
            if first_us is None:
                first_us = record.unix_us
            due = start + (record.unix_us - first_us) / 1e6 / speed
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            conn.write(record.frame)
            frames += 1
            last_us = record.unix_us
            if say is not None and frames % 5000 == 0:
                say(f"replay: published {frames} frames ({(last_us - first_us) / 1e6:.0f} s of the log)")
    except LinkError as exc:
        error = exc
    finally:
        conn.close()
    log_s = 0.0 if first_us is None or last_us is None else (last_us - first_us) / 1e6
    return PublishResult(frames, log_s, time.monotonic() - start, error)
