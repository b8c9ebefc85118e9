"""The protocol services a ground station uses besides flying: parameters, the (empty) mission,
MAVFTP (refused) and TIMESYNC.

Each service answers through the vehicle's :class:`~sim_vehicle.channel.Router` (a reply to the
link that asked, a changed parameter to every link) and offers its handlers by message name
(:meth:`handlers`), which :class:`~sim_vehicle.vehicle.Vehicle` merges into its dispatch table.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.channel import Router
from sim_vehicle.params import ParamStore
from sim_vehicle.personality import Autopilot

Handler = Callable[[mav.MAVLink_message], None]

# MAVFTP opcodes and error codes used to refuse file access.
FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS, FTP_ACK, FTP_NAK, FTP_ERR_FILE_NOT_FOUND = 1, 2, 128, 129, 10


class ParamOwner(Protocol):
    """What a parameter change means to the vehicle."""

    def param_changing(self, name: str, value: float) -> bool:
        """Whether ``name`` may take ``value`` now (False: refused, the owner said why)."""
        ...

    def param_changed(self, name: str) -> None:
        """``name`` took its new value (limits read from parameters are stale)."""
        ...


class ParamService:
    """PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET over a :class:`ParamStore`, each value
    on the wire as the personality encodes it."""

    def __init__(self, store: ParamStore, autopilot: Autopilot, router: Router, owner: ParamOwner) -> None:
        self.store = store
        self.autopilot = autopilot
        self.router = router
        self.owner = owner

    def handlers(self) -> dict[str, Handler]:
        return {
            "PARAM_REQUEST_LIST": self.on_request_list,
            "PARAM_REQUEST_READ": self.on_request_read,
            "PARAM_SET": self.on_set,
        }

    def value_message(self, name: str) -> mav.MAVLink_message:
        """PARAM_VALUE of parameter ``name`` (index -1 if it is not in the set)."""
        store = self.store
        index, spec = store.index(name), store.spec(name)
        param_type = mav.MAV_PARAM_TYPE_REAL32 if spec is None else spec.param_type
        field = self.autopilot.param_field(param_type, store[name])
        return mav.MAVLink_param_value_message(
            name.encode(), field, param_type, len(store), -1 if index is None else index
        )

    def on_request_list(self, msg: mav.MAVLink_message) -> None:
        for spec in self.store.specs:
            self.router.reply(self.value_message(spec.name))

    def on_request_read(self, msg: mav.MAVLink_message) -> None:
        name = self.store.name_at(msg.param_index) if msg.param_index >= 0 else param_name(msg.param_id)
        if name is not None and self.store.index(name) is not None:
            self.router.reply(self.value_message(name))

    def on_set(self, msg: mav.MAVLink_message) -> None:
        store, name = self.store, param_name(msg.param_id)
        wanted = self.autopilot.param_set_value(name, store.spec(name), msg)
        if wanted is None:
            return  # refused by the personality (PX4: a PARAM_SET of the wrong type)
        value = store.clipped(name, wanted)
        if value is None:
            if store.index(name) is not None:
                self.router.reply(self.value_message(name))  # non-finite value: echo the unchanged one
            return
        if value != store[name] and not self.owner.param_changing(name, value):
            self.router.reply(self.value_message(name))
            return
        changed = value != store[name]
        store.values[name] = value
        self.owner.param_changed(name)
        # As ArduPilot: a changed value is announced on every link (their parameter lists stay
        # true), an unchanged one only answers the asking link.
        (self.router.send if changed else self.router.reply)(self.value_message(name))


def param_name(raw: str | bytes) -> str:
    """A PARAM_* ``param_id`` as text (NUL-terminated or padded to 16 characters)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()


class MissionService:
    """The mission protocol of a vehicle that flies no missions: the mission is always empty, an
    upload of one or more items is refused (MAV_MISSION_NO_SPACE)."""

    def __init__(self, router: Router) -> None:
        self.router = router

    def handlers(self) -> dict[str, Handler]:
        return {
            "MISSION_REQUEST_LIST": self.on_request_list,
            "MISSION_COUNT": self.on_count,
            "MISSION_CLEAR_ALL": self.on_clear_all,
            "MISSION_REQUEST_INT": self.on_request_item,
            "MISSION_REQUEST": self.on_request_item,
        }

    def on_request_list(self, msg: mav.MAVLink_message) -> None:
        self.router.reply(
            mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )

    def _ack(self, msg: mav.MAVLink_message, result: int) -> None:
        self.router.reply(
            mav.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0)
            )
        )

    def on_count(self, msg: mav.MAVLink_message) -> None:
        self._ack(msg, mav.MAV_MISSION_ACCEPTED if msg.count == 0 else mav.MAV_MISSION_NO_SPACE)

    def on_clear_all(self, msg: mav.MAVLink_message) -> None:
        self._ack(msg, mav.MAV_MISSION_ACCEPTED)

    def on_request_item(self, msg: mav.MAVLink_message) -> None:
        self._ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE)


class LinkServices:
    """MAVFTP, refused (no file system), and TIMESYNC, answered in vehicle time."""

    def __init__(self, router: Router, clock_s: Callable[[], float]) -> None:
        self.router = router
        self.clock_s = clock_s
        """Vehicle time now (s)."""

    def handlers(self) -> dict[str, Handler]:
        return {"FILE_TRANSFER_PROTOCOL": self.on_ftp, "TIMESYNC": self.on_timesync}

    def on_ftp(self, msg: mav.MAVLink_message) -> None:
        """NAK every MAVFTP request at once, so clients (MAVProxy's parameter download) fall back to
        the plain protocols instead of waiting for a timeout."""
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq = (req[0] | req[1] << 8) + 1
        opcode = req[3]
        reply = bytearray(251)
        reply[0], reply[1], reply[2] = seq & 0xFF, (seq >> 8) & 0xFF, req[2]
        reply[5] = opcode
        if opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS):
            reply[3], reply[4] = FTP_ACK, 0
        else:
            reply[3], reply[4], reply[12] = FTP_NAK, 1, FTP_ERR_FILE_NOT_FOUND
        self.router.reply(
            mav.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply))
        )

    def on_timesync(self, msg: mav.MAVLink_message) -> None:
        if msg.tc1 == 0:
            self.router.reply(mav.MAVLink_timesync_message(int(self.clock_s() * 1e9), msg.ts1))
