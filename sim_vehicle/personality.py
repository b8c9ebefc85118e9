"""What an autopilot personality is: the part of the vehicle that differs between ArduPilot and PX4.

The vehicle flies one set of internal, ArduCopter-like modes (:mod:`sim_vehicle.vehicle`); a
personality says how they look on the wire and what the autopilot does where the two stacks
differ. :class:`~sim_vehicle.vehicle.Vehicle` chooses one when it is made
(``VehicleConfig.autopilot``; :data:`sim_vehicle.vehicle.PERSONALITIES`) and asks it at each
such point, never which one it is:

| point | ArduPilot (:mod:`sim_vehicle.ardupilot`) | PX4 (:mod:`sim_vehicle.px4`) |
| --- | --- | --- |
| HEARTBEAT | ArduCopter's mode number, ARDUPILOTMEGA | ``main << 16 \\| sub << 24``, PX4 |
| SET_MODE, DO_SET_MODE | the mode number | main / sub mode; OFFBOARD needs a setpoint stream |
| a setpoint outside GUIDED | ignored | feeds the stream OFFBOARD needs |
| setpoint timeout | ``GUID_TIMEOUT``: hold position | ``COM_OF_LOSS_T``: the mode ``COM_OBL_RC_ACT`` names |
| NAV_TAKEOFF | GUIDED, armed, landed; param7 above home | armed, landed; param7 AMSL; AUTO.TAKEOFF then AUTO.LOITER |
| parameters | every value REAL32 | INT32 byte-wise; a PARAM_SET of the wrong type refused |

A personality sees the vehicle only through :class:`Airframe`, so it imports nothing of
:mod:`sim_vehicle.vehicle`.
"""

from __future__ import annotations

from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.geo import NedFrame
from sim_vehicle.params import ParamSpec, ParamStore
from sim_vehicle.setpoints import Decoded


class Airframe(Protocol):
    """The vehicle as a personality uses it: its state and the few actions a mode change takes."""

    t_s: float
    mode: int
    armed: bool
    params: ParamStore
    frame: NedFrame

    @property
    def landed(self) -> bool: ...

    def set_mode(self, mode: int) -> bool:
        """Switch the internal mode (False: no such mode)."""
        ...

    def text(self, severity: int, text: str) -> None:
        """STATUSTEXT to every link."""
        ...

    def accept_setpoint(self, decoded: Decoded) -> None:
        """Fly ``decoded`` if the vehicle flies setpoints now (GUIDED, armed, in the air)."""
        ...

    def begin_takeoff(self, alt_m: float) -> int:
        """Climb to ``alt_m`` above home from where the vehicle stands; a MAV_RESULT."""
        ...


class Autopilot(Protocol):
    """One personality of the vehicle (ArduPilot or PX4), made once per vehicle."""

    param_specs: tuple[ParamSpec, ...]
    """The parameter set it reports, in PARAM_VALUE index order."""
    setpoint_timeout_param: str
    """The parameter (s) after which a velocity or acceleration setpoint is stale."""

    def heartbeat_mode(self) -> tuple[int, int]:
        """(HEARTBEAT ``custom_mode``, MAV_AUTOPILOT) of the vehicle's mode now."""
        ...

    def set_custom_mode(self, custom_mode: int) -> int:
        """SET_MODE with a HEARTBEAT-encoded ``custom_mode``; a MAV_RESULT."""
        ...

    def set_mode_command(self, p: tuple[float, ...]) -> int:
        """DO_SET_MODE (``p``: its seven params, param1 already checked); a MAV_RESULT."""
        ...

    def admits_setpoint(self, decoded: Decoded) -> bool:
        """Whether a decoded setpoint goes on to the vehicle (which flies it in GUIDED only)."""
        ...

    def setpoint_lost(self) -> None:
        """A GUIDED setpoint went stale; the vehicle already holds at its stopping point."""
        ...

    def takeoff(self, p: tuple[float, ...]) -> int:
        """NAV_TAKEOFF (``p``: its seven params); a MAV_RESULT."""
        ...

    def takeoff_reached(self) -> None:
        """A take-off reached its altitude (the vehicle is in the air)."""
        ...

    def param_field(self, param_type: int, value: float) -> float:
        """The PARAM_VALUE ``param_value`` field that carries ``value`` of MAV_PARAM_TYPE ``param_type``."""
        ...

    def param_set_value(self, name: str, spec: ParamSpec | None, msg: mav.MAVLink_message) -> float | None:
        """The value a PARAM_SET asks for; None: refused (and answered) here."""
        ...
