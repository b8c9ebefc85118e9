"""Replay a flight's tlog: rebuild the telemetry, re-run the pipeline at the recorded decisions.

Our own tlogs (``icsrl fly``, ``icsrl demo``) hold every frame received, in the order the live
loop took them, every frame sent, and two records logged but never sent (source system 255):

- a STATUSTEXT ``icsrl fly: METHOD seed S SCENARIO K=SCALE`` at the mission start;
- one MEMORY_VECT per decision (``runtime.DECISION_RECORD_TYPE``): vehicle time, a, w, expert
  as float64, right after the decision.

:func:`replay_tlog` feeds the frames in log order into a fresh
:class:`~icsrl_mav.link.telemetry.Telemetry`; at each decision record it asks a fresh
pipeline (same method, same seed) for the decision at the recorded time, from the state the
live loop had then, and compares bit for bit. A log cut short ends the replay with
:class:`~icsrl_mav.link.tlog.TlogTruncated` (its byte offset) in :attr:`ReplayResult.error`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mavlink import GCS_SYSTEM_ID
from icsrl_mav.link.telemetry import SIM_ICAO_BASE, Telemetry
from icsrl_mav.link.tlog import TlogTruncated, read_tlog_records
from icsrl_mav.methods import Method
from icsrl_mav.pipeline import DecisionPipeline, DecisionRecord, PipelineConfig
from icsrl_mav.scenario import ScenarioConfig

HEADER_PREFIX = "icsrl fly:"
DECISION_RECORD_TYPE = 0x1C
DECISION_RECORD_VER = 1


@dataclass(frozen=True)
class MissionHeader:
    method: str
    seed: int
    scenario: str
    scale: float


def parse_header(text: str) -> MissionHeader | None:
    """``icsrl fly: pso seed 4 static K=1`` -> its fields (None if it is not one)."""
    if not text.startswith(HEADER_PREFIX):
        return None
    words = text[len(HEADER_PREFIX) :].split()
    try:
        method, _, seed, scenario, scale = words[:5]
        return MissionHeader(method, int(seed), scenario, float(scale.removeprefix("K=")))
    except ValueError:
        return None


def decode_decision(msg: mav.MAVLink_message) -> tuple[float, float, float, int | None] | None:
    """``(t_s, a, w, expert)`` of one of our decision records, else None."""
    import struct

    if msg.get_type() != "MEMORY_VECT" or msg.type != DECISION_RECORD_TYPE or msg.ver != DECISION_RECORD_VER:
        return None
    t_s, a, w, expert = struct.unpack("<dddd", struct.pack("<32b", *msg.value))
    return t_s, a, w, None if expert < 0 else int(expert)


@dataclass
class ReplayedDecision:
    t_s: float
    recorded: tuple[float, float, int | None]
    replayed: tuple[float, float, int | None]

    @property
    def match(self) -> bool:
        return self.recorded == self.replayed

    def to_json(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "match": self.match, "recorded": list(self.recorded), "replayed": list(self.replayed)}


@dataclass
class ReplayResult:
    frames: int = 0
    header: MissionHeader | None = None
    decisions: list[ReplayedDecision] = field(default_factory=list)
    records: list[DecisionRecord] = field(default_factory=list)
    outcome: str = "running"
    error: LinkError | None = None
    """Why the replay stopped early (a truncated or corrupt log), after replaying what was readable."""

    @property
    def matched(self) -> int:
        return sum(d.match for d in self.decisions)

    def summary(self) -> dict[str, Any]:
        n = len(self.decisions)
        out: dict[str, Any] = {
            "decisions": n,
            "matched": self.matched,
            "match_rate": self.matched / n if n else None,
            "outcome": self.outcome,
            "frames": self.frames,
            "method": None if self.header is None else self.header.method,
            "error": None if self.error is None else str(self.error),
            "truncated_at_byte": self.error.offset if isinstance(self.error, TlogTruncated) else None,
        }
        out["per_decision"] = [d.to_json() for d in self.decisions]
        return out


def read_header(path: Path | str) -> MissionHeader | None:
    """The mission header of one of our tlogs (None if it has none)."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    try:
        for _, record in read_tlog_records(path):
            for msg in parser.parse_buffer(record.frame) or []:
                if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == GCS_SYSTEM_ID:
                    header = parse_header(_text(msg))
                    if header is not None:
                        return header
    except LinkError:
        return None
    return None


def _text(msg: mav.MAVLink_message) -> str:
    raw = msg.text
    return (raw.decode(errors="replace") if isinstance(raw, bytes) else raw).rstrip("\x00")


def replay_tlog(
    path: Path | str, make_method: Callable[[], Method], config: ScenarioConfig, scale: float = 1.0
) -> ReplayResult:
    """Re-run the pipeline at every decision recorded in ``path``; see the module docstring."""
    from icsrl_mav.world import OUTCOMES

    result = ResultBuilder(make_method, config, scale)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    try:
        for _, record in read_tlog_records(path):
            for msg in parser.parse_buffer(record.frame) or []:
                if msg.get_type() != "BAD_DATA":
                    result.take(msg)
    except LinkError as exc:
        result.result.error = exc
    out = result.result
    code = int(result.telemetry.scenario.get("outcome", 0))
    out.outcome = OUTCOMES[code] if 0 <= code < len(OUTCOMES) else str(code)
    return out


class ResultBuilder:
    """Feeds frames to the telemetry and re-runs decisions (one replay)."""

    def __init__(self, make_method: Callable[[], Method], config: ScenarioConfig, scale: float) -> None:
        self.make_method, self.config, self.scale = make_method, config, scale
        self.telemetry = Telemetry(scenario_sources=frozenset({GCS_SYSTEM_ID}))
        self.pipeline: DecisionPipeline | None = None
        self.result = ReplayResult()

    def take(self, msg: mav.MAVLink_message) -> None:
        self.result.frames += 1
        if msg.get_srcSystem() == GCS_SYSTEM_ID:
            kind = msg.get_type()
            if kind == "STATUSTEXT" and self.result.header is None:
                self.result.header = parse_header(_text(msg))
                return
            decision = decode_decision(msg) if kind == "MEMORY_VECT" else None
            if decision is not None:
                self._decide(*decision)
                return
        self.telemetry.update(msg)

    def _decide(self, t_s: float, a: float, w: float, expert: int | None) -> None:
        tel = self.telemetry
        if self.pipeline is None:
            origin = tel.origin_ne_m() or (0.0, 0.0)
            config = PipelineConfig(self.config, origin, scale=self.scale, icao_base=SIM_ICAO_BASE)
            self.pipeline = DecisionPipeline(config, self.make_method())
            self.pipeline.start(t_s)
        mission, own = tel.mission(), tel.own
        if mission is None or own is None:
            raise LinkError(f"decision at t={t_s} s before any own state or scenario state in the log")
        record = self.pipeline.decide(t_s, own, tel.hostiles_at(t_s), mission)
        self.result.records.append(record)
        ra, rw = record.command
        self.result.decisions.append(ReplayedDecision(t_s, (a, w, expert), (ra, rw, record.expert)))
