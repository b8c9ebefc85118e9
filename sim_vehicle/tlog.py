"""Telemetry log writer in the standard .tlog format read by pymavlink, MAVProxy and QGroundControl.

Each record is an 8-byte big-endian unsigned timestamp (microseconds since the Unix epoch)
followed by one raw MAVLink frame. Timestamps are ``epoch_unix_s + vehicle time``, so a
lockstep run logs the vehicle's own clock and is reproducible.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from icsrl_mav.errors import LinkError

_STAMP = struct.Struct(">Q")
FLUSH_EVERY_FRAMES = 500


class TlogWriter:
    def __init__(self, path: Path) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = path.open("wb")
        except OSError as exc:
            raise LinkError(f"cannot open tlog {path}: {exc}") from exc
        self.path = path
        self.frames = 0

    def write(self, unix_us: int, frame: bytes) -> None:
        self._file.write(_STAMP.pack(max(0, unix_us)) + frame)
        self.frames += 1
        if self.frames % FLUSH_EVERY_FRAMES == 0:
            self._file.flush()  # a vehicle killed hard still leaves a readable log

    def close(self) -> None:
        self._file.close()
