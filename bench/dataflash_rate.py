"""Reading an ArduPilot dataflash ``.bin``: our reader and ``icsrl replay`` against pymavlink's DFReader.

- ``dfreader``: pymavlink's ``DFReader_binary`` (it indexes the file when opened), ``recv_msg``
  until None: every message;
- ``read_dataflash``: our reader (:mod:`icsrl_mav.link.dataflash`), every message decoded;
- ``replay``: ``replay_log`` of the file with no decisions (the replayed types made into MAVLink
  frames, parsed, fed to ``Telemetry``, flight metrics): what ``icsrl replay FILE.bin`` costs.

Each is run ``--repeat`` times; the fastest is reported with the median beside it. A log cut at
its end (SITL stopped mid-write) is read up to the cut by all three.

Usage: ``python bench/dataflash_rate.py FILE.bin [--repeat 3] [--json bench/results/dataflash_rate.json]``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
from pathlib import Path

from _timing import best_of, write_json
from pymavlink import DFReader

from icsrl_mav.errors import LinkError
from icsrl_mav.link.dataflash import read_dataflash
from icsrl_mav.link.replay import replay_log
from icsrl_mav.scenario import get_scenario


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("file", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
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
