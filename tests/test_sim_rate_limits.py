"""Per-link rate limits (``sim_vehicle/limits.py``): one client flooding PARAM_SET must not drown
the other clients (issue 24: 64,600 PARAM_VALUE frames pushed to another client in 10 s). Every
PARAM_SET is still applied; what is limited is what it makes the vehicle send.

Real sockets, a real-time vehicle, pymavlink on both clients. Bounds are counted in frames: the
events another client may get are at most the burst plus the steady rate times the wall time the
flood lasted (the limit's own clock), and its telemetry is counted per second of vehicle time.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.link.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from sim_vehicle.config import DEFAULT_RATES_HZ, VehicleConfig
from sim_vehicle.limits import (
    EVENTS_BURST,
    EVENTS_DROPPED,
    EVENTS_PER_S,
    PARAM_SET_BURST,
    PARAM_SET_PER_S,
    PARAM_SET_UNANSWERED,
    RateLimit,
)
from sim_vehicle.params import SPECS, initial_values
from sim_vehicle.testing import SimThread

FLOOD_WALL_S = 3.0
WALL_CAP_S = 10.0
EVENT_TYPES = ("PARAM_VALUE", "STATUSTEXT")


class Recorder:
    """A client that reads everything in a thread: counts by type, LOCAL_POSITION_NED times."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=WALL_CAP_S)
        self.counts: Counter[str] = Counter()
        self.position_ms: list[int] = []
        self.texts: list[str] = []
        self.recording = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.sock], [], [], 0.1)
                if not ready:
                    continue
                data = self.sock.recv(65536)
            except (OSError, ValueError):  # closed under us
                return
            if not data:
                return
            for msg in parser.parse_buffer(data) or []:
                if not self.recording.is_set():
                    continue
                kind = msg.get_type()
                self.counts[kind] += 1
                if kind == "LOCAL_POSITION_NED":
                    self.position_ms.append(msg.time_boot_ms)
                elif kind == "STATUSTEXT":
                    self.texts.append(msg.text)

    def send(self, frame: bytes) -> None:
        self.sock.sendall(frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=WALL_CAP_S)
        self.sock.close()


def param_set(enc: mav.MAVLink, name: str, value: float) -> bytes:
    return mav.MAVLink_param_set_message(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32).pack(enc)


