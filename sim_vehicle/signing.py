"""MAVLink 2 message signing on the vehicle side, as ArduPilot does it (the MAVLink signing spec).

One key and one timestamp for the whole vehicle, shared by its links; each link signs with
its own ``link_id`` (its channel). While a key is set:

- every frame received must carry a valid signature, except the few the spec lets through
  unsigned (:data:`UNSIGNED_ALLOWED`: RADIO_STATUS and RADIO, which radios inject);
- a signature is checked *before* its timestamp is believed (a forged frame cannot move the
  replay window); then the timestamp must be newer than the last one of its stream
  (``link_id``, system, component), and a stream not seen before must be no more than one
  minute behind our own timestamp;
- a frame from the vehicle's own system and component is refused (:data:`REFLECTED`): every
  client receives frames the vehicle signed, so a client without the key can echo one back with
  a valid signature and a fresh timestamp; such a frame never takes a stream slot;
- only a frame that passed every check takes (or refreshes) a stream slot. At most
  :data:`MAX_STREAMS` streams are kept; a new stream beyond that retires the least recently used
  one, never is it refused, so nobody can fill the table to lock a keyed station out. A
  connection's streams are retired when it closes (:meth:`Signing.forget_link`). A retired
  stream's last timestamp is kept (:data:`MAX_RETIRED`, while it is inside the one-minute window
  of new streams) so a recorded frame of a retired stream is still a replay;
- everything sent is signed; the timestamp (10 us units since 2015-01-01 UTC) is the wall
  clock, never below the newest timestamp accepted, and strictly increasing.

SETUP_SIGNING is accepted when signing is off, or, once on, over a frame signed with the
current key (every other frame is dropped before it is read). An all-zero key with initial
timestamp 0 turns signing off. Dropped frames are counted by reason in :attr:`Signing.rejected`.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections import Counter, OrderedDict
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

SIGNING_EPOCH_UNIX_S = 1_420_070_400
"""2015-01-01 00:00:00 UTC, the zero of signing timestamps."""
NEW_STREAM_WINDOW = 6_000_000
"""A new stream's first timestamp may lag ours by at most one minute (10 us units)."""
MAX_STREAMS = 16
"""Streams remembered at once (as the C library's table); a new one retires the least recently used."""
MAX_RETIRED = 256
"""Last timestamps of retired streams kept as replay floors (older than the new-stream window: dropped)."""
UNSIGNED_ALLOWED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})
"""Messages accepted unsigned while signing is on (the spec's exception for radio modems)."""
SIGNATURE_LEN = 13
MAVLINK2_MAGIC = 0xFD

UNSIGNED, BAD_SIGNATURE, REPLAY, OLD_STREAM, REFLECTED = (
    "unsigned",
    "bad signature",
    "replayed",
    "stale new stream",
    "reflected",
)
NO_LINK = -1
"""The connection of a frame checked outside any (tests): its streams are retired only by age."""


def wall_timestamp() -> int:
    """The wall clock as a signing timestamp (10 us units since 2015-01-01 UTC)."""
    return max(0, int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000))


