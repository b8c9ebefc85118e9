"""The paper's infiltration scenario as one frozen configuration.

Every quantity the paper states is used as stated; every quantity it leaves open is chosen
here and documented (field docstrings and ``docs/scenario.md``). Units are in the names.

Frame: a local north-east plane in metres whose origin is the south-west corner of the
area, so ``north_m`` and ``east_m`` both lie in ``[0, area_m]``. Headings are measured
from north, clockwise (the NED yaw convention), in radians.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Literal

from icsrl_mav.errors import ConfigError

ScenarioName = Literal["static", "dynamic", "contested"]
SCENARIO_NAMES = ("static", "dynamic", "contested")


@dataclass(frozen=True)
class ScenarioConfig:
    """All parameters of the infiltration scenario. Defaults are the ``static`` scenario."""

    name: ScenarioName = "static"
    """``static``: the target stays put. ``dynamic``: it relocates at random (paper, Sec. 5.1).
    ``contested`` (ours): static, with the friendly's sensor range cut to the hostiles' detection
    radius, so it sees a hostile only when it is seen; where prediction and memory matter."""

    # --- area and timing -------------------------------------------------------------------
    area_m: float = 10_000.0
    """Side of the square mission area Omega (paper: 10 km x 10 km)."""
    dt_s: float = 1.0
    """Decision step (ours; the paper does not state it)."""
    substeps: int = 1
    """Physics sub-steps per decision step (ours): hostile steering is integrated at dt/substeps."""
    time_limit_s: float = 600.0
    """Episode truncation (ours): about twice the straight-line flight time to the target."""

    # --- friendly UAV ----------------------------------------------------------------------
    cruise_speed_m_s: float = 25.0
    """Initial and nominal speed (paper: cruises at 25 m/s)."""
    v_min_m_s: float = 15.0
    """Lowest commanded speed (ours: a fixed-wing-like stall margin)."""
    v_max_m_s: float = 35.0
    """Highest speed, |v| <= v_max (paper Eq. 6; value ours)."""
    a_max_m_s2: float = 2.0
    """Longitudinal acceleration limit, |a| <= a_max (paper Eq. 6; value ours)."""
    w_max_rad_s: float = 0.2
    """Turn-rate limit (ours): 0.2 rad/s is a 125 m turn radius at cruise speed."""
    lat_acc_max_m_s2: float = 6.0
    """Lateral acceleration limit v*w (ours, about 0.6 g): caps the turn rate at high speed."""
    sensor_range_m: float = 2_000.0
    """Friendly sensor range; hostiles beyond it are not observed (paper: 2 km)."""
    success_radius_m: float = 1_000.0
    """Success when inside this distance of the target centre (paper: 1 km)."""

    # --- hostile UAVs ----------------------------------------------------------------------
    n_hostiles: int = 5
    """Number of hostile UAVs (paper: 5)."""
    hostile_speed_m_s: float = 15.0
    """Hostile speed, patrol and pursuit alike (paper: 15 m/s)."""
    hostile_w_max_rad_s: float = 0.25
    """Hostile turn-rate limit (ours): 60 m turn radius at 15 m/s."""
    detect_radius_m: float = 1_500.0
    """Hostile detection range; inside it the friendly is exposed (paper: 1.5 km)."""
    attack_radius_m: float = 800.0
    """Hostile attack range; inside it the friendly is under attack (paper: 0.8 km)."""
    t_safe_s: float = 20.0
    """Failure when accumulated time under attack exceeds this (paper: T_safe; value ours)."""
    intercept_lead_max_s: float = 20.0
    """Pursuit-with-lead: hostiles aim at the friendly's position this far ahead at most (ours)."""
    give_up_s: float = 25.0
    """A hostile that lost contact flies to the last seen position this long, then resumes
    its patrol (ours)."""

    # --- placement (ours: the paper shows a figure, not numbers) ----------------------------
    start_north_m: tuple[float, float] = (300.0, 1_200.0)
    """Friendly start: north coordinate drawn uniformly in this band (south of the area)."""
    start_east_m: tuple[float, float] = (1_500.0, 8_500.0)
    """Friendly start: east coordinate drawn uniformly in this band."""
    start_heading_spread_rad: float = 0.5
    """Initial heading: bearing to the target plus a uniform offset in +-this."""
    defended_north_m: tuple[float, float] = (6_800.0, 7_400.0)
    """Centre of the defended zone (initial target) drawn in this band."""
    defended_east_m: tuple[float, float] = (3_500.0, 6_500.0)
    """Centre of the defended zone (initial target) drawn in this band."""
    patrol_ring_m: tuple[float, float] = (2_600.0, 3_200.0)
    """Hostile patrol loops are centred on a ring of this radius around the defended zone."""
    patrol_arc_rad: float = 0.45
    """Each patrol loop spans +-this angle along the ring."""
    patrol_depth_m: float = 350.0
    """Each patrol loop spans +-this distance across the ring (its inner and outer legs)."""
    waypoint_radius_m: float = 80.0
    """A patrol waypoint counts as reached inside this distance."""

    # --- dynamic target ----------------------------------------------------------------------
    relocate_mean_interval_s: float = 0.0
    """Mean time between target relocations (Poisson); 0 disables them (static scenario)."""
    relocate_radius_m: float = 1_000.0
    """A relocated target is drawn uniformly in this disc around the defended-zone centre (ours:
    its 1 km zone then stays inside the inner patrol legs, so hostiles patrol outside it)."""

    # --- sensing -----------------------------------------------------------------------------
    pos_noise_m: float = 10.0
    """Standard deviation of each measured hostile position coordinate (ours)."""
    vel_noise_m_s: float = 0.5
    """Standard deviation of each measured hostile velocity coordinate (ours)."""

    def __post_init__(self) -> None:
        checks = [
            (self.name in SCENARIO_NAMES, f"name must be one of {SCENARIO_NAMES}, got {self.name!r}"),
            (self.area_m > 0, "area_m must be positive"),
            (self.dt_s > 0, "dt_s must be positive"),
            (self.substeps >= 1, "substeps must be >= 1"),
            (self.time_limit_s >= self.dt_s, "time_limit_s must be at least one step"),
            (0 < self.v_min_m_s <= self.cruise_speed_m_s <= self.v_max_m_s, "need 0 < v_min <= cruise <= v_max"),
            (self.a_max_m_s2 > 0 and self.w_max_rad_s > 0, "a_max and w_max must be positive"),
            (self.n_hostiles >= 1, "n_hostiles must be >= 1"),
            (self.hostile_speed_m_s > 0 and self.hostile_w_max_rad_s > 0, "hostile speed and turn rate must be > 0"),
            (self.attack_radius_m <= self.detect_radius_m, "attack radius must not exceed detection radius"),
            (self.t_safe_s >= 0, "t_safe_s must be >= 0"),
            (self.pos_noise_m >= 0 and self.vel_noise_m_s >= 0, "noise must be >= 0"),
            (self.relocate_mean_interval_s >= 0, "relocate_mean_interval_s must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"ScenarioConfig: {message}")

    @property
    def max_steps(self) -> int:
        """Decision steps before truncation."""
        return round(self.time_limit_s / self.dt_s)

    def replace(self, **changes: object) -> ScenarioConfig:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(f"ScenarioConfig has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        """Short stable hash of every field: stored in checkpoints and result files."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


SCENARIOS: dict[str, ScenarioConfig] = {
    "static": ScenarioConfig(name="static"),
    "dynamic": ScenarioConfig(name="dynamic", relocate_mean_interval_s=120.0),
    "contested": ScenarioConfig(name="contested", sensor_range_m=ScenarioConfig.detect_radius_m),
}


def get_scenario(name: str) -> ScenarioConfig:
    """The named default scenario (``static``, ``dynamic`` or ``contested``)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(f"unknown scenario {name!r}; choose one of {list(SCENARIOS)}") from None


@dataclass(frozen=True)
class ScenarioMix:
    """Several scenarios trained as one (ours): a policy that serves all of them.

    Training splits its worlds evenly among ``members`` (:class:`~icsrl_mav.env.MixedVectorEnv`);
    the observation layout is the members' own with one fixed range scale, the largest sensor
    range among them (:meth:`~icsrl_mav.observation.ObservationLayout.shared`).
    """

    name: str
    members: tuple[ScenarioConfig, ...]

    def __post_init__(self) -> None:
        if len(self.members) < 2:
            raise ConfigError(f"ScenarioMix {self.name!r}: needs at least two scenarios")

    @property
    def member_names(self) -> list[str]:
        return [m.name for m in self.members]

    def digest(self) -> str:
        """Short stable hash of the members' digests, in order."""
        return hashlib.sha256(",".join(m.digest() for m in self.members).encode()).hexdigest()[:16]


MIXES: dict[str, tuple[str, ...]] = {"all": SCENARIO_NAMES}
"""Named scenario mixes for training (``icsrl train --scenario all``)."""


def get_training_scenario(name: str) -> ScenarioConfig | ScenarioMix:
    """A scenario by name, or a mix of them (``all``: static, dynamic and contested)."""
    if name in MIXES:
        return ScenarioMix(name, tuple(get_scenario(m) for m in MIXES[name]))
    try:
        return get_scenario(name)
    except ConfigError:
        raise ConfigError(f"unknown scenario {name!r}; choose one of {list(SCENARIOS) + list(MIXES)}") from None
