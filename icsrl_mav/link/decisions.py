"""Our own records in a tlog, both ways: the mission header and one record per decision.

``icsrl fly`` and ``icsrl demo`` log two kinds of frames that are never sent (source system 255);
:mod:`icsrl_mav.link.replay` reads them back:

- a STATUSTEXT ``icsrl fly: METHOD seed S SCENARIO K=SCALE`` at the mission start
  (:func:`header_frame`, :func:`parse_header`);
- one MEMORY_VECT per decision (:data:`DECISION_RECORD_TYPE`): vehicle time, a, w, expert as
  float64, right after the decision (:func:`decision_frame`, :func:`decode_decision`).

A decision log apart from the tlog (``decisions.jsonl``, one ``DecisionRecord.to_json()`` a line)
is read by :func:`load_decisions`.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError
from icsrl_mav.pipeline import DecisionRecord

HEADER_PREFIX = "icsrl fly:"
DECISION_RECORD_TYPE = 0x1C
DECISION_RECORD_VER = 1


@dataclass(frozen=True)
class MissionHeader:
    method: str
    seed: int
    scenario: str
    scale: float


def header_frame(header: str) -> mav.MAVLink_message:
    """The STATUSTEXT ``icsrl fly: HEADER`` (``METHOD seed S SCENARIO K=SCALE``), cut to its 50 bytes."""
    text = f"{HEADER_PREFIX} {header}".strip()[:50]
    return mav.MAVLink_statustext_message(mav.MAV_SEVERITY_INFO, text.encode(), 0, 0)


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


@dataclass(frozen=True)
class RecordedDecision:
    """A decision as the live loop made it: vehicle time, command, winning expert."""

    t_s: float
    a: float
    w: float
    expert: int | None


def decision_frame(record: DecisionRecord) -> mav.MAVLink_message:
    """The decision as a MEMORY_VECT for the tlog: ``<dddd`` t_s, a, w, expert (-1: none)."""
    a, w = record.command
    expert = -1 if record.expert is None else record.expert
    raw = struct.pack("<dddd", record.t_s, a, w, float(expert))
    values = list(struct.unpack("<32b", raw))
    return mav.MAVLink_memory_vect_message(record.step & 0xFFFF, DECISION_RECORD_VER, DECISION_RECORD_TYPE, values)


def decode_decision(msg: mav.MAVLink_message) -> RecordedDecision | None:
    """One of our decision records (:func:`decision_frame`) as a :class:`RecordedDecision`, else None."""
    if msg.get_type() != "MEMORY_VECT" or msg.type != DECISION_RECORD_TYPE or msg.ver != DECISION_RECORD_VER:
        return None
    t_s, a, w, expert = struct.unpack("<dddd", struct.pack("<32b", *msg.value))
    return RecordedDecision(t_s, a, w, None if expert < 0 else int(expert))


def load_decisions(path: Path | str) -> tuple[list[RecordedDecision], float | None]:
    """The decisions of an ``icsrl fly`` decision log (``decisions.jsonl``) and its scale K.

    Raises :class:`ConfigError` naming the file and line of anything that is not one, or of a
    decision whose time is not finite or not after the one before (the pipeline decides forward).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--decisions {path}: cannot read it: {exc}") from None
    out, scale = [], None
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            a, w = (float(v) for v in row["command"])
            expert = row.get("expert")
            out.append(RecordedDecision(float(row["t_s"]), a, w, None if expert is None else int(expert)))
            scale = float(row.get("scale", 1.0)) if scale is None else scale
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"--decisions {path}, line {number}: not an icsrl fly decision ({exc!r})") from None
        t_s = out[-1].t_s
        if not math.isfinite(t_s) or (len(out) > 1 and not t_s > out[-2].t_s):
            before = f" after the previous decision's t_s={out[-2].t_s}" if len(out) > 1 else ""
            raise ConfigError(f"--decisions {path}, line {number}: t_s={t_s} is not a finite time{before}")
    if not out:
        raise ConfigError(f"--decisions {path}: no decisions in it")
    return out, scale