def wait_for(predicate: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + WALL_CAP_S
    while not predicate():
        assert time.monotonic() < deadline, f"{what} within {WALL_CAP_S} s (wall)"
        time.sleep(0.02)


def test_a_param_set_flood_from_one_client_does_not_drown_another() -> None:
    with SimThread(lockstep=False) as sim:
        victim = Recorder(sim.port)
        flooder = Recorder(sim.port)
        try:
            wait_for(lambda: len(sim.server.links) == 2, "both clients connected")
            victim.recording.set()
            flooder.recording.set()
            enc = mav.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
            sent = 0
            start = time.monotonic()
            while time.monotonic() - start < FLOOD_WALL_S:
                # every one a change: a new speed limit and a new scenario seed (a new episode each)
                speed, seed = 5.0 + sent // 2 % 2, float(sent // 2 % 1000 + 1)
                flooder.send(param_set(enc, "SIM_SPD_XY_MS", speed) + param_set(enc, "SIM_SEED", seed))
                sent += 2
            time.sleep(0.5)  # what the frames read by now caused reaches the victim
            victim.recording.clear()
            flooder.recording.clear()
            window_s = time.monotonic() - start
        finally:
            victim.close()
            flooder.close()
        limited = sim.server.limited
        events = sum(victim.counts[k] for k in EVENT_TYPES)
        cap = EVENTS_BURST + EVENTS_PER_S * window_s
        assert events <= cap, (
            f"the other client got {events} PARAM_VALUE/STATUSTEXT in {window_s:.1f} s (cap {cap:.0f})"
        )
        assert events > 0, "the other client heard none of the changes"
        assert limited[PARAM_SET_UNANSWERED] > 0 and limited[EVENTS_DROPPED] > 0, dict(limited)
        answered = flooder.counts["PARAM_VALUE"]
        assert answered <= PARAM_SET_BURST + PARAM_SET_PER_S * window_s, f"{answered} PARAM_SET answered"
        assert any(t.startswith("Rate limit: ") and t.endswith(" events dropped") for t in flooder.texts), (
            "the flooder was not told"
        )
        warnings = sum(t.startswith("Rate limit") for t in flooder.texts)
        assert warnings <= window_s + 1, f"{warnings} rate-limit warnings in {window_s:.1f} s"
        assert not any(t.startswith("Rate limit") for t in victim.texts), "the other client got the warning"

        times = victim.position_ms
        span_s = (times[-1] - times[0]) / 1000.0
        rate = DEFAULT_RATES_HZ["LOCAL_POSITION_NED"]
        assert span_s >= 1.0, f"only {span_s:.1f} s of vehicle time seen"
        assert len(times) >= rate * span_s - 1, f"{len(times)} LOCAL_POSITION_NED in {span_s:.1f} vehicle s"
        assert len(times) <= rate * span_s + 2, f"{len(times)} LOCAL_POSITION_NED in {span_s:.1f} vehicle s"


def test_param_set_beyond_the_limit_is_applied_but_not_answered() -> None:
    """Every PARAM_SET is applied in order (the value in force is the last one written); only the
    answers beyond the limit are dropped."""
    count = 3 * PARAM_SET_BURST
    with SimThread(lockstep=True) as sim:
        setter = Recorder(sim.port)
        try:
            wait_for(lambda: len(sim.server.links) == 1, "the client connected")
            setter.recording.set()
            enc = mav.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
            start = time.monotonic()
            setter.send(b"".join(param_set(enc, "SIM_SPD_XY_MS", 1.0 + i / 10) for i in range(count)))
            wait_for(
                lambda: setter.counts["PARAM_VALUE"] + sim.server.limited[PARAM_SET_UNANSWERED] >= count,
                "every PARAM_SET answered or counted",
            )
            wall_s = time.monotonic() - start
        finally:
            setter.close()
        assert sim.vehicle.params["SIM_SPD_XY_MS"] == pytest.approx(1.0 + (count - 1) / 10, rel=1e-6)
        answered = setter.counts["PARAM_VALUE"]
        assert PARAM_SET_BURST <= answered <= PARAM_SET_BURST + PARAM_SET_PER_S * wall_s, answered
        assert sim.server.limited[PARAM_SET_UNANSWERED] == count - answered, dict(sim.server.limited)


def test_a_whole_parameter_file_at_once_is_not_limited() -> None:
    """A GCS loading a parameter file sends every PARAM_SET back to back: all are applied, and
    every other client hears every change."""
    initial = initial_values(VehicleConfig())
    wanted = {s.name: s.min_value if initial[s.name] != s.min_value else s.max_value for s in SPECS}
    with SimThread(lockstep=False) as sim:
        other = Recorder(sim.port)
        loader = Recorder(sim.port)
        try:
            wait_for(lambda: len(sim.server.links) == 2, "both clients connected")
            other.recording.set()
            loader.recording.set()
            enc = mav.MAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
            for name, value in wanted.items():
                loader.send(param_set(enc, name, value))
            wait_for(lambda: loader.counts["PARAM_VALUE"] >= len(SPECS), "every PARAM_SET answered")
            wait_for(lambda: other.counts["PARAM_VALUE"] >= len(SPECS), "every change announced")
        finally:
            other.close()
            loader.close()
        assert not sim.server.limited, dict(sim.server.limited)
        assert {name: sim.vehicle.params[name] for name in wanted} == pytest.approx(wanted, rel=1e-6)


def test_rate_limit_is_a_burst_then_a_steady_rate() -> None:
    now = [0.0]
    limit = RateLimit(10.0, 3, clock=lambda: now[0])
    assert [limit.take() for _ in range(4)] == [True, True, True, False]
    now[0] = 0.1
    assert [limit.take(), limit.take()] == [True, False]
    now[0] = 100.0
    assert sum(limit.take() for _ in range(10)) == 3, "idle time refilled beyond the burst"
