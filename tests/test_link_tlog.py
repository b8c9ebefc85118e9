"""The .tlog format: what the writer writes the reader reads back, frame for frame, and pymavlink agrees."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import LinkError
from icsrl_mav.link.mavlink import open_tlog
from icsrl_mav.link.tlog import STAMP, TlogRecord, TlogWriter, decode_tlog, read_tlog

T0_US = 1_750_000_000_000_000


def frames() -> list[bytes]:
    """MAVLink 2, MAVLink 1 and signed MAVLink 2 frames of a few types and lengths."""
    plain = mav.MAVLink(None, 1, 1)
    signed = mav.MAVLink(None, 1, 1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.timestamp = 1
    return [
        mav.MAVLink_heartbeat_message(2, 3, 0, 4, 3, 3).pack(plain),
        mav.MAVLink_statustext_message(mav.MAV_SEVERITY_INFO, b"Arming motors", 0, 0).pack(plain),
        mav.MAVLink_system_time_message(T0_US, 1500).pack(plain, force_mavlink1=True),
        mav.MAVLink_local_position_ned_message(1500, 1.0, 2.0, -3.0, 0.5, 0.0, 0.0).pack(signed),
        mav.MAVLink_param_value_message(b"SIM_SEED", 7.0, mav.MAV_PARAM_TYPE_REAL32, 11, 10).pack(plain),
    ]


def write(path: Path, data: list[bytes]) -> list[TlogRecord]:
    records = [TlogRecord(T0_US + 250_000 * k, frame) for k, frame in enumerate(data)]
    with TlogWriter(path) as log:
        for r in records:
            log.write(r.unix_us, r.frame)
    return records


def test_every_record_written_is_read_back_unchanged(tmp_path: Path) -> None:
    data = frames()
    assert {f[0] for f in data} == {0xFD, 0xFE} and any(f[2] & mav.MAVLINK_IFLAG_SIGNED for f in data)
    records = write(tmp_path / "a.tlog", data)
    assert list(read_tlog(tmp_path / "a.tlog")) == records


def test_decoded_messages_and_times_match_pymavlinks_reader(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    write(path, frames())
    ours = [(t, m.get_type()) for t, m in decode_tlog(path)]
    assert [name for _, name in ours] == [
        "HEARTBEAT",
        "STATUSTEXT",
        "SYSTEM_TIME",
        "LOCAL_POSITION_NED",
        "PARAM_VALUE",
    ]
    assert [t for t, _ in ours] == [(T0_US + 250_000 * k) / 1e6 for k in range(5)]
    conn = open_tlog(path)
    try:
        theirs = []
        while (msg := conn.recv_msg()) is not None:
            theirs.append(msg.get_type())
    finally:
        conn.close()
    assert theirs == [name for _, name in ours]


def test_a_record_cut_short_by_a_killed_writer_ends_the_log(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    records = write(path, frames())
    whole = path.read_bytes()
    for cut in (1, STAMP.size, STAMP.size + 2, len(records[-1].frame) + STAMP.size - 1):
        path.write_bytes(whole[:-cut])
        assert list(read_tlog(path)) == records[:-1], f"cutting {cut} bytes"


def test_bytes_that_start_no_frame_are_an_error_naming_the_offset(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    records = write(path, frames()[:2])
    second = STAMP.size + len(records[0].frame)
    data = bytearray(path.read_bytes())
    data[second + STAMP.size] = 0x55
    path.write_bytes(bytes(data))
    with pytest.raises(LinkError, match=f"0x55 starts no MAVLink frame \\(record at byte {second}\\)"):
        list(read_tlog(path))


def test_an_unwritable_path_is_a_link_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(LinkError, match="cannot open tlog"):
        TlogWriter(blocker / "a.tlog")
