"""``--threats sim:SEED``: the scenario's referee in this process, fed with the vehicle's position.

For autopilots that know nothing of hostiles (ArduPilot, PX4), ``icsrl fly`` runs the scenario's
hostiles and referee here against the vehicle's reported position; ``icsrl replay --threats
sim:SEED`` runs the same referee against a log's own state. Both go through
:meth:`SimThreats.step`: at each referee step its hostiles and scenario state become the
ADSB_VEHICLE and NAMED_VALUE_FLOAT frames a vehicle would send (source system 255; fly logs
them into the tlog), decoded by the same :class:`~icsrl_mav.link.telemetry.Telemetry` as a
vehicle's, so live flight and replay see the same values, quantisation included.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.geo import NedFrame
from icsrl_mav.link.session import Session
from icsrl_mav.link.telemetry import SIM_ICAO_BASE, Telemetry
from icsrl_mav.referee import FriendlyFix, Referee
from icsrl_mav.scenario import ScenarioConfig

SIM_THREAT_ALT_M = 100.0
SIM_THREAT_FLAGS = 0x1FF
"""ADSB flags of the referee's hostiles: coords, altitude, heading, velocity, callsign, simulated."""

_DECODER = mav.MAVLink(None)


class SimThreats:
    """The referee in this process, fed with the vehicle's position (module docstring)."""

    def __init__(self, config: ScenarioConfig, seed: int, scale: float) -> None:
        self.referee = Referee(config, seed)
        self.scale = scale
        self.last_step = -1
        self.start_ne_m = (0.0, 0.0)
        """Local position (vehicle scale) the mission starts from (:meth:`start_at`)."""

    def start_at(self, north_m: float, east_m: float) -> None:
        """The mission starts where the vehicle is, local (``north_m``, ``east_m``) at vehicle scale:
        the scenario's start is put there (a second flight starts where the first one ended; a
        vehicle's local origin is where its estimator started, not where it took off). The values
        are rounded to float32 as the log carries them (``st_n_m``, ``st_e_m``), so a replay places
        the same start."""
        n, e = float(np.float32(north_m)), float(np.float32(east_m))
        self.start_ne_m = (n, e)
        self.referee.start_at(n / self.scale, e / self.scale)

    def step(
        self, tel: Telemetry, pack: Callable[[mav.MAVLink_message], bytes], source_system: int
    ) -> list[str] | None:
        """Give the referee ``tel``'s own state; at a new referee step, its frames are packed by
        ``pack`` (fly: logged into the tlog with our ids; replay: packed the same way) and decoded
        into ``tel`` from those bytes, as a replay reads them (float32). ``source_system`` (ours)
        becomes the telemetry's one scenario source, replacing a vehicle's own scenario
        (sim_vehicle's). Returns the referee's event texts; None without an own state or for one
        older than the last (telemetry reordered: skipped)."""
        own = tel.own
        if own is None:
            return None
        k = 1.0 / self.scale
        fix = FriendlyFix.from_velocity(
            own.t_s, own.north_m * k, own.east_m * k, own.vn_m_s * k, own.ve_m_s * k, own.yaw_rad
        )
        try:
            events = self.referee.report(fix)
        except InputError:
            return None
        if self.referee.steps != self.last_step or self.last_step < 0:
            self.last_step = self.referee.steps
            tel.scenario_sources = frozenset({source_system})
            if not tel.scenario_exclusive:  # a vehicle's own scenario (sim_vehicle's) is not this mission's
                tel.scenario_exclusive = True
                tel.hostiles.clear()
                tel.scenario.clear()
            frame = NedFrame(tel.home) if tel.home is not None else None
            for msg in self.frames(frame, tel.time_boot_ms):
                tel.update(_DECODER.decode(bytearray(pack(msg))))
        return [e.text for e in events]

    def report(self, session: Session) -> list[str]:
        """:meth:`step` on a live session (once per loop tick); the frames go into its tlog."""

        def log(msg: mav.MAVLink_message) -> bytes:
            session.log_only(msg)  # packs it with our system id
            return msg.get_msgbuf()

        return self.step(session.telemetry, log, session.conn.mav.srcSystem) or []

    def set_target(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Put the target at (north_m, east_m) from home, at vehicle scale (``--target-ne``); returns
        its area-frame position (full scale). :class:`ConfigError` if that lies outside the area."""
        w, c = self.referee.world, self.referee.config
        start_n, start_e = self.start_ne_m  # home is where the mission starts
        centre = self.referee.origin_ne_m + np.array([north_m + start_n, east_m + start_e]) / self.scale
        if not bool(np.all((centre >= 0.0) & (centre <= c.area_m))):
            raise ConfigError(
                f"target {north_m:.0f} m north, {east_m:.0f} m east of home is at ({centre[0]:.0f}, {centre[1]:.0f}) m "
                f"of the area at scale {self.scale:g}, outside its 0..{c.area_m:.0f} m square (home is at "
                f"({self.referee.origin_ne_m[0]:.0f}, {self.referee.origin_ne_m[1]:.0f}) m)"
            )
        w.target[0] = centre
        w.prev_dist[0] = float(np.linalg.norm(centre - w.pos[0]))
        return float(centre[0]), float(centre[1])

    def frames(self, frame: NedFrame | None, t_ms: int) -> list[mav.MAVLink_message]:
        """The hostiles and scenario state as the frames a vehicle would send."""
        r, s = self.referee, self.scale
        tn, te = r.target_ne_m
        values = {
            "tgt_n_m": tn * s,
            "tgt_e_m": te * s,
            "ep_t_s": r.episode_time_s,
            "att_t_s": r.attack_time_s,
            "outcome": float(r.outcome_code),
            "exp_n": float(r.world.exposure_events[0]),  # so that a replay of the log knows them
            "org_n_m": float(r.origin_ne_m[0]),
            "org_e_m": float(r.origin_ne_m[1]),
            "st_n_m": self.start_ne_m[0],  # for a replay's referee (start_at)
            "st_e_m": self.start_ne_m[1],
        }
        out = [mav.MAVLink_named_value_float_message(t_ms, name.encode(), v) for name, v in values.items()]
        if frame is None:
            return out
        for h in r.visible_hostiles():
            lat, lon, alt = frame.to_geodetic(h.north_m * s, h.east_m * s, -SIM_THREAT_ALT_M)
            heading_cdeg = round(math.degrees(math.atan2(h.ve_m_s, h.vn_m_s)) % 360.0 * 100) % 36000
            out.append(
                mav.MAVLink_adsb_vehicle_message(
                    SIM_ICAO_BASE + h.index,
                    round(lat * 1e7),
                    round(lon * 1e7),
                    mav.ADSB_ALTITUDE_TYPE_GEOMETRIC,
                    round(alt * 1000),
                    heading_cdeg,
                    round(math.hypot(h.vn_m_s, h.ve_m_s) * s * 100),
                    0,
                    f"HOST{h.index}".encode(),
                    mav.ADSB_EMITTER_TYPE_UAV,
                    0,
                    SIM_THREAT_FLAGS,
                    0,
                )
            )
        return out
