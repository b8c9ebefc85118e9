"""``icsrl replay --publish udpout:HOST:PORT --speed X``: a pymavlink ground station on loopback
receives every frame of the log, in order, paced at X times the log's own time."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from icsrl_mav.link.mavlink import connect, local_port
from icsrl_mav.link.replay import log_records

DATA = Path(__file__).parent / "data"
ICSRL = [sys.executable, "-m", "icsrl_mav"]
SPEED = 40.0
WALL_CAP_S = 120.0


def test_published_frames_arrive_all_in_order_and_paced_by_the_log(tmp_path: Path) -> None:
    log = DATA / "arducopter_pso.bin"
    records = [record for _, record in log_records(log)]
    log_s = (records[-1].unix_us - records[0].unix_us) / 1e6
    gcs = connect("udpin:127.0.0.1:0", wait_heartbeat_s=None)
    port = local_port(gcs)
    out = (tmp_path / "out.txt").open("w")
    proc = subprocess.Popen(
        [*ICSRL, "replay", str(log), "--publish", f"udpout:127.0.0.1:{port}", "--speed", f"{SPEED:g}"],
        stdout=out,
        stderr=subprocess.STDOUT,
        text=True,
    )
    received: list[tuple[float, bytes]] = []
    deadline = time.monotonic() + WALL_CAP_S
    try:
        while len(received) < len(records) and time.monotonic() < deadline:
            msg = gcs.recv_match(blocking=True, timeout=0.5)
            if msg is not None and msg.get_type() != "BAD_DATA":
                received.append((time.monotonic(), bytes(msg.get_msgbuf())))
            elif msg is None and proc.poll() is not None:
                break  # the publisher is done and nothing more came for 0.5 s
        assert proc.wait(timeout=WALL_CAP_S) in (0, 2)
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
        out.close()
    printed = (tmp_path / "out.txt").read_text()
    assert len(received) == len(records), f"{len(received)} of {len(records)} frames arrived\n{printed}"
    assert [frame for _, frame in received] == [r.frame for r in records]  # every frame, in log order, as logged
    # pacing (loosely: a loaded machine may send late, never early): the stream takes about log_s / speed
    spread_s = received[-1][0] - received[0][0]
    assert 0.8 * log_s / SPEED <= spread_s <= log_s / SPEED + 10.0, (spread_s, log_s / SPEED)
    half = len(records) // 2
    due_half_s = (records[half].unix_us - records[0].unix_us) / 1e6 / SPEED
    assert received[half][0] - received[0][0] >= 0.8 * due_half_s, "frames were sent ahead of the log's pace"
    assert f"published {len(records)} frames" in printed, printed


def test_publish_refuses_a_listening_address_and_a_bad_speed_before_sending() -> None:
    log = str(DATA / "arducopter_pso.bin")
    for args, expected in (
        (("--publish", "udpin:127.0.0.1:0"), "expected udpout:HOST:PORT"),
        (("--publish", "127.0.0.1:14550"), "a bare HOST:PORT"),
        (("--publish", "udpout:127.0.0.1:14550", "--speed", "0"), "--speed must be a positive number"),
        (("--speed", "4"), "give --publish udpout:HOST:PORT too"),
    ):
        done = subprocess.run([*ICSRL, "replay", log, *args], capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and expected in done.stderr, (args, done.stderr)
        assert "publishing" not in done.stdout and "Traceback" not in done.stderr
