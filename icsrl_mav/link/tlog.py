"""The standard ``.tlog`` telemetry log (pymavlink, MAVProxy, QGroundControl): writer and reader.

Each record is an 8-byte big-endian unsigned timestamp (microseconds since the Unix epoch)
followed by one raw MAVLink frame (v1 ``0xFE`` or v2 ``0xFD``, signed or not). The format has
no header and no record length, so the reader takes each frame's length from its header.

No sockets here: ``sim_vehicle`` writes its log with :class:`TlogWriter` (timestamps
``epoch + vehicle time``, so a lockstep log is reproducible), replay reads with
:func:`read_tlog` (raw records) or :func:`decode_tlog` (pymavlink messages).

The readers stream: they read the file :data:`CHUNK_BYTES` at a time and hold at most one
chunk and one record more (about 2 MiB, whatever the size of the log), so a log of any size
replays in constant memory.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError

STAMP = struct.Struct(">Q")
FLUSH_EVERY_FRAMES = 500
MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
V1_OVERHEAD = 8  # magic, len, seq, sysid, compid, msgid, 2 CRC bytes
V2_OVERHEAD = 12  # magic, len, incompat, compat, seq, sysid, compid, 3 msgid bytes, 2 CRC bytes
V2_SIGNATURE = 13
V2_SIGNED_FLAG = mav.MAVLINK_IFLAG_SIGNED
CHUNK_BYTES = 1 << 20
"""The readers read the file this many bytes at a time."""
MAX_RECORD_BYTES = STAMP.size + V2_OVERHEAD + 255 + V2_SIGNATURE
"""The longest record: a stamp and a signed v2 frame with a 255-byte payload."""


@dataclass(frozen=True)
class TlogRecord:
    """One frame of a log and when it was logged."""

    unix_us: int
    frame: bytes

    @property
    def unix_s(self) -> float:
        return self.unix_us / 1e6


class TlogWriter:
    """Appends records to a new ``.tlog`` (the file is replaced). Usable as a context manager."""

    def __init__(self, path: Path) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = path.open("wb")
        except OSError as exc:
            raise LinkError(f"cannot open tlog {path}: {exc}") from exc
        self.path = path
        self.frames = 0

    def write(self, unix_us: int, frame: bytes) -> None:
        """Log ``frame`` at ``unix_us`` (negative times are logged as 0)."""
        self._file.write(STAMP.pack(max(0, unix_us)) + frame)
        self.frames += 1
        if self.frames % FLUSH_EVERY_FRAMES == 0:
            self._file.flush()  # a vehicle killed hard still leaves a readable log

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def frame_length(data: bytes, offset: int) -> int | None:
    """Length of the MAVLink frame starting at ``data[offset]``; None if its header is cut short.

    Raises :class:`LinkError` if no frame starts there.
    """
    magic = data[offset]
    if magic == MAGIC_V1:
        return V1_OVERHEAD + data[offset + 1] if offset + 1 < len(data) else None
    if magic == MAGIC_V2:
        if offset + 2 >= len(data):
            return None
        signed = data[offset + 2] & V2_SIGNED_FLAG
        return V2_OVERHEAD + data[offset + 1] + (V2_SIGNATURE if signed else 0)
    raise LinkError(f"byte {offset}: 0x{magic:02x} starts no MAVLink frame")


def read_tlog(path: Path | str) -> Iterator[TlogRecord]:
    """Every record of the log, in file order (streamed: module docstring).

    A record cut short at the end of the file (a writer killed mid-write) ends the log; a
    record that starts no MAVLink frame raises :class:`LinkError` naming the file and offset.
    """
    try:
        for _, record in read_tlog_records(path):
            yield record
    except TlogTruncated:
        return


def decode_tlog(path: Path | str) -> Iterator[tuple[float, mav.MAVLink_message]]:
    """``(unix_s, message)`` for every frame that decodes (bad CRCs and unknown ids are skipped)."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    for record in read_tlog(path):
        for msg in parser.parse_buffer(record.frame) or []:
            if msg.get_type() != "BAD_DATA":
                yield record.unix_s, msg


class TlogTruncated(LinkError):
    """The log ends inside a record: ``offset`` is the byte where the cut record starts."""

    def __init__(self, path: Path, offset: int, size: int) -> None:
        super().__init__(f"tlog {path} is truncated: the record at byte {offset} is cut short (file has {size} bytes)")
        self.path, self.offset, self.size = path, offset, size


def read_tlog_records(path: Path | str) -> Iterator[tuple[int, TlogRecord]]:
    """``(byte offset, record)`` for every complete record, then :class:`TlogTruncated` if the
    file ends inside one (after every readable record has been yielded); :class:`LinkError` with
    the offset for a record that starts no MAVLink frame.

    Streamed: at most :data:`CHUNK_BYTES` + :data:`MAX_RECORD_BYTES` of the file in memory."""
    path = Path(path)
    try:
        f = path.open("rb")
    except OSError as exc:
        raise LinkError(f"cannot read tlog {path}: {exc}") from exc
    with f:
        buf, base, pos, eof = b"", 0, 0, False  # buf[pos] is byte base + pos of the file
        while True:
            if not eof and len(buf) - pos < MAX_RECORD_BYTES:
                try:
                    chunk = f.read(CHUNK_BYTES)
                except OSError as exc:
                    raise LinkError(f"cannot read tlog {path}: {exc}") from exc
                eof = not chunk
                buf, base, pos = buf[pos:] + chunk, base + pos, 0
                continue
            n = len(buf)
            if pos >= n:
                return
            while pos < n and (eof or n - pos >= MAX_RECORD_BYTES):
                start = pos + STAMP.size
                if start >= n:
                    raise TlogTruncated(path, base + pos, base + n)
                (unix_us,) = STAMP.unpack_from(buf, pos)
                magic = buf[start]
                if magic == MAGIC_V2:
                    if start + 2 >= n:
                        raise TlogTruncated(path, base + pos, base + n)
                    signed = buf[start + 2] & V2_SIGNED_FLAG
                    length = V2_OVERHEAD + buf[start + 1] + (V2_SIGNATURE if signed else 0)
                elif magic == MAGIC_V1:
                    if start + 1 >= n:
                        raise TlogTruncated(path, base + pos, base + n)
                    length = V1_OVERHEAD + buf[start + 1]
                else:
                    raise LinkError(
                        f"tlog {path}: byte {base + start}: 0x{magic:02x} starts no MAVLink frame "
                        f"(record at byte {base + pos})"
                    )
                if start + length > n:
                    raise TlogTruncated(path, base + pos, base + n)
                yield base + pos, TlogRecord(unix_us, buf[start : start + length])
                pos = start + length
