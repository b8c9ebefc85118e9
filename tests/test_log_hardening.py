"""The log readers under hostile or careless input (issue 24): the format from the content, not the
name; empty and foreign files refused (exit 2); readers that stream (memory independent of the log's
size); a large valid ``.bin`` read to its end; a clock that restarts stops the replay at its byte.

Rates and RSS of a 200 MB log: ``python bench/dataflash_rate.py --grow-mb 200``."""

from __future__ import annotations

import struct
import subprocess
import sys
import tracemalloc
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import InputError, LinkError
from icsrl_mav.link import dataflash, tlog
from icsrl_mav.link.dataflash import FMT_LENGTH, FMT_STRUCT, FMT_TYPE, HEAD, read_dataflash
from icsrl_mav.link.decisions import DECISION_RECORD_TYPE, DECISION_RECORD_VER
from icsrl_mav.link.replay import (
    LOG_FORMATS,
    ClockRestart,
    check_has_frames,
    detect_format,
    log_records,
    replay_log,
)
from icsrl_mav.link.tlog import STAMP, TlogWriter, read_tlog, read_tlog_records
from icsrl_mav.scenario import get_scenario

DATA = Path(__file__).parent / "data"
BIN = DATA / "arducopter_pso.bin"
TLOG = DATA / "mavproxy_straight.tlog"
ICSRL = [sys.executable, "-m", "icsrl_mav"]


def icsrl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ICSRL, *args], capture_output=True, text=True, timeout=300)


def grow_dataflash(dst: Path, target_bytes: int, src: Path = BIN) -> int:
    """A valid dataflash log of about ``target_bytes``: ``src``, then its timed messages again and
    again, each copy's ``TimeUS`` moved on by the log's span (one boot, its clock always going
    forward); its size. ``bench/dataflash_rate.py --large-mb`` grows its logs with it too."""
    data = src.read_bytes()
    lengths, stamped = {FMT_TYPE: FMT_LENGTH}, set()
    timed: list[tuple[int, int, int]] = []  # offset, length, TimeUS
    off = 0
    while off + 3 <= len(data) and data[off : off + 2] == HEAD and off + lengths[data[off + 2]] <= len(data):
        type_id, n = data[off + 2], lengths[data[off + 2]]
        if type_id == FMT_TYPE:
            new_type, new_length, _, fmt, columns = FMT_STRUCT.unpack_from(data, off + 3)
            lengths[new_type] = new_length
            if fmt[:1] == b"Q" and columns.split(b",")[0] == b"TimeUS":
                stamped.add(new_type)
        elif type_id in stamped:
            timed.append((off, n, struct.unpack_from("<Q", data, off + 3)[0]))
        off += n
    span = timed[-1][2] - timed[0][2] + 1_000_000
    with dst.open("wb") as f:
        f.write(data[:off])
        written, k = off, 1
        while written < target_bytes:
            out = bytearray()
            for o, n, us in timed:
                out += data[o : o + 3] + struct.pack("<Q", us + k * span) + data[o + 11 : o + n]
            f.write(out)
            written, k = written + len(out), k + 1
    return written


