"""Cut the start of a PX4 ULog, and the decisions inside it (how tests/data/px4_sih_ics.* were made).

    python tests/data/cut_ulog.py IN.ulg OUT.ulg --to-s 75 [--decisions IN.jsonl OUT.jsonl]

The 16-byte header and every message are kept, byte for byte, up to the first data message
stamped more than ``--to-s`` seconds after the log's first one: the cut falls on a message
boundary, so the result is a whole ULog of the flight's first ``--to-s`` seconds (the
definitions, the parameters and the logger's first messages all come before any data). Decisions
are kept when strictly inside the window (each needs the state just before it).
"""

from __future__ import annotations

import argparse
import json
import struct
from pathlib import Path

from icsrl_mav.link.ulog import HEADER_SIZE

DATA = ord("D")
"""A data message: ``uint16`` msg_id, then the topic's fields, ``uint64 timestamp`` (us) first."""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--to-s", type=float, required=True)
    p.add_argument("--decisions", type=Path, nargs=2, metavar=("IN", "OUT"))
    args = p.parse_args()
    data = args.source.read_bytes()
    offset, first_us, last_us = HEADER_SIZE, None, 0
    while offset + 3 <= len(data):
        size, kind = struct.unpack_from("<HB", data, offset)
        if offset + 3 + size > len(data):
            break  # a cut last message: stop before it
        if kind == DATA and size >= 10:
            (t_us,) = struct.unpack_from("<Q", data, offset + 5)
            first_us = t_us if first_us is None else first_us
            if t_us - first_us > args.to_s * 1e6:
                break
            last_us = max(last_us, t_us)
        offset += 3 + size
    args.out.write_bytes(data[:offset])
    assert first_us is not None, "no data messages"
    print(f"wrote {args.out}: {offset} bytes, {first_us / 1e6:.1f}-{last_us / 1e6:.1f} s of boot time")
    if args.decisions:
        source, target = args.decisions
        rows = [json.loads(line) for line in source.read_text().splitlines() if line.strip()]
        kept = [r for r in rows if first_us / 1e6 + 1.0 < r["t_s"] < last_us / 1e6 - 1.0]
        keys = ("t_s", "step", "scale", "command", "expert")
        target.write_text("".join(json.dumps({k: r[k] for k in keys}) + "\n" for r in kept))
        print(f"wrote {target}: {len(kept)} decisions")


if __name__ == "__main__":
    main()
