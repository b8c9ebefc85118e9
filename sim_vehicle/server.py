"""Runs a :class:`~sim_vehicle.vehicle.Vehicle` behind sockets: the clock, the links, the tlog.

Two clocks:

- real time (``speedup`` K): vehicle time = K x wall time since start, advanced in physics
  ticks between socket polls;
- ``lockstep``: vehicle time moves only when a client sends the step request
  (``COMMAND_LONG`` ``MAV_CMD_USER_1``, see ``docs/sim_vehicle.md``). While idle the
  server sends a HEARTBEAT each wall-clock second, and one to each new TCP client at once, so
  clients can find it; it carries no time.

Each link (a TCP client, a UDP socket) is a vehicle channel (:mod:`sim_vehicle.channel`):
replies go back to the link that asked, stream rates are per link, and each link has its own
bounded queue (:mod:`sim_vehicle.links`). With a signing key, frames are checked and signed
here (:mod:`sim_vehicle.signing`) before the vehicle sees them. What one link may make the
vehicle do, and send to the other links, is limited per link (:mod:`sim_vehicle.limits`).

Everything received (valid frames, accepted) and sent (on every link) is written to the tlog
when one is given.
"""

from __future__ import annotations

import logging
import select
import struct
import threading
import time
from collections import Counter
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError
from icsrl_mav.link.tlog import TlogWriter
from sim_vehicle import telemetry as tm
from sim_vehicle.channel import DEFAULT_CHANNEL
from sim_vehicle.limits import EVENTS_DROPPED, PARAM_SET_UNANSWERED, WARN_INTERVAL_S
from sim_vehicle.links import Endpoint, Link, TcpClientLink, TcpListener, new_parser, open_udp
from sim_vehicle.signing import Signing
from sim_vehicle.vehicle import Vehicle

log = logging.getLogger("sim_vehicle")

PARSE_ERRORS = (mav.MAVError, struct.error, ValueError, TypeError, IndexError, KeyError, UnicodeDecodeError)
MAX_CATCHUP_S = 0.5
"""Real time: at most this much vehicle time is flown between two socket polls."""
IDLE_HEARTBEAT_WALL_S = 1.0
MAX_TCP_CLIENTS = 16
"""TCP clients at once (each costs a channel's telemetry). One more closes the oldest client that
has not yet sent a frame the vehicle accepted (with signing on: none signed with the key), so
clients without the key cannot hold every slot; if every client has, the newcomer is refused."""
STATS_INTERVAL_WALL_S = 10.0
"""With ``-v``: link statistics (frames dropped for slow readers, frames refused) this often."""


