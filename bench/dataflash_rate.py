"""Reading an ArduPilot dataflash ``.bin``: our reader and ``icsrl replay`` against pymavlink's DFReader.

- ``dfreader``: pymavlink's ``DFReader_binary`` (it indexes the file when opened), ``recv_msg``
  until None: every message;
- ``read_dataflash``: our reader (:mod:`icsrl_mav.link.dataflash`), every message decoded;
- ``replay``: ``replay_log`` of the file with no decisions (the replayed types made into MAVLink
  frames, parsed, fed to ``Telemetry``, flight metrics): what ``icsrl replay FILE.bin`` costs.

Each is run ``--repeat`` times; the fastest is reported with the median beside it. A log cut at
its end (SITL stopped mid-write) is read up to the cut by all three.

Usage: ``python bench/dataflash_rate.py FILE.bin [--repeat 3] [--json bench/results/dataflash_rate.json]``.

Large logs (issue 24): ``python bench/dataflash_rate.py --large-mb 200 [--json bench/results/large_log_rate.json]``
makes, in a temporary folder, a valid ``.bin`` of that size (``tests/data/arducopter_pso.bin``, then
its timed messages again and again with ``TimeUS`` moved on by the log's span: one boot, its clock
always going forward) and a ``.tlog`` of that size (``tests/data/mavproxy_straight.tlog`` repeated),
and times, each in a fresh process so its peak RSS (``ru_maxrss``) is its own: ``read_dataflash``
of every message, ``replay_log`` of the ``.bin``, ``read_tlog_records`` of the ``.tlog``. The
readers stream, so the RSS stays that of the interpreter and its imports at any size (before: the
file was read whole, 249 MB of RSS for 200 MB).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _timing import best_of, write_json
from pymavlink import DFReader

from icsrl_mav.errors import LinkError
from icsrl_mav.link.dataflash import read_dataflash
from icsrl_mav.link.replay import replay_log
from icsrl_mav.scenario import get_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_log_hardening import grow_dataflash  # tests/test_log_hardening.py: the test's large logs, grown the same way


def dfreader(path: Path) -> int:
    with contextlib.redirect_stdout(io.StringIO()):  # DFReader prints while it indexes
        log = DFReader.DFReader_binary(str(path), zero_time_base=True)
    n = 0
    while log.recv_msg() is not None:
        n += 1
    return n


def ours(path: Path) -> int:
    n = 0
    try:
        for _ in read_dataflash(path):
            n += 1
    except LinkError:
        pass  # the cut last message
    return n


DATA = Path(__file__).resolve().parent.parent / "tests" / "data"


def repeat_tlog(src: Path, dst: Path, target_bytes: int) -> int:
    data = src.read_bytes()
    with dst.open("wb") as f:
        for _ in range(max(1, target_bytes // len(data))):
            f.write(data)
    return dst.stat().st_size


def measure(kind: str, path: str) -> dict[str, float]:
    """One large-log case, in this process: count, seconds, peak RSS (MB)."""
    import resource

    from icsrl_mav.link.tlog import read_tlog_records

    t0 = time.perf_counter()
    if kind == "read_dataflash":
        count, error = ours(Path(path)), None
    elif kind == "replay":
        result = replay_log(path, None, get_scenario("static"))
        count, error = result.frames, None if result.error is None else str(result.error)
    else:
        count, error = sum(1 for _ in read_tlog_records(path)), None
    seconds = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"count": count, "s": seconds, "peak_rss_mb": rss, "error": error}


def large(mb: float) -> dict[str, dict[str, float]]:
    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        big_bin, big_tlog = Path(tmp) / "large.bin", Path(tmp) / "large.tlog"
        sizes = {
            "bin": grow_dataflash(big_bin, int(mb * 1e6), DATA / "arducopter_pso.bin"),
            "tlog": repeat_tlog(DATA / "mavproxy_straight.tlog", big_tlog, int(mb * 1e6)),
        }
        cases = (
            ("read_dataflash", big_bin, "bin"),
            ("replay", big_bin, "bin"),
            ("read_tlog_records", big_tlog, "tlog"),
        )
        for kind, path, which in cases:
            code = (
                f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import dataflash_rate as d; "
                f"print(json.dumps(d.measure({kind!r}, {str(path)!r})))"
            )
            out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            row["bytes"] = sizes[which]
            row["mb_per_s"] = sizes[which] / 1e6 / row["s"]
            row["per_s"] = row["count"] / row["s"]
            rows[f"{kind} ({which}, {sizes[which] / 1e6:.0f} MB)"] = row
            unit = "frames" if kind == "replay" else "records"
            print(
                f"{kind:18s} {sizes[which] / 1e6:6.0f} MB {row['count']:9d} {unit:8s} {row['s']:8.1f} s "
                f"{row['mb_per_s']:6.2f} MB/s {row['per_s']:9.0f}/s  peak RSS {row['peak_rss_mb']:6.0f} MB"
                + (f"  ({row['error']})" if row["error"] else "")
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("file", type=Path, nargs="?")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--large-mb", type=float, default=None, metavar="MB", help="the large-log cases (docstring)")
    args = ap.parse_args()
    if args.large_mb is not None:
        rows = large(args.large_mb)
        write_json(args.json, {"large_mb": args.large_mb, "cases": rows})
        return
    if args.file is None:
        ap.error("give FILE.bin, or --large-mb MB")
    config = get_scenario("static")
    rows = {}
    runs = (
        ("dfreader", lambda: dfreader(args.file)),
        ("read_dataflash", lambda: ours(args.file)),
        ("replay", lambda: replay_log(args.file, None, config).frames),
    )
    for name, fn in runs:
        count, best, median = best_of(fn, args.repeat)
        rows[name] = {"count": count, "best_s": round(best, 4), "median_s": round(median, 4)}
        unit = "frames" if name == "replay" else "messages"
        print(f"{name:15s} {count:8d} {unit:8s} {best:7.3f} s  ({count / best:9.0f}/s, median {median:.3f} s)")
    size = args.file.stat().st_size
    speedup = rows["dfreader"]["best_s"] / rows["read_dataflash"]["best_s"]
    print(f"read_dataflash is {speedup:.2f}x DFReader on {size} bytes")
    write_json(args.json, {"file": str(args.file), "bytes": size, **rows, "ours_over_dfreader": round(speedup, 3)})


if __name__ == "__main__":
    main()
