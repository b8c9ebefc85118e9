"""Typed decoding: MAVLink telemetry becomes the pipeline's values here and nowhere else.

:class:`Telemetry` is fed every received message (:meth:`Telemetry.update`) and keeps, in
vehicle time (``time_boot_ms``):

- the own state (:class:`~icsrl_mav.pipeline.OwnState`, local NED from home) from
  LOCAL_POSITION_NED (preferred) or GLOBAL_POSITION_INT (converted about HOME_POSITION, or the
  first fix when no home was reported), with the yaw from ATTITUDE; a fix older than the one
  held (a duplicated or reordered frame) is ignored, so the own state's time, the decision clock
  of ``icsrl fly``, never goes back;
- hostiles from ADSB_VEHICLE by ICAO address (:class:`~icsrl_mav.pipeline.HostileMeasurement`):
  ADSB carries no timestamp, so a report is stamped with the time of the own fix that preceded
  it (:attr:`Telemetry.fix_t_s`; ``sim_vehicle`` sends each step's reports after that step's
  LOCAL_POSITION_NED), never later than the decision made on that fix;
  lat/lon converted to local NED, ground speed and heading to a NED velocity;
- the scenario values of ``sim_vehicle`` (NAMED_VALUE_FLOAT: target, episode time, time under
  attack, outcome, home's area-frame position);
- the autopilot identity, mode and armed flag from the vehicle's HEARTBEAT, and STATUSTEXTs.

On a live link (:attr:`Telemetry.check_sequence`), a vehicle's frame that repeats or falls
behind the newest one from its sender (MAVLink's sequence number, per system and component,
within half its 256 range) is a duplicate or came out of order on the link: it is ignored,
so a late ADSB_VEHICLE or NAMED_VALUE_FLOAT (which carry no time) never overwrites a newer
value. A sender's sequence restarts with a new link
(:meth:`Telemetry.forget_sequences`); one that does not number its frames (32 "behind" in a row)
is not judged by it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import GeoPoint, NedFrame
from icsrl_mav.pipeline import HostileMeasurement, MissionState, OwnState

SIM_ICAO_BASE = 0xC1C500
"""``sim_vehicle`` reports hostile k as ICAO ``0xC1C500 + k``."""
ADSB_HEADING_INVALID = 65535
SEQ_WINDOW = 128
"""A frame whose sequence number is 0..127 behind its sender's newest repeats or trails it."""
SEQ_UNNUMBERED_RUN = 32
"""This many such frames in a row: the sender does not number its frames (no check for it)."""


@dataclass(frozen=True)
class VehicleIdentity:
    """Who the vehicle says it is (its HEARTBEAT)."""

    system_id: int
    component_id: int
    autopilot: int
    vehicle_type: int
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def autopilot_name(self) -> str:
        entry = mav.enums["MAV_AUTOPILOT"].get(self.autopilot)
        return entry.name if entry is not None else str(self.autopilot)

    @property
    def type_name(self) -> str:
        entry = mav.enums["MAV_TYPE"].get(self.vehicle_type)
        return entry.name if entry is not None else str(self.vehicle_type)