class Signing:
    """The vehicle's signing state: key, timestamp, replay windows, counters."""

    def __init__(
        self,
        key: bytes | None = None,
        clock: Callable[[], int] = wall_timestamp,
        own: tuple[int, int] | None = None,
    ) -> None:
        self.key: bytes | None = None
        self.timestamp = 0
        self.own = own
        """The vehicle's (system, component): frames claiming them are reflections, refused."""
        self.streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        """Last accepted timestamp by stream (``link_id``, system, component), least recently used first."""
        self.stream_links: dict[tuple[int, int, int], int] = {}
        """The connection each stream was last seen on (its streams retire when it closes)."""
        self.retired: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        """Last timestamps of streams no longer kept (replay floors), oldest first."""
        self.rejected: Counter[str] = Counter()
        """Frames dropped, by reason."""
        self.accepted = 0
        self._clock = clock
        if key is not None:
            self.set_key(key, 0)

    @property
    def active(self) -> bool:
        return self.key is not None

    def set_key(self, key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING: a new key (all zero with timestamp 0: signing off)."""
        if len(key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
        if key == bytes(32) and initial_timestamp == 0:
            self.key = None
            self._clear_streams()
            return
        self.key = bytes(key)
        self.timestamp = max(self.timestamp, initial_timestamp, self._clock())
        self._clear_streams()

    def _clear_streams(self) -> None:
        self.streams.clear()
        self.stream_links.clear()
        self.retired.clear()

    def forget_link(self, link: int) -> None:
        """Connection ``link`` closed: retire its streams (their replay floors stay)."""
        for key in [k for k, owner in self.stream_links.items() if owner == link]:
            self._retire(key)

    def _retire(self, key: tuple[int, int, int]) -> None:
        stamp = self.streams.pop(key)
        self.stream_links.pop(key, None)
        self.retired[key] = stamp
        self.retired.move_to_end(key)
        window_start = self.timestamp - NEW_STREAM_WINDOW
        while self.retired and (len(self.retired) > MAX_RETIRED or next(iter(self.retired.values())) < window_start):
            self.retired.popitem(last=False)  # too old to replay anyway (the new-stream window refuses it)

    def accept(self, frame: bytes, msg_id: int, src_system: int, src_component: int, link: int = NO_LINK) -> str | None:
        """None if ``frame`` (one whole received frame, from connection ``link``) may be acted on,
        else why it is dropped."""
        if self.key is None:
            return None
        signed = len(frame) > SIGNATURE_LEN and frame[0] == MAVLINK2_MAGIC and frame[2] & mav.MAVLINK_IFLAG_SIGNED
        reason = self._check(frame, src_system, src_component, link) if signed else UNSIGNED
        if reason is not None and msg_id in UNSIGNED_ALLOWED:
            reason = None
        if reason is None:
            self.accepted += 1
        else:
            self.rejected[reason] += 1
        return reason

    def _check(self, frame: bytes, src_system: int, src_component: int, link: int) -> str | None:
        """Why a signed frame is refused (None: accepted). Nothing is recorded for a refused one."""
        assert self.key is not None
        digest = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if digest != frame[-6:]:
            return BAD_SIGNATURE
        if (src_system, src_component) == self.own:
            return REFLECTED
        link_id = frame[-13]
        low, high = struct.unpack("<IH", frame[-12:-6])
        stamp = low | high << 32
        key = (link_id, src_system, src_component)
        last = self.streams.get(key)
        if last is None:
            last = self.retired.get(key)
        if last is not None:
            if stamp <= last:
                return REPLAY
        elif stamp + NEW_STREAM_WINDOW < self.timestamp:
            return OLD_STREAM
        if key not in self.streams and len(self.streams) >= MAX_STREAMS:
            self._retire(next(iter(self.streams)))  # the least recently used stream makes room
        self.retired.pop(key, None)
        self.streams[key] = stamp
        self.streams.move_to_end(key)
        self.stream_links[key] = link
        self.timestamp = max(self.timestamp, stamp)
        return None

    def prepare(self, encoder: mav.MAVLink, link_id: int) -> None:
        """Make ``encoder`` sign (or not) what it packs next, with a fresh timestamp."""
        sig = encoder.signing
        sig.secret_key = self.key
        sig.sign_outgoing = self.key is not None
        sig.link_id = link_id & 0xFF
        if self.key is not None:
            self.timestamp = max(self.timestamp + 1, self._clock())
            sig.timestamp = self.timestamp

    def packed(self, encoder: mav.MAVLink) -> None:
        """After packing with ``encoder``: its timestamp advanced once per signed frame."""
        if self.key is not None:
            self.timestamp = max(self.timestamp, encoder.signing.timestamp)
