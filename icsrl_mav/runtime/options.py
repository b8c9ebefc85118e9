"""What one mission is asked to do (:class:`MissionOptions`) and how it ended (:class:`MissionResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from icsrl_mav.errors import EXIT_MISSION_FAILED, ConfigError
from icsrl_mav.link import autopilot
from icsrl_mav.pipeline import DecisionRecord
from icsrl_mav.scenario import ScenarioConfig


@dataclass(frozen=True)
class MissionOptions:
    """One mission (``icsrl fly`` maps its flags onto these fields)."""

    scenario: ScenarioConfig
    threats_seed: int | None = None
    """None: hostiles from ADSB_VEHICLE (``--threats mavlink``); a seed: ``--threats sim:SEED``."""
    scale: float = 1.0
    rate_hz: float = 20.0
    on_exit: str | None = "hold"
    """hold, land, rtl; None leaves the mode as it is (lockstep evaluation)."""
    takeoff_alt_m: float = 50.0
    link_lost_s: float = 10.0
    """Wall seconds without telemetry after which the link counts as lost for good."""
    max_mission_s: float | None = None
    """Vehicle-time cap on the mission (default: the scenario's time limit + 60 s)."""
    progress: bool = True
    target_ne_m: tuple[float, float] | None = None
    """``--target-ne``: the target at (north_m, east_m) from home, at vehicle scale (``--threats sim:SEED`` only)."""
    target_latlon: tuple[float, float] | None = None
    """``--target-latlon``: the target at (lat_deg, lon_deg), placed about the vehicle's HOME_POSITION."""
    measure_scale: bool = False
    """Fly a full-speed leg after the take-off and set the scale from the speed reached
    (:func:`~icsrl_mav.runtime.scale.measure_top_speed`; ``--threats sim:SEED`` only)."""

    def __post_init__(self) -> None:
        sim_only = {"target_ne_m": self.target_ne_m, "target_latlon": self.target_latlon}
        sim_only["measure_scale"] = self.measure_scale or None
        for name, value in sim_only.items():
            if value is not None and self.threats_seed is None:
                raise ConfigError(
                    f"MissionOptions: {name} needs threats_seed (--threats sim:SEED): sim_vehicle's own scenario "
                    "has its own target and scale"
                )
        if self.target_ne_m is not None and self.target_latlon is not None:
            raise ConfigError("MissionOptions: give target_ne_m or target_latlon, not both")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 200.0):
            raise ConfigError(f"MissionOptions: rate_hz must be in [1, 200], got {self.rate_hz}")
        if self.on_exit is not None and self.on_exit not in autopilot.EXIT_MODES:
            raise ConfigError(
                f"MissionOptions: on_exit must be one of {list(autopilot.EXIT_MODES)}, got {self.on_exit}"
            )
        if not self.takeoff_alt_m > 0:
            raise ConfigError(f"MissionOptions: takeoff_alt_m must be > 0, got {self.takeoff_alt_m}")


@dataclass
class MissionResult:
    """How a mission ended (``--json`` writes :meth:`summary`)."""

    outcome: str = "aborted"
    exit_code: int = EXIT_MISSION_FAILED
    mission_time_s: float = 0.0
    exposure_events: int | None = None
    decisions: int = 0
    setpoints_sent: int = 0
    link_drops: int = 0
    expert_usage: dict[str, int] = field(default_factory=dict)
    reason: str = ""
    records: list[DecisionRecord] = field(default_factory=list)
    track: list[tuple[float, float, float]] = field(default_factory=list)
    """(t_s, north_m, east_m) of the vehicle, local NED at vehicle scale, once per decision."""
    hostile_tracks: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    origin_ne_m: tuple[float, float] = (0.0, 0.0)
    lockstep: bool = False
    scale: float = 1.0

    def summary(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome,
            "exit_code": self.exit_code,
            "mission_time_s": self.mission_time_s,
            "exposure_events": self.exposure_events,
            "decisions": self.decisions,
            "setpoints_sent": self.setpoints_sent,
            "link_drops": self.link_drops,
            "expert_usage": self.expert_usage,
            "scale": self.scale,
            "lockstep": self.lockstep,
            "reason": self.reason,
        }
