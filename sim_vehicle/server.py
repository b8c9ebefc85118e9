"""Runs a :class:`~sim_vehicle.vehicle.Vehicle` behind sockets: the clock, the links, the tlog.

Two clocks:

- real time (``speedup`` K): vehicle time = K x wall time since start, advanced in physics
  ticks between socket polls;
- ``lockstep``: vehicle time moves only when a client sends the step request
  (``COMMAND_LONG`` ``MAV_CMD_USER_1``, see ``docs/sim_vehicle.md``). While idle the
  server sends a HEARTBEAT each wall-clock second, and one to each new TCP client at once, so
  clients can find it; it carries no time.

Everything received (valid frames) and sent is written to the tlog when one is given.
"""

from __future__ import annotations

import logging
import select
import struct
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError
from icsrl_mav.link.tlog import TlogWriter
from sim_vehicle.links import Endpoint, Link, TcpListener, new_parser, open_udp
from sim_vehicle.vehicle import Vehicle

log = logging.getLogger("sim_vehicle")

PARSE_ERRORS = (mav.MAVError, struct.error, ValueError, TypeError, IndexError, KeyError, UnicodeDecodeError)
MAX_CATCHUP_S = 0.5
"""Real time: at most this much vehicle time is flown between two socket polls."""
IDLE_HEARTBEAT_WALL_S = 1.0


class SimServer:
    """Sockets + clock around one vehicle. ``open()`` binds (ports known), ``serve()`` runs."""

    def __init__(
        self,
        vehicle: Vehicle,
        tcp: list[Endpoint],
        outs: list[Endpoint],
        speedup: float = 1.0,
        tlog_path: Path | None = None,
    ) -> None:
        if not speedup > 0:
            raise ConfigError(f"speedup must be > 0, got {speedup}")
        self.vehicle = vehicle
        self.speedup = speedup
        self._tcp_endpoints = tcp
        self._out_endpoints = outs
        self._tlog_path = tlog_path
        self.listeners: list[TcpListener] = []
        self.links: list[Link] = []
        self.tlog: TlogWriter | None = None
        self.encoder = mav.MAVLink(None, vehicle.config.system_id, vehicle.config.component_id)
        self.stop_event = threading.Event()
        self.frames_in = 0
        self.frames_out = 0
        self.bad_frames = 0
        self.handler_errors = 0
        vehicle.output_hook = self.flush

    # ------------------------------------------------------------------------------------
    def open(self) -> SimServer:
        try:
            for ep in self._tcp_endpoints:
                self.listeners.append(TcpListener(ep))
            for ep in self._out_endpoints:
                self.links.append(open_udp(ep))
            if self._tlog_path is not None:
                self.tlog = TlogWriter(self._tlog_path)
        except Exception:
            self.close()
            raise
        return self

    @property
    def tcp_ports(self) -> list[int]:
        return [lst.port for lst in self.listeners]

    def close(self) -> None:
        for lst in self.listeners:
            lst.close()
        for link in self.links:
            if not link.closed:
                link.close()
        if self.tlog is not None:
            self.tlog.close()
        self.listeners, self.links = [], []

    def stop(self) -> None:
        self.stop_event.set()

    # ------------------------------------------------------------------------------------
    def _unix_us(self) -> int:
        return int((self.vehicle.config.epoch_unix_s + self.vehicle.t_s) * 1e6)

    def flush(self) -> None:
        """Encode and send everything the vehicle queued, to every link."""
        outbox = self.vehicle.outbox
        if not outbox:
            return
        stamp = self._unix_us()
        links = [lk for lk in self.links if not lk.closed]
        for msg in outbox:
            try:
                buf = msg.pack(self.encoder)
            except PARSE_ERRORS:  # a value out of its wire range: a vehicle bug, logged, never fatal
                self.handler_errors += 1
                log.exception("cannot encode %s", msg.get_type())
                continue
            self.encoder.seq = (self.encoder.seq + 1) % 256
            self.frames_out += 1
            for link in links:
                link.write(buf)
            if self.tlog is not None:
                self.tlog.write(stamp, buf)
        outbox.clear()

    def _receive(self, link: Link) -> bool:
        """Read and act on what ``link`` has; True if a lockstep step was taken."""
        data = link.read()
        if not data:
            return False
        try:
            msgs = link.parser.parse_buffer(data) or []
        except PARSE_ERRORS:
            self.bad_frames += 1
            link.parser = new_parser()  # resynchronise on the next frame start
            return False
        stepped = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_frames += 1
                continue
            self.frames_in += 1
            if self.tlog is not None:
                self.tlog.write(self._unix_us(), bytes(msg.get_msgbuf()))
            before = self.vehicle.t_s
            try:
                self.vehicle.handle(msg)
            except Exception:  # a bad message must not bring the autopilot down; it is counted and logged
                self.handler_errors += 1
                log.exception("handling %s from %s", msg.get_type(), link.name)
            stepped |= self.vehicle.t_s != before
            self.flush()
        return stepped

    def _poll(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for sockets; handle what arrived. True if a step was taken."""
        self.links = [lk for lk in self.links if not lk.closed]
        readers: list = [*self.listeners, *self.links]
        try:
            ready, _, _ = select.select(readers, [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return False
        stepped = False
        for r in ready:
            if isinstance(r, TcpListener):
                link = r.accept()
                if link is not None:
                    self.links.append(link)
                    log.info("client connected: %s", link.name)
                    if self.vehicle.lockstep:  # let it find the vehicle now, not at the next idle HEARTBEAT
                        self.vehicle.send(self.vehicle.heartbeat())
                        self.flush()
            else:
                stepped |= self._receive(r)
        for link in self.links:
            if link.pending:
                link.write(b"")
        return stepped

    def serve(self, duration_wall_s: float | None = None) -> None:
        """Run until :meth:`stop` (or ``duration_wall_s`` of wall time)."""
        start = time.monotonic()
        deadline = None if duration_wall_s is None else start + duration_wall_s
        if self.vehicle.lockstep:
            self._serve_lockstep(deadline)
        else:
            self._serve_realtime(start, deadline)

    def _serve_realtime(self, start: float, deadline: float | None) -> None:
        v = self.vehicle
        dt = v.config.physics_dt_s
        t0 = v.t_s
        while not self.stop_event.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                return
            target_s = t0 + (now - start) * self.speedup
            budget = int(MAX_CATCHUP_S / dt)
            while v.t_s + dt <= target_s + 1e-9 and budget > 0:
                v.tick()
                budget -= 1
            self.flush()
            next_tick_wall = start + (v.t_s + dt - t0) / self.speedup
            self._poll(min(0.05, next_tick_wall - time.monotonic()))

    def _serve_lockstep(self, deadline: float | None) -> None:
        last_activity = time.monotonic()
        while not self.stop_event.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                return
            if now - last_activity >= IDLE_HEARTBEAT_WALL_S:
                self.vehicle.send(self.vehicle.heartbeat())
                self.flush()
                last_activity = now
            if self._poll(0.05):
                last_activity = time.monotonic()
