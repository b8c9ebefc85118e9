"""Tracker parameters: one frozen configuration shared by :class:`~icsrl_mav.tracking.TrackManager`
and :class:`~icsrl_mav.tracking.BatchTracker`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from icsrl_mav.errors import ConfigError
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.tracking.model import MAX_DT_S


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters. Noise defaults are the scenario's sensor; use :meth:`for_scenario`."""

    q_m2_s3: float = 5.0
    """Spectral density of the white-noise acceleration (m^2/s^3, per axis). Chosen by a sweep
    that minimises the constant-velocity 5 s prediction error on training rollouts (docs/intent.md)."""
    pos_noise_m: float = ScenarioConfig.pos_noise_m
    """Standard deviation of each measured position coordinate (m)."""
    vel_noise_m_s: float = ScenarioConfig.vel_noise_m_s
    """Standard deviation of each measured velocity coordinate (m/s), when velocity is reported."""
    use_velocity: bool = True
    """Fuse reported velocities (ADS-B gives them); False: position-only updates."""
    birth_vel_std_m_s: float = 20.0
    """Velocity standard deviation of a track started from a position-only detection (m/s)."""
    gate_probability: float = 0.997
    """Chi-square gate for association without an id (probability mass inside the gate)."""
    coast_timeout_s: float = 10.0
    """A track unseen for longer than this is deleted (s). It is also the longest prediction
    step a track ever takes: a longer gap deletes it before the scan (a detection then starts
    it again)."""
    max_scan_gap_s: float = 3_600.0
    """A scan more than this after the previous one is refused whole as an implausible time
    step (a broken clock, not a gap in coverage); ``reset()`` the tracker to start over (s)."""
    max_abs_position_m: float = 1e7
    """Detections with a coordinate beyond +-this (m, local frame) are refused."""
    max_speed_m_s: float = 1_000.0
    """Detections reporting a faster velocity than this (m/s) are refused."""
    max_detections_per_scan: int = 1_000
    """Detections after the first this many of a scan are refused, unread (bounds the work of a scan)."""
    max_tracks: int = 1_000
    """Births that would make more live tracks than this are refused."""

    def __post_init__(self) -> None:
        checks = [
            (self.q_m2_s3 >= 0, f"q_m2_s3 must be >= 0, got {self.q_m2_s3}"),
            (self.pos_noise_m > 0, f"pos_noise_m must be > 0, got {self.pos_noise_m}"),
            (self.vel_noise_m_s > 0, f"vel_noise_m_s must be > 0, got {self.vel_noise_m_s}"),
            (self.birth_vel_std_m_s > 0, f"birth_vel_std_m_s must be > 0, got {self.birth_vel_std_m_s}"),
            (0 < self.gate_probability < 1, f"gate_probability must be in (0, 1), got {self.gate_probability}"),
            (self.coast_timeout_s > 0, f"coast_timeout_s must be > 0, got {self.coast_timeout_s}"),
            (
                self.coast_timeout_s <= self.max_scan_gap_s <= MAX_DT_S,
                f"max_scan_gap_s must be in [coast_timeout_s, {MAX_DT_S:g}], got {self.max_scan_gap_s}",
            ),
            (
                0 < self.max_abs_position_m < 1e150,
                f"max_abs_position_m must be in (0, 1e150), got {self.max_abs_position_m}",
            ),
            (0 < self.max_speed_m_s < 1e150, f"max_speed_m_s must be in (0, 1e150), got {self.max_speed_m_s}"),
            (
                self.max_detections_per_scan >= 1,
                f"max_detections_per_scan must be >= 1, got {self.max_detections_per_scan}",
            ),
            (self.max_tracks >= 1, f"max_tracks must be >= 1, got {self.max_tracks}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"TrackerConfig: {message}")
        for name in ("q_m2_s3", "pos_noise_m", "vel_noise_m_s", "birth_vel_std_m_s", "coast_timeout_s"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"TrackerConfig: {name} must be finite, got {getattr(self, name)}")

    @classmethod
    def for_scenario(cls, config: ScenarioConfig, **changes: Any) -> TrackerConfig:
        """The tracker for ``config``'s sensor: its position and velocity noise, other fields
        default (or as in ``changes``)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"TrackerConfig has no field(s) {sorted(unknown)}")
        noise = {"pos_noise_m": config.pos_noise_m, "vel_noise_m_s": config.vel_noise_m_s}
        return cls(**(noise | changes))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def r_position(self) -> np.ndarray:
        """Measurement noise ``R`` ``(2, 2)`` of a position-only detection."""
        return np.eye(2) * self.pos_noise_m**2

    @property
    def r_position_velocity(self) -> np.ndarray:
        """Measurement noise ``R`` ``(4, 4)`` of a position-and-velocity detection."""
        return np.diag([self.pos_noise_m**2] * 2 + [self.vel_noise_m_s**2] * 2)