def repeat_tlog(dst: Path, target_bytes: int) -> int:
    """A tlog of about ``target_bytes`` (TLOG's records again and again; the reader does not look at times)."""
    data = TLOG.read_bytes()
    copies = max(1, target_bytes // len(data))
    dst.write_bytes(data * copies)
    return len(data) * copies


# --- the format from the content ----------------------------------------------------------------


def test_the_format_comes_from_the_content_not_the_name(tmp_path: Path) -> None:
    (tmp_path / "flight.bin").write_bytes(TLOG.read_bytes())
    (tmp_path / "flight.tlog").write_bytes(BIN.read_bytes())
    assert detect_format(tmp_path / "flight.bin") == "tlog"
    assert detect_format(tmp_path / "flight.tlog") == "dataflash"
    assert [r for _, r in log_records(tmp_path / "flight.bin")] == list(read_tlog(TLOG))
    assert replay_log(tmp_path / "flight.tlog", None, get_scenario("static")).frames == 4263
    assert {"dataflash", "tlog"} <= set(LOG_FORMATS)  # and the place a third format (ULog) goes


@pytest.mark.parametrize(
    "content",
    [b"\x00" * 4, b"hello, this is text and no log at all\n", bytes(range(256)), b"\xa3\x95\x81" + bytes(100)],
)
def test_a_file_in_neither_format_is_refused_with_its_first_bytes(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "random.bin"
    path.write_bytes(content)
    assert detect_format(path) is None
    with pytest.raises(InputError, match="not a tlog or dataflash log: it starts " + f"{content[0]:02x}"):
        check_has_frames(path)
    with pytest.raises(InputError, match="not a tlog or dataflash log"):
        log_records(path)


def test_random_bytes_are_not_taken_for_a_tlog() -> None:
    import random

    rng = random.Random(24)
    heads = (rng.randbytes(1024) for _ in range(5000))
    assert sum(detect_format_of(head) == "tlog" for head in heads) <= 1  # three records by chance: < 1e-6


def detect_format_of(head: bytes) -> str | None:
    return next((name for name, (test, _) in LOG_FORMATS.items() if test(head)), None)


@pytest.mark.parametrize("name", ["empty.tlog", "empty.bin"])
def test_an_empty_log_exits_2_with_no_frames(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    path.write_bytes(b"")
    with pytest.raises(InputError, match="no MAVLink frames \\(the file is empty\\)"):
        check_has_frames(path)
    done = icsrl("replay", str(path))
    assert done.returncode == 2 and "no MAVLink frames" in done.stderr, done.stdout + done.stderr


def test_a_random_bin_exits_2_naming_its_first_bytes(tmp_path: Path) -> None:
    path = tmp_path / "random.bin"
    path.write_bytes(bytes([0x12, 0x34, 0x56]) + bytes(5000))
    done = icsrl("replay", str(path))
    assert done.returncode == 2, done.stdout + done.stderr
    assert "not a tlog or dataflash log: it starts 12 34 56 00" in done.stderr


# --- streaming ----------------------------------------------------------------------------------


def _peak_bytes(read: object) -> int:
    tracemalloc.start()
    try:
        read()  # type: ignore[operator]
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_tlog_reader_streams_in_memory_independent_of_the_log(tmp_path: Path) -> None:
    path = tmp_path / "big.tlog"
    size = repeat_tlog(path, 12_000_000)
    count = [0]

    def read() -> None:
        for _ in read_tlog_records(path):
            count[0] += 1

    peak = _peak_bytes(read)
    assert count[0] == 4503 * (size // TLOG.stat().st_size)
    bound = 3 * tlog.CHUNK_BYTES + 1_000_000  # the chunk, the carried tail, the record; reading it whole: size
    assert peak < bound < size // 2, f"peak {peak} bytes for a {size}-byte log"


def test_the_dataflash_reader_streams_and_reads_a_large_valid_log_to_its_end(tmp_path: Path) -> None:
    path = tmp_path / "big.bin"
    size = grow_dataflash(path, 10_000_000)
    last = [None, 0]

    def read() -> None:
        for m in read_dataflash(path, frozenset({"XKF1"})):
            last[0], last[1] = m, last[1] + 1

    peak = _peak_bytes(read)
    bound = 3 * dataflash.CHUNK_BYTES + 1_000_000  # the chunk, the carried tail, the record; reading it whole: size
    assert peak < bound < size // 2, f"peak {peak} bytes for a {size}-byte log"
    assert last[1] > 40_000 and last[0].offset > size - 1000  # every copy, up to the end
    result = replay_log(path, None, get_scenario("static"))
    assert result.error is None and result.frames > 200_000


@pytest.mark.parametrize("chunk", [257, 1000, 4099])
def test_chunk_boundaries_change_nothing(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, chunk: int) -> None:
    cut_tlog, cut_bin = tmp_path / "cut.tlog", tmp_path / "cut.bin"
    cut_tlog.write_bytes(TLOG.read_bytes()[:-7])
    cut_bin.write_bytes(BIN.read_bytes()[:-7])
    expected = {}
    for path in (TLOG, BIN, cut_tlog, cut_bin):
        expected[path] = _everything(path)
    monkeypatch.setattr(tlog, "CHUNK_BYTES", chunk)
    monkeypatch.setattr(dataflash, "CHUNK_BYTES", chunk)
    for path, before in expected.items():
        assert _everything(path) == before, path


def _everything(path: Path) -> list[object]:
    out: list[object] = []
    try:
        if detect_format(path) == "tlog":
            out += [(o, r.unix_us, r.frame) for o, r in read_tlog_records(path)]
        else:
            out += [(m.offset, m.name, m.fields) for m in read_dataflash(path)]
    except LinkError as exc:
        out.append(str(exc))
    return out


def test_an_fmt_that_redeclares_fmt_is_a_link_error_naming_its_offset(tmp_path: Path) -> None:
    fmt = HEAD + bytes([FMT_TYPE]) + FMT_STRUCT.pack(FMT_TYPE, 40, b"FMT\0", b"B" * 16, b"a" * 64)
    path = tmp_path / "a.bin"
    path.write_bytes(fmt + HEAD + bytes([FMT_TYPE]) + bytes(37))
    with pytest.raises(LinkError, match="byte 0: unusable FMT: it redeclares FMT"):
        list(read_dataflash(path))


# --- a clock that restarts ----------------------------------------------------------------------


def test_a_tlog_whose_clock_restarts_stops_at_the_byte_where_time_went_back(tmp_path: Path) -> None:
    single = replay_log(TLOG, None, get_scenario("static"))
    assert single.error is None
    joined = tmp_path / "joined.tlog"
    joined.write_bytes(TLOG.read_bytes() * 2)
    result = replay_log(joined, None, get_scenario("static"))
    assert isinstance(result.error, ClockRestart)
    first = TLOG.stat().st_size
    assert first <= result.error.offset < first + 2_000
    assert f"vehicle time went back at byte {result.error.offset}" in str(result.error)
    assert result.summary()["clock_restart_at_byte"] == result.error.offset
    assert result.frames < single.frames + 50 and result.flight.summary() == single.flight.summary()
    done = icsrl("replay", str(joined))
    assert done.returncode == 2 and f"went back at byte {result.error.offset}" in done.stderr


def test_a_bin_whose_clock_restarts_stops_at_the_byte_where_time_went_back(tmp_path: Path) -> None:
    joined = tmp_path / "joined.bin"
    joined.write_bytes(BIN.read_bytes() * 3)
    result = replay_log(joined, None, get_scenario("static"))
    assert isinstance(result.error, ClockRestart) and BIN.stat().st_size <= result.error.offset < 2 * BIN.stat().st_size


def _decision(t_s: float) -> mav.MAVLink_message:
    value = list(struct.unpack("<32b", struct.pack("<dddd", t_s, 0.0, 0.0, -1.0)))
    return mav.MAVLink_memory_vect_message(0, DECISION_RECORD_VER, DECISION_RECORD_TYPE, value)


def test_a_decision_record_earlier_than_the_last_stops_the_replay_at_its_byte(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    encoder = mav.MAVLink(None, srcSystem=255, srcComponent=0)
    frames = [bytes(_decision(t).pack(encoder)) for t in (10.0, 11.0, 3.0)]
    with TlogWriter(path) as writer:
        for i, frame in enumerate(frames):
            writer.write(1_000_000 * i, frame)
    result = replay_log(path, None, get_scenario("static"))
    third = 2 * STAMP.size + len(frames[0]) + len(frames[1])
    assert isinstance(result.error, ClockRestart) and result.error.offset == third
    assert "a decision record at t=3.000 s after t=11.000 s" in str(result.error)


@pytest.mark.parametrize(
    ("times", "line"), [([1.0, 2.0, 1.5], 3), ([1.0, 1.0], 2), ([float("nan")], 1), ([1.0, float("inf")], 2)]
)
def test_decisions_given_apart_must_go_forward_in_time(tmp_path: Path, times: list[float], line: int) -> None:
    import json

    from icsrl_mav.errors import ConfigError
    from icsrl_mav.link.decisions import load_decisions

    path = tmp_path / "decisions.jsonl"
    path.write_text("".join(json.dumps({"t_s": t, "command": [0.0, 0.0]}) + "\n" for t in times))
    with pytest.raises(ConfigError, match=f"line {line}: t_s=.* is not a finite time"):
        load_decisions(path)


def test_the_flight_track_of_a_very_long_log_stays_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    from icsrl_mav.link import replay
    from icsrl_mav.pipeline import OwnState

    monkeypatch.setattr(replay, "MAX_TRACK_POINTS", 100)
    flight = replay.FlightMetrics()
    for i in range(2_000):
        flight.add(OwnState(0.5 * i, float(i), 0.0, 2.0, 0.0, 0.0), 0.0)
    assert 50 <= len(flight.track) <= 100 and flight.track[0][0] == 0.0 and flight.track[-1][0] > 900.0
    assert flight.distance_m == pytest.approx(1_999.0)
