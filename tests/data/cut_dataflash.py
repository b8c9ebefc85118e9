"""Cut a small slice of an ArduPilot dataflash log for the replay tests (how tests/data/*.bin were made).

    python tests/data/cut_dataflash.py IN.BIN OUT.bin --from-s 55 --to-s 250

Keeps the FMT of every type kept and, inside the window of boot time, the messages replay reads
(``icsrl_mav.link.dataflash.REPLAYED_TYPES``) at most ``--rate-hz`` per type (EKF core 0 only),
byte for byte as the autopilot wrote them; MODE, EV, MSG and ORGN are always kept.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from icsrl_mav.link.dataflash import FMT_TYPE, REPLAYED_TYPES, DataflashTruncated, read_dataflash

ALWAYS = frozenset({"MODE", "EV", "MSG", "ORGN"})
RATES_HZ = {"XKF1": 10.0, "ATT": 10.0, "POS": 1.0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--from-s", type=float, default=0.0)
    p.add_argument("--to-s", type=float, default=1e9)
    args = p.parse_args()
    data = args.source.read_bytes()
    out = bytearray()
    lengths: dict[str, tuple[int, int]] = {}
    last_us: dict[str, int] = {}
    messages = []
    try:
        messages.extend(read_dataflash(args.source))
    except DataflashTruncated as exc:  # SITL stopped mid-write: slice what came before
        print(f"note: {exc}")
    for m in messages:
        if m.name == "FMT":
            lengths[m.fields["Name"]] = (m.fields["Type"], m.fields["Length"])
    fmt_length = 89
    for name in sorted(REPLAYED_TYPES):
        type_id = lengths[name][0]
        at = next(
            m.offset
            for m in messages
            if m.name == "FMT" and m.fields["Type"] == type_id and data[m.offset + 2] == FMT_TYPE
        )
        out += data[at : at + fmt_length]
    for m in messages:
        if m.name not in REPLAYED_TYPES or m.time_us is None:
            continue
        t_s = m.time_us / 1e6
        if m.name not in ALWAYS:
            if not args.from_s <= t_s <= args.to_s or int(m.fields.get("C", 0)) != 0:
                continue
            if m.time_us - last_us.get(m.name, -(10**12)) < 1e6 / RATES_HZ[m.name] - 500:
                continue
        last_us[m.name] = m.time_us
        out += data[m.offset : m.offset + lengths[m.name][1]]
    args.out.write_bytes(bytes(out))
    print(f"wrote {args.out}: {len(out)} bytes")


if __name__ == "__main__":
    main()