class SimServer:
    """Sockets + clock around one vehicle. ``open()`` binds (ports known), ``serve()`` runs."""

    def __init__(
        self,
        vehicle: Vehicle,
        tcp: list[Endpoint],
        outs: list[Endpoint],
        speedup: float = 1.0,
        tlog_path: Path | None = None,
        signing_key: bytes | None = None,
        udp_in: list[Endpoint] | None = None,
    ) -> None:
        if not speedup > 0:
            raise ConfigError(f"speedup must be > 0, got {speedup}")
        self.vehicle = vehicle
        self.speedup = speedup
        self._tcp_endpoints = tcp
        self._out_endpoints = [*outs, *(udp_in or [])]
        self._tlog_path = tlog_path
        self.listeners: list[TcpListener] = []
        self.links: list[Link] = []
        self.tlog: TlogWriter | None = None
        self.signing = Signing(signing_key, own=(vehicle.config.system_id, vehicle.config.component_id))
        self.stop_event = threading.Event()
        self.frames_in = 0
        self.frames_out = 0
        self.bad_frames = 0
        self.handler_errors = 0
        self.refused_clients = 0
        self.evicted_clients = 0
        """TCP clients closed to make room (they had sent nothing the vehicle accepted)."""
        self.limited_closed: Counter[str] = Counter()
        """What the per-link limits dropped on links that have since closed, by reason."""
        self._by_channel: dict[int, Link] = {}
        self.dropped_closed = 0
        """Frames dropped for slow readers on links that have since closed."""
        self._next_stats_wall = time.monotonic() + STATS_INTERVAL_WALL_S
        self._stats_logged: tuple[int, ...] = ()
        vehicle.output_hook = self.flush
        vehicle.router.event_gate = self._event_allowed

    # ------------------------------------------------------------------------------------
    def open(self) -> SimServer:
        try:
            for ep in self._tcp_endpoints:
                self.listeners.append(TcpListener(ep))
            for ep in self._out_endpoints:
                self._add_link(open_udp(ep))
            self.vehicle.router.close_channel(DEFAULT_CHANNEL)  # one channel per link from here on
            if self._tlog_path is not None:
                self.tlog = TlogWriter(self._tlog_path)
        except Exception:
            self.close()
            raise
        return self

    @property
    def tcp_ports(self) -> list[int]:
        return [lst.port for lst in self.listeners]

    @property
    def dropped_frames(self) -> int:
        """Frames dropped for slow readers, on every link so far."""
        return self.dropped_closed + sum(lk.dropped_frames for lk in self.links)

    @property
    def limited(self) -> Counter[str]:
        """What the per-link limits dropped so far (:mod:`sim_vehicle.limits`), by reason."""
        total = Counter(self.limited_closed)
        for link in self.links:
            total.update(link.limited)
        return total

    def _add_link(self, link: Link) -> None:
        link.channel = self.vehicle.router.open_channel(self.vehicle.t_s)
        link.encoder = mav.MAVLink(None, self.vehicle.config.system_id, self.vehicle.config.component_id)
        self.links.append(link)
        self._by_channel[link.channel] = link

    def _drop_link(self, link: Link) -> None:
        self.vehicle.router.close_channel(link.channel)
        self.signing.forget_link(link.channel)
        self._by_channel.pop(link.channel, None)
        self.limited_closed.update(link.limited)
        self.dropped_closed += link.dropped_frames
        if link.dropped_frames:
            log.info("%s closed: %d frames dropped (slow reader)", link.name, link.dropped_frames)
        else:
            log.info("%s closed", link.name)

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
        """Encode what the vehicle queued on each link's channel (signed when signing is on),
        queue it on that link and send what its socket takes now."""
        stamp = self._unix_us()
        for link in self.links:
            channel = self.vehicle.router.channels.get(link.channel)
            if channel is None or not channel.outbox:
                if link.queue or link.partial:
                    link.pump()
                continue
            enc = link.encoder
            self.signing.prepare(enc, link.channel)
            for msg in channel.outbox:
                try:
                    buf = msg.pack(enc)
                except PARSE_ERRORS:  # a value out of its wire range: a vehicle bug, logged, never fatal
                    self.handler_errors += 1
                    log.exception("cannot encode %s", msg.get_type())
                    continue
                enc.seq = (enc.seq + 1) % 256
                self.frames_out += 1
                if not link.closed:
                    link.enqueue(buf)
                if self.tlog is not None:
                    self.tlog.write(stamp, buf)
            self.signing.packed(enc)
            channel.outbox.clear()
            link.pump()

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
            frame = bytes(msg.get_msgbuf())
            why = self.signing.accept(frame, msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent(), link.channel)
            if why is not None:
                continue  # unsigned, wrongly signed, reflected or replayed while signing is on: counted, never read
            link.authenticated = True
            self.frames_in += 1
            if self.tlog is not None:
                self.tlog.write(self._unix_us(), frame)
            if msg.get_type() == "SETUP_SIGNING":
                self._setup_signing(msg)
                continue
            channel = self.vehicle.router.channels.get(link.channel)
            unanswered = msg.get_type() == "PARAM_SET" and not link.param_sets.take()
            queued = 0 if channel is None else len(channel.outbox)
            before = self.vehicle.t_s
            try:
                self.vehicle.handle(msg, link.channel)
            except Exception:  # a bad message must not bring the autopilot down; it is counted and logged
                self.handler_errors += 1
                log.exception("handling %s from %s", msg.get_type(), link.name)
            stepped |= self.vehicle.t_s != before
            if unanswered and channel is not None:  # applied, but over the limit: not answered
                del channel.outbox[queued:]
                link.limited[PARAM_SET_UNANSWERED] += 1
            self._warn_limited(link)
        self.flush()
        return stepped

    def _event_allowed(self, channel: int) -> bool:
        """The vehicle's event gate: may an event caused by ``channel`` go to the other links?"""
        link = self._by_channel.get(channel)
        if link is None or link.events.take():
            return True
        link.limited[EVENTS_DROPPED] += 1
        return False

    def _warn_limited(self, link: Link) -> None:
        """Tell ``link`` (STATUSTEXT) what the limits dropped of it since the last time, at most once
        per WARN_INTERVAL_S."""
        total = sum(link.limited.values())
        now = time.monotonic()
        if total == link.limited_warned or now - link.last_limit_warning < WARN_INTERVAL_S:
            return
        link.last_limit_warning, link.limited_warned = now, total
        counts = ", ".join(f"{n} {why}" for why, n in sorted(link.limited.items()))
        text = (
            f"Rate limit: {link.limited[PARAM_SET_UNANSWERED]} PARAM_SET, {link.limited[EVENTS_DROPPED]} events dropped"
        )
        self.vehicle.router.send_to(link.channel, [tm.statustext(mav.MAV_SEVERITY_WARNING, text)])  # <= 50 characters
        log.warning("%s over its rate limits: %s so far", link.name, counts)

    def _setup_signing(self, msg: mav.MAVLink_message) -> None:
        """SETUP_SIGNING addressed to us: it got here, so signing is off or it was signed with the key."""
        config = self.vehicle.config
        if msg.target_system not in (0, config.system_id) or msg.target_component not in (0, config.component_id):
            return
        was_on = self.signing.active
        self.signing.set_key(bytes(msg.secret_key), int(msg.initial_timestamp))
        state = "on (new key)" if self.signing.active else "off"
        log.info("signing %s by SETUP_SIGNING from %d/%d", state, msg.get_srcSystem(), msg.get_srcComponent())
        if was_on or self.signing.active:
            self.vehicle.text(mav.MAV_SEVERITY_NOTICE, f"Signing {'on' if self.signing.active else 'off'}")

    def _poll(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for sockets; handle what arrived. True if a step was taken."""
        for link in [lk for lk in self.links if lk.closed]:
            self._drop_link(link)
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
                if link is None:
                    continue
                if not self._room_for(link):
                    self.refused_clients += 1
                    log.warning("refused %s: %d TCP clients already", link.name, MAX_TCP_CLIENTS)
                    link.close()
                    continue
                self._add_link(link)
                log.info("client connected: %s", link.name)
                if self.vehicle.lockstep:  # let it find the vehicle now, not at the next idle HEARTBEAT
                    self.vehicle.router.send_to(link.channel, [self.vehicle.heartbeat()])
                    self.flush()
            else:
                stepped |= self._receive(r)
        for link in self.links:
            if link.queue or link.partial:
                link.pump()
        self._log_stats()
        return stepped

    def _room_for(self, link: Link) -> bool:
        """Whether ``link`` may join; at MAX_TCP_CLIENTS, closes the oldest unauthenticated TCP client."""
        if not isinstance(link, TcpClientLink):
            return True
        tcp = [lk for lk in self.links if isinstance(lk, TcpClientLink) and not lk.closed]
        if len(tcp) < MAX_TCP_CLIENTS:
            return True
        idle = next((lk for lk in tcp if not lk.authenticated), None)  # self.links is oldest first
        if idle is None:
            return False
        log.warning("closed %s to make room for %s: it sent nothing accepted", idle.name, link.name)
        self.evicted_clients += 1
        idle.close()
        self._drop_link(idle)
        self.links.remove(idle)
        return True

    def _log_stats(self) -> None:
        """With -v: per-link drops and refused frames, every STATS_INTERVAL_WALL_S when they changed."""
        now = time.monotonic()
        if now < self._next_stats_wall or not log.isEnabledFor(logging.INFO):
            return
        self._next_stats_wall = now + STATS_INTERVAL_WALL_S
        rejected = self.signing.rejected
        limited = self.limited
        key = (
            self.dropped_frames,
            self.bad_frames,
            sum(rejected.values()),
            self.refused_clients,
            self.evicted_clients,
            sum(limited.values()),
        )
        if key == self._stats_logged:
            return
        self._stats_logged = key
        for link in self.links:
            if link.dropped_frames:
                log.info("%s: %d frames dropped (slow reader)", link.name, link.dropped_frames)
        refused = ", ".join(f"{n} {why}" for why, n in sorted(rejected.items())) or "none"
        log.info(
            "frames in %d, out %d, bad %d; refused by signing: %s; rate-limited: %s; "
            "clients refused %d, closed for room %d",
            self.frames_in,
            self.frames_out,
            self.bad_frames,
            refused,
            ", ".join(f"{n} {why}" for why, n in sorted(limited.items())) or "none",
            self.refused_clients,
            self.evicted_clients,
        )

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
