"""Cut a window of vehicle time out of a tlog, and the decisions inside it (how tests/data/mavproxy_* were made).

    python tests/data/cut_tlog.py IN.tlog OUT.tlog --from-s 160 --to-s 230 [--decisions IN.jsonl OUT.jsonl]

A record is kept, byte for byte with its stamp, when the vehicle time of the log at that point
(the latest ``time_boot_ms`` seen) lies in the window; decisions are kept when strictly inside it
(each needs the state just before it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.tlog import STAMP, read_tlog


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--from-s", type=float, required=True)
    p.add_argument("--to-s", type=float, required=True)
    p.add_argument("--decisions", type=Path, nargs=2, metavar=("IN", "OUT"))
    args = p.parse_args()
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    t_s, out = 0.0, bytearray()
    for record in read_tlog(args.source):
        for msg in parser.parse_buffer(record.frame) or []:
            t_ms = getattr(msg, "time_boot_ms", None)
            if t_ms is not None and msg.get_srcSystem() != 255:
                t_s = max(t_s, t_ms / 1000.0)
        if args.from_s <= t_s <= args.to_s:
            out += STAMP.pack(record.unix_us) + record.frame
    args.out.write_bytes(bytes(out))
    print(f"wrote {args.out}: {len(out)} bytes")
    if args.decisions:
        source, target = args.decisions
        rows = [json.loads(line) for line in source.read_text().splitlines() if line.strip()]
        kept = [r for r in rows if args.from_s + 1.0 < r["t_s"] < args.to_s - 1.0]
        keys = ("t_s", "step", "scale", "command", "expert")
        target.write_text("".join(json.dumps({k: r[k] for k in keys}) + "\n" for r in kept))
        print(f"wrote {target}: {len(kept)} decisions")


if __name__ == "__main__":
    main()