@dataclass
class Telemetry:
    """The latest typed state of one vehicle, from the messages passed to :meth:`update`."""

    target_system: int | None = None
    """Only messages from this system count (None: the first vehicle heard)."""
    time_boot_ms: int = 0
    own: OwnState | None = None
    down_m: float = 0.0
    vehicle: VehicleIdentity | None = None
    hostiles: dict[int, HostileMeasurement] = field(default_factory=dict)
    scenario: dict[str, float] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    home: GeoPoint | None = None
    messages: int = 0
    prearm_ok: bool | None = None
    """SYS_STATUS's PREARM_CHECK health bit (ArduPilot >= 4.1, sim_vehicle); None until reported."""
    scenario_sources: frozenset[int] = frozenset()
    """Other systems whose ADSB_VEHICLE and NAMED_VALUE_FLOAT count (replay: the hostiles and
    scenario state ``icsrl fly --threats sim:SEED`` logged as the ground station, system 255)."""
    scenario_exclusive: bool = False
    """Only :attr:`scenario_sources` give ADSB_VEHICLE and NAMED_VALUE_FLOAT, not the vehicle:
    ``--threats sim:SEED`` against a vehicle that plays a scenario of its own (``sim_vehicle``),
    whose hostiles and outcome are not the mission's."""
    check_sequence: bool = False
    """Ignore a vehicle frame that repeats or trails its sender's newest (a live link: the session
    sets it; a log's frames, e.g. a dataflash log's, need not be numbered)."""
    out_of_order: int = 0
    """Frames ignored as duplicated or out of order (by their sequence number)."""
    _frame: NedFrame | None = None
    _yaw_rad: float = 0.0
    _has_local: bool = False
    _last_seq: dict[tuple[int, int], int] = field(default_factory=dict)
    _behind_run: dict[tuple[int, int], int] = field(default_factory=dict)
    _unnumbered: set[tuple[int, int]] = field(default_factory=set)

    @property
    def t_s(self) -> float:
        """The newest ``time_boot_ms`` of any frame (s)."""
        return self.time_boot_ms / 1000.0

    @property
    def fix_t_s(self) -> float:
        """The time of the newest own fix (s; :attr:`t_s` before the first): ``icsrl fly``'s decision clock."""
        return self.own.t_s if self.own is not None else self.t_s

    def update(self, msg: mav.MAVLink_message) -> None:
        """Take one received message (others' systems and GCS traffic are ignored)."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if msg.type == mav.MAV_TYPE_GCS or msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
                return  # another ground station, or a companion computer
            if self.target_system is None:
                self.target_system = src
        scenario_kind = kind in ("ADSB_VEHICLE", "NAMED_VALUE_FLOAT")
        scenario_frame = src in self.scenario_sources and scenario_kind
        if self.target_system is not None and src != self.target_system and not scenario_frame:
            return
        if self.scenario_exclusive and scenario_kind and not scenario_frame:
            return  # the vehicle's own scenario: not this mission's
        if self.check_sequence and src == self.target_system and self._behind(msg):  # not our own scenario's
            self.out_of_order += 1
            return
        self.messages += 1
        t = getattr(msg, "time_boot_ms", None)
        if t is not None and t > self.time_boot_ms:
            self.time_boot_ms = t
        handler = _HANDLERS.get(kind)
        if handler is not None:
            handler(self, msg)

    def _behind(self, msg: mav.MAVLink_message) -> bool:
        """Whether ``msg`` repeats or trails the newest frame from its sender (then not taken)."""
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if sender in self._unnumbered:
            return False
        seq, last = msg.get_seq(), self._last_seq.get(sender)
        if last is not None and (last - seq) % 256 < SEQ_WINDOW:
            self._behind_run[sender] = run = self._behind_run.get(sender, 0) + 1
            if run <= SEQ_UNNUMBERED_RUN:
                return True
            self._unnumbered.add(sender)  # it does not number its frames: never judged by them again
            return False
        self._last_seq[sender], self._behind_run[sender] = seq, 0
        return False

    def forget_sequences(self) -> None:
        """A new link: the senders' sequence numbers start afresh."""
        self._last_seq.clear()
        self._behind_run.clear()
        self._unnumbered.clear()

    # --- decoders ---------------------------------------------------------------------------
    def _sys_status(self, msg: mav.MAVLink_message) -> None:
        # Only where the bit is marked present: PX4 leaves PREARM_CHECK out of `present` (its
        # health bit is set regardless), so there it stays unknown and arming readiness is STANDBY.
        bit = mav.MAV_SYS_STATUS_PREARM_CHECK
        if msg.onboard_control_sensors_present & bit:
            self.prearm_ok = bool(msg.onboard_control_sensors_health & bit)

    def _heartbeat(self, msg: mav.MAVLink_message) -> None:
        self.vehicle = VehicleIdentity(
            msg.get_srcSystem(),
            msg.get_srcComponent(),
            msg.autopilot,
            msg.type,
            msg.base_mode,
            msg.custom_mode,
            msg.system_status,
        )

    def _older_fix(self, time_boot_ms: int) -> bool:
        """A fix older than the own state held (reordered on the link): ignored."""
        return self.own is not None and time_boot_ms / 1000.0 < self.own.t_s

    def _local(self, msg: mav.MAVLink_message) -> None:
        if self._has_local and self._older_fix(msg.time_boot_ms):
            return
        self._has_local = True
        self.down_m = float(msg.z)
        self.own = OwnState(
            msg.time_boot_ms / 1000.0, float(msg.x), float(msg.y), float(msg.vx), float(msg.vy), self._yaw_rad
        )

    def _global(self, msg: mav.MAVLink_message) -> None:
        if self._frame is None:  # no HOME_POSITION yet: home is below the first fix
            self.home = self.home or GeoPoint(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3 - msg.relative_alt * 1e-3)
            self._frame = NedFrame(self.home)
        if self._has_local or self._older_fix(msg.time_boot_ms):
            return  # LOCAL_POSITION_NED is the vehicle's own frame: prefer it
        n, e, d = self._frame.to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        self.down_m = d
        self.own = OwnState(msg.time_boot_ms / 1000.0, n, e, msg.vx / 100.0, msg.vy / 100.0, self._yaw_rad)

    def _home(self, msg: mav.MAVLink_message) -> None:
        home = GeoPoint(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        if self.home != home:
            self.home, self._frame = home, NedFrame(home)

    def _attitude(self, msg: mav.MAVLink_message) -> None:
        self._yaw_rad = float(msg.yaw)
        if self.own is not None:
            self.own = dataclasses.replace(self.own, yaw_rad=self._yaw_rad)

    def _adsb(self, msg: mav.MAVLink_message) -> None:
        if self._frame is None:
            return  # no home yet: cannot place it
        n, e, _ = self._frame.to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.altitude * 1e-3)
        speed = msg.hor_velocity / 100.0
        heading = math.radians(msg.heading / 100.0) if msg.heading != ADSB_HEADING_INVALID else 0.0
        vn, ve = speed * math.cos(heading), speed * math.sin(heading)
        self.hostiles[int(msg.ICAO_address)] = HostileMeasurement(int(msg.ICAO_address), self.fix_t_s, n, e, vn, ve)

    def _named_value(self, msg: mav.MAVLink_message) -> None:
        name = msg.name.decode() if isinstance(msg.name, bytes) else msg.name
        self.scenario[name.rstrip("\x00")] = float(msg.value)

    def _statustext(self, msg: mav.MAVLink_message) -> None:
        text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
        self.texts.append(text.rstrip("\x00"))

    # --- views --------------------------------------------------------------------------------
    def mission(self) -> MissionState | None:
        """The scenario state reported by ``sim_vehicle`` (None until its target is known)."""
        s = self.scenario
        if "tgt_n_m" not in s or "tgt_e_m" not in s:
            return None
        return MissionState(s["tgt_n_m"], s["tgt_e_m"], s.get("ep_t_s", 0.0), s.get("att_t_s", 0.0))

    def origin_ne_m(self) -> tuple[float, float] | None:
        """Home's area-frame position as ``sim_vehicle`` reports it (None if not reported)."""
        s = self.scenario
        return (s["org_n_m"], s["org_e_m"]) if "org_n_m" in s and "org_e_m" in s else None

    def hostiles_at(self, t_s: float) -> list[HostileMeasurement]:
        """Every ICAO's latest report (the pipeline decides which are measurements of the step)."""
        return list(self.hostiles.values())


_HANDLERS = {
    "HEARTBEAT": Telemetry._heartbeat,
    "SYS_STATUS": Telemetry._sys_status,
    "LOCAL_POSITION_NED": Telemetry._local,
    "GLOBAL_POSITION_INT": Telemetry._global,
    "HOME_POSITION": Telemetry._home,
    "ATTITUDE": Telemetry._attitude,
    "ADSB_VEHICLE": Telemetry._adsb,
    "NAMED_VALUE_FLOAT": Telemetry._named_value,
    "STATUSTEXT": Telemetry._statustext,
}
