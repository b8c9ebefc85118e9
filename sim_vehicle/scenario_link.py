"""Places the vehicle in one world of ``icsrl_mav.world`` and reports what happens there.

Frames: the world's area frame has its origin at the area's south-west corner
(``[north_m, east_m]``); the vehicle's local NED frame has its origin at home. Home is the
world's friendly start position, so ``world = local + origin_ne_m`` with
``origin_ne_m = world.pos[0]`` right after the world's reset.

The world is stepped with the vehicle's own position, ground speed and course
(``World.step_external``), once per scenario decision step (``config.dt_s``) of vehicle time,
and only while the vehicle is armed: the episode clock starts at the first arming, so time
spent on the ground before take-off is not part of the episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import OUTCOMES, RUNNING, SUCCESS, World


@dataclass(frozen=True)
class HostileReport:
    """One hostile as the friendly's sensor measures it, in local NED from home."""

    index: int
    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float


@dataclass(frozen=True)
class ScenarioEvent:
    """Something worth a STATUSTEXT: ``kind`` in exposed, cleared, under_attack, success, failed."""

    kind: str
    severity: int
    text: str


# MAV_SEVERITY values
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6


class ScenarioLink:
    """One world, its origin offset, its clock and its event detection."""

    def __init__(self, config: ScenarioConfig, seed: int) -> None:
        self.config = config
        self.seed = seed
        self.world = World(config, n=1, seed=seed)
        self.origin_ne_m = self.world.pos[0].copy()
        self._pending_s = 0.0
        self._was_attacked = False
        self._reported_outcome = RUNNING

    @property
    def episode_time_s(self) -> float:
        return float(self.world.t_s[0])

    @property
    def outcome(self) -> str:
        return OUTCOMES[int(self.world.outcome[0])]

    @property
    def running(self) -> bool:
        return int(self.world.outcome[0]) == RUNNING

    def state_values(self) -> tuple[float, float, float, float, float]:
        """(target north m, target east m from home, episode time s, attack time s, outcome code)."""
        tn, te = self.target_local_ne_m()
        w = self.world
        return tn, te, float(w.t_s[0]), float(w.attack_time_s[0]), float(w.outcome[0])

    def target_local_ne_m(self) -> tuple[float, float]:
        t = self.world.target[0] - self.origin_ne_m
        return float(t[0]), float(t[1])

    def advance(
        self, north_m: float, east_m: float, vn_m_s: float, ve_m_s: float, yaw_rad: float, dt_s: float
    ) -> list[ScenarioEvent]:
        """Accumulate ``dt_s`` of armed time; step the world each full decision step."""
        self._pending_s += dt_s
        events: list[ScenarioEvent] = []
        step_s = self.config.dt_s
        while self._pending_s >= step_s - 1e-9:
            self._pending_s -= step_s
            speed = math.hypot(vn_m_s, ve_m_s)
            course = math.atan2(ve_m_s, vn_m_s) if speed > 0.1 else yaw_rad
            pos = np.array([[north_m, east_m]]) + self.origin_ne_m
            was_exposed = bool(self.world.prev_exposed[0])
            attack_before = float(self.world.attack_time_s[0])
            self.world.step_external(pos, np.array([speed]), np.array([course]), step_s)
            events.extend(self._events(was_exposed, attack_before))
        return events

    def _events(self, was_exposed: bool, attack_before_s: float) -> list[ScenarioEvent]:
        w, c = self.world, self.config
        events = []
        exposed = bool(w.prev_exposed[0])
        if exposed and not was_exposed:
            events.append(ScenarioEvent("exposed", SEV_WARNING, "Scenario: exposed to a hostile"))
        elif was_exposed and not exposed:
            events.append(ScenarioEvent("cleared", SEV_INFO, "Scenario: no longer exposed"))
        attacked = float(w.attack_time_s[0]) > attack_before_s
        if attacked and not self._was_attacked:
            events.append(
                ScenarioEvent(
                    "under_attack",
                    SEV_CRITICAL,
                    f"Scenario: under attack ({w.attack_time_s[0]:.0f}/{c.t_safe_s:.0f} s)",
                )
            )
        self._was_attacked = attacked
        outcome = int(w.outcome[0])
        if outcome != self._reported_outcome:
            self._reported_outcome = outcome
            if outcome == SUCCESS:
                events.append(ScenarioEvent("success", SEV_NOTICE, f"Scenario: target reached t={w.t_s[0]:.0f}s"))
            else:
                events.append(
                    ScenarioEvent("failed", SEV_CRITICAL, f"Scenario: failed ({OUTCOMES[outcome]}) t={w.t_s[0]:.0f}s")
                )
        return events

    def visible_hostiles(self) -> list[HostileReport]:
        """Hostiles inside sensor range, with the world's measurement noise, in local NED."""
        w = self.world
        reports = []
        for j in np.flatnonzero(w.visible[0]):
            p = w.meas_pos[0, j] - self.origin_ne_m
            v = w.meas_vel[0, j]
            reports.append(HostileReport(int(j), float(p[0]), float(p[1]), float(v[0]), float(v[1])))
        return reports
