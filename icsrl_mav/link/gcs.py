"""``icsrl fly --gcs ADDRESS``: a ground station sees what the policy sees.

A person watching a mission in MAVProxy or QGroundControl sees the vehicle, but the hostiles
and the decisions exist only inside ``icsrl``. :class:`GcsForwarder` sends the ground station:

- every frame the vehicle sends, as it arrived (raw bytes: the vehicle's own ids and sequence);
- the scenario's hostiles as ADSB_VEHICLE and its state as NAMED_VALUE_FLOAT (``tgt_n_m``,
  ``ep_t_s``, ``exp_n``, ...) exactly as ``--threats sim:SEED`` logs them, and each decision as
  NAMED_VALUE_FLOAT ``ics_a`` (m/s2), ``ics_w`` (rad/s), ``ics_exp`` (the expert in control, by
  index; -1 for a method without experts) and ``ics_step``; a STATUSTEXT when the expert in
  control changes (``icsrl: expert eva``) and at each exposure (``icsrl: exposure 2``).

Our frames go out as the vehicle's companion computer: the vehicle's system id and component
191 (MAV_COMP_ID_ONBOARD_COMPUTER), so the ground station files them under the vehicle. What the
ground station sends (its HEARTBEAT, commands, parameter requests) goes to the vehicle only if
``forward_commands`` (``--gcs-commands``); otherwise it is dropped, counted, and said once.
"""

from __future__ import annotations

import argparse
import copy
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mavlink import mavutil

if TYPE_CHECKING:  # types only: the session and the pipeline's record are handed in, never built here
    from icsrl_mav.link.session import Session
    from icsrl_mav.pipeline import DecisionRecord

COMPANION_COMPONENT_ID = mav.MAV_COMP_ID_ONBOARD_COMPUTER
OURS_FORWARDED = frozenset({"ADSB_VEHICLE", "NAMED_VALUE_FLOAT", "STATUSTEXT"})
"""Which of our own logged frames (``Session.log_only``) a ground station gets: not the decision
records (MEMORY_VECT), which only our replay reads."""
GCS_READ_PER_TICK = 200
"""At most this many ground-station frames are read per tick (a flooding station cannot stall fly)."""


class GcsForwarder:
    """The ground-station side of a mission (module docstring). A :class:`~icsrl_mav.runtime.MissionPublisher`."""

    def __init__(self, address: str, *, forward_commands: bool = False, say: Callable[[str], None] = print) -> None:
        try:
            self.conn = mavutil.mavlink_connection(address, source_system=1, source_component=COMPANION_COMPONENT_ID)
        except (OSError, ValueError) as exc:
            raise LinkError(f"--gcs {address}: cannot open it: {exc}") from None
        self.address = address
        self.forward_commands = forward_commands
        self.say = say
        self.encoder = mav.MAVLink(None, srcSystem=1, srcComponent=COMPANION_COMPONENT_ID)
        self.forwarded = 0
        self.from_gcs = 0
        self.dropped_from_gcs = 0
        self._expert: int | None = None
        self._exposures = 0
        self._said_dropping = False
        self._session: Session | None = None

    def attach(self, session: Session) -> None:
        """Mirror ``session``'s frames from now on (``Session.mirror``)."""
        self._session = session
        session.mirror = self.mirror

    # --- to the ground station ----------------------------------------------------------------
    def _write(self, buf: bytes) -> None:
        try:
            self.conn.write(buf)
        except OSError:
            return  # a ground station that went away must not end the mission
        self.forwarded += 1

    def mirror(self, msg: mav.MAVLink_message, received: bool) -> None:
        """A frame the session received (``received``) or logged of its own."""
        if received:
            self._write(bytes(msg.get_msgbuf()))
        elif msg.get_type() in OURS_FORWARDED:
            self._send(msg)

    def _send(self, msg: mav.MAVLink_message) -> None:
        v = None if self._session is None else self._session.telemetry.vehicle
        if v is not None:
            self.encoder.srcSystem = v.system_id
        # Packed as a copy: ``msg`` is the session's (its buffer is what the session decodes and logs).
        self._write(bytes(copy.copy(msg).pack(self.encoder)))

    def _t_ms(self) -> int:
        return 0 if self._session is None else int(self._session.telemetry.time_boot_ms)

    def _named(self, name: str, value: float) -> None:
        self._send(mav.MAVLink_named_value_float_message(self._t_ms(), name.encode(), float(value)))

    def _text(self, text: str) -> None:
        self._send(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_INFO, text[:50].encode(), 0, 0))

    def decision(self, record: DecisionRecord) -> None:
        a, w = record.command
        expert = record.expert
        self._named("ics_a", a)
        self._named("ics_w", w)
        self._named("ics_exp", -1 if expert is None else expert)
        self._named("ics_step", record.step)
        if expert is not None and expert != self._expert:
            names = record.decision.info.get("experts")
            name = names[expert] if isinstance(names, (tuple, list)) and expert < len(names) else str(expert)
            self._text(f"icsrl: expert {name}")
        self._expert = expert

    def vehicle(self, session: Session) -> None:
        """Once a tick: exposures as STATUSTEXT; what the ground station sent, forwarded or dropped."""
        exposures = int(session.telemetry.scenario.get("exp_n", 0))
        if exposures > self._exposures:
            self._text(f"icsrl: exposure {exposures}")
        self._exposures = exposures
        for _ in range(GCS_READ_PER_TICK):
            try:
                msg = self.conn.recv_match(blocking=False)
            except (OSError, ConnectionError):
                return
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA":
                continue
            self.from_gcs += 1
            if self.forward_commands:
                session.conn.write(bytes(msg.get_msgbuf()))
            elif msg.get_type() != "HEARTBEAT":
                self.dropped_from_gcs += 1
                if not self._said_dropping:
                    self._said_dropping = True
                    self.say(
                        f"fly: the ground station at {self.address} sent {msg.get_type()}: not forwarded to the "
                        "vehicle (--gcs-commands forwards them)"
                    )

    def close(self) -> None:
        self.conn.close()

    def summary(self) -> dict[str, Any]:
        return {
            "address": self.address,
            "forwarded": self.forwarded,
            "from_gcs": self.from_gcs,
            "dropped_from_gcs": self.dropped_from_gcs,
        }


def open_gcs(args: argparse.Namespace, session: Session, prefix: str = "fly") -> GcsForwarder | None:
    """The forwarder of ``--gcs`` (None without it), attached to ``session``."""
    if getattr(args, "gcs", None) is None:
        return None
    gcs = GcsForwarder(args.gcs, forward_commands=args.gcs_commands)
    gcs.attach(session)
    commands = " (its commands go to the vehicle)" if args.gcs_commands else ""
    print(f"{prefix}: ground station at {args.gcs}{commands}")
    return gcs
