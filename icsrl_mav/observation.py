"""What a decision method sees and what it answers: :class:`DecisionInput` and :class:`Decision`.

A :class:`DecisionInput` is one batch of ``N`` decision situations in physical units, in the
scenario's local frame (``[north_m, east_m]``, origin at the area's south-west corner; headings
from north, clockwise, in radians). It is produced by ``World.decision_input()`` in-process and
by the live pipeline from tracks, so every method meets the same typed values on both paths.

Hostiles sit in ``K`` slots with *stable ids*: in a simulated world slot ``k`` is hostile ``k``
for the whole episode; in live flight the pipeline keeps a track in its slot while it lives.
``hostile_valid`` marks the slots that hold a current estimate (inside sensor range, or a live
track); positions and velocities are zero elsewhere, never NaN.

:class:`ObservationLayout` is the one encoder from a ``DecisionInput`` to the flat, normalised
``float32`` vector that networks and gymnasium see. The flat vector lists visible hostiles
nearest first (a permutation-invariant view for a network); the ids stay in the DecisionInput
for methods that need to know which hostile is which (trackers, the intent model).

:class:`Decision` is a method's answer: the command ``(a, w)`` = (longitudinal acceleration
m/s^2, turn rate rad/s) per row, the discrete action where the method has one, the winning
expert where it has several, and an ``info`` mapping of per-row diagnostics.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.one_world import scalar_path
from icsrl_mav.scenario import ScenarioConfig

OWN_FEATURES = (
    "own_north",  # north_m / area_m
    "own_east",  # east_m / area_m
    "speed",  # speed / v_max
    "cos_heading",
    "sin_heading",
    "target_rel_north",  # (target - own) north / area_m
    "target_rel_east",  # (target - own) east / area_m
    "target_range",  # distance to target / area_m
    "cos_target_bearing",  # cos(bearing to target - heading)
    "sin_target_bearing",  # sin(bearing to target - heading)
    "attack_time",  # accumulated time under attack / t_safe
    "elapsed",  # elapsed time / time_limit
)
HOSTILE_FEATURES = ("visible", "rel_north", "rel_east", "vel_north", "vel_east", "range")
"""Per-hostile slot of the flat vector: relative position and range / sensor range, velocity /
hostile speed. Followed, in an intent-augmented layout, by the predicted relative position at
each of ``intent_leads`` (``pred{lead}_north``, ``pred{lead}_east``, / sensor range)."""

ACCEL_LEVELS = (-1.0, 0.0, 1.0)
"""Action grid accelerations, as fractions of a_max."""
TURN_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
"""Action grid turn rates, as fractions of w_max."""


def action_grid(config: ScenarioConfig) -> np.ndarray:
    """The discrete action set, ``(15, 2)`` rows of (a [m/s^2], w [rad/s]).

    Index ``i = 5 * ia + iw`` for accel level ``ia`` in ACCEL_LEVELS and turn level ``iw`` in
    TURN_LEVELS; index 7 is (0, 0): hold speed and heading.
    """
    a = np.array(ACCEL_LEVELS) * config.a_max_m_s2
    w = np.array(TURN_LEVELS) * config.w_max_rad_s
    return np.stack(np.meshgrid(a, w, indexing="ij"), axis=-1).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class DecisionInput:
    """``N`` decision situations; ``K`` hostile slots each. All arrays are float64 unless noted."""

    t_s: np.ndarray
    """``(N,)`` episode time (vehicle or simulation time since the episode began)."""
    pos_m: np.ndarray
    """``(N, 2)`` own position [north_m, east_m]."""
    vel_m_s: np.ndarray
    """``(N, 2)`` own velocity [vn_m_s, ve_m_s]."""
    speed_m_s: np.ndarray
    """``(N,)`` own ground speed."""
    heading_rad: np.ndarray
    """``(N,)`` own course, from north, clockwise."""
    target_m: np.ndarray
    """``(N, 2)`` current target centre [north_m, east_m]."""
    attack_time_s: np.ndarray
    """``(N,)`` accumulated time under attack this episode."""
    hostile_id: np.ndarray
    """``(N, K)`` int64 stable id of the hostile in each slot; -1 where the slot is empty."""
    hostile_valid: np.ndarray
    """``(N, K)`` bool: the slot holds a current estimate (measured or tracked)."""
    hostile_pos_m: np.ndarray
    """``(N, K, 2)`` hostile positions [north_m, east_m]; zero where not valid."""
    hostile_vel_m_s: np.ndarray
    """``(N, K, 2)`` hostile velocities [vn_m_s, ve_m_s]; zero where not valid."""
    predicted_m: np.ndarray | None = None
    """``(N, K, H, 2)`` intent-model positions at ``lead_s`` ahead, or None (no intent model)."""
    lead_s: np.ndarray | None = None
    """``(H,)`` leads of ``predicted_m`` in seconds."""

    @property
    def n(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def k(self) -> int:
        return int(self.hostile_valid.shape[1])

    def take(self, rows: np.ndarray) -> DecisionInput:
        """The rows ``rows`` (indices or a boolean mask) as a new DecisionInput."""
        changes = {
            f.name: getattr(self, f.name)[rows]
            for f in dataclasses.fields(self)
            if f.name != "lead_s" and getattr(self, f.name) is not None
        }
        return dataclasses.replace(self, **changes)

    @classmethod
    def concat(cls, parts: Sequence[DecisionInput]) -> DecisionInput:
        """The rows of ``parts`` one after another (``lead_s``, not per row, from the first)."""
        first = parts[0]
        changes = {
            f.name: np.concatenate([getattr(p, f.name) for p in parts])
            for f in dataclasses.fields(cls)
            if f.name != "lead_s" and getattr(first, f.name) is not None
        }
        return dataclasses.replace(first, **changes)

    def validate(self, where: str = "DecisionInput") -> DecisionInput:
        """Check shapes and finiteness; raise :class:`InputError` naming the field. Returns self."""
        n, k = self.n, self.hostile_valid.shape[1] if self.hostile_valid.ndim == 2 else -1
        shapes: dict[str, tuple[int, ...]] = {
            "t_s": (n,),
            "pos_m": (n, 2),
            "vel_m_s": (n, 2),
            "speed_m_s": (n,),
            "heading_rad": (n,),
            "target_m": (n, 2),
            "attack_time_s": (n,),
            "hostile_id": (n, k),
            "hostile_valid": (n, k),
            "hostile_pos_m": (n, k, 2),
            "hostile_vel_m_s": (n, k, 2),
        }
        if self.predicted_m is not None:
            if self.lead_s is None:
                raise InputError(f"{where}: predicted_m is given without lead_s")
            shapes["predicted_m"] = (n, k, len(self.lead_s), 2)
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise InputError(f"{where}.{name}: expected shape {shape}, got {np.shape(getattr(self, name))}")
        # Finiteness of every float field in one pass (the live pipeline checks each decision); the
        # field and rows are looked up only when something is not finite.
        floats = [name for name in shapes if name not in ("hostile_id", "hostile_valid")]
        if not np.isfinite(np.concatenate([np.ravel(getattr(self, name)) for name in floats])).all():
            for name in floats:
                value = getattr(self, name)
                if not np.isfinite(value).all():
                    bad = np.flatnonzero(~np.isfinite(value).reshape(n, -1).all(axis=1))
                    raise InputError(f"{where}.{name}: non-finite value in row(s) {bad[:10].tolist()}")
        if self.hostile_valid.dtype != bool:
            raise InputError(f"{where}.hostile_valid: expected bool, got {self.hostile_valid.dtype}")
        return self


@dataclass(frozen=True, eq=False)
class Decision:
    """A method's answer for ``N`` rows."""

    command: np.ndarray
    """``(N, 2)`` [accel_m_s2, turn_rate_rad_s]; the world or the link applies the limits."""
    action: np.ndarray | None = None
    """``(N,)`` int64 index into :func:`action_grid`, for methods that act on the grid."""
    expert: np.ndarray | None = None
    """``(N,)`` int64 index of the winning expert, for ensembles."""
    info: Mapping[str, Any] = field(default_factory=dict)
    """Per-row diagnostics (e.g. ``advantages`` ``(N, E, A)``), arrays with N rows."""


@dataclass(frozen=True)
class ObservationLayout:
    """Where each feature sits in the flat observation vector, and the scales that normalise it.

    Own features come first (``OWN_FEATURES``), then ``n_hostiles`` slots of
    ``HOSTILE_FEATURES`` (plus two predicted coordinates per lead in ``intent_leads``). Slots hold
    the valid hostiles nearest first (ties: lower slot first); unused slots are all zero
    (``visible = 0``). Hostile positions are relative to the friendly and divided by the sensor
    range, velocities divided by the hostile speed, range divided by the sensor range.
    Build one with :meth:`for_scenario`.
    """

    n_hostiles: int
    area_m: float = 10_000.0
    v_max_m_s: float = 35.0
    sensor_range_m: float = 2_000.0
    """Scale of hostile positions and ranges: the scenario's sensor range, or for a layout shared by
    several scenarios (:meth:`shared`) the largest of theirs."""
    hostile_speed_m_s: float = 15.0
    t_safe_s: float = 20.0
    time_limit_s: float = 600.0
    dt_s: float = 1.0
    intent_leads: tuple[int, ...] = ()
    """Decision-step leads of the intent model's predictions appended to each slot (S_aug)."""

    @classmethod
    def for_scenario(
        cls, config: ScenarioConfig, intent_leads: tuple[int, ...] = (), range_scale_m: float | None = None
    ) -> ObservationLayout:
        """The layout of ``config``; ``range_scale_m`` replaces its sensor range as the scale of
        hostile positions and ranges (a layout shared by scenarios of different sensor ranges)."""
        return cls(
            n_hostiles=config.n_hostiles,
            area_m=config.area_m,
            v_max_m_s=config.v_max_m_s,
            sensor_range_m=config.sensor_range_m if range_scale_m is None else float(range_scale_m),
            hostile_speed_m_s=config.hostile_speed_m_s,
            t_safe_s=config.t_safe_s,
            time_limit_s=config.time_limit_s,
            dt_s=config.dt_s,
            intent_leads=tuple(int(lead) for lead in intent_leads),
        )

    @classmethod
    def shared(cls, configs: Sequence[ScenarioConfig], intent_leads: tuple[int, ...] = ()) -> ObservationLayout:
        """One layout for several scenarios: their own, scaled by the largest sensor range among them.

        They must agree on everything else the layout holds (hostile count, area, speeds, times);
        :class:`~icsrl_mav.errors.ConfigError` names the first field that differs.
        """
        scale = max(c.sensor_range_m for c in configs)
        layouts = [cls.for_scenario(c, intent_leads, range_scale_m=scale) for c in configs]
        for config, layout in zip(configs, layouts, strict=True):
            if layout != layouts[0]:
                field_name = next(
                    f.name for f in dataclasses.fields(cls) if getattr(layout, f.name) != getattr(layouts[0], f.name)
                )
                raise ConfigError(
                    f"scenarios {configs[0].name!r} and {config.name!r} differ in {field_name} "
                    "(one observation layout cannot serve both)"
                )
        return layouts[0]

    @property
    def n_own(self) -> int:
        return len(OWN_FEATURES)

    @functools.cached_property
    def slot_features(self) -> tuple[str, ...]:
        pred = tuple(f"pred{lead}_{axis}" for lead in self.intent_leads for axis in ("north", "east"))
        return HOSTILE_FEATURES + pred

    @functools.cached_property
    def size(self) -> int:
        return self.n_own + self.n_hostiles * len(self.slot_features)

    def names(self) -> list[str]:
        """One name per index, e.g. ``hostile2.rel_east``."""
        slots = [f"hostile{j}.{f}" for j in range(self.n_hostiles) for f in self.slot_features]
        return list(OWN_FEATURES) + slots

    def index(self, name: str) -> int:
        return self.names().index(name)

    def hostile_block(self, obs: np.ndarray) -> np.ndarray:
        """View ``obs[..., own:]`` as ``(..., n_hostiles, len(slot_features))``."""
        return obs[..., self.n_own :].reshape(*obs.shape[:-1], self.n_hostiles, len(self.slot_features))

    def to_dict(self) -> dict[str, object]:
        return {**dataclasses.asdict(self), "intent_leads": list(self.intent_leads), "names": self.names()}

    def encode(self, x: DecisionInput, *, heading_trig: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The flat observation ``(N, size)`` float32 of ``x``.

        ``heading_trig``, if given, must be ``(np.cos(x.heading_rad), np.sin(x.heading_rad))``
        as computed (the world passes those of its step's move, the same function on the same
        bits): they are not computed again.
        """
        f32 = np.float32
        n, k = x.n, x.k
        if k != self.n_hostiles:
            raise InputError(f"ObservationLayout.encode: {k} hostile slots, layout has {self.n_hostiles}")
        if scalar_path(n):
            return self._encode_one(x)
        obs = np.zeros((n, self.size), dtype=f32)  # unused slots stay zero
        pos, heading = x.pos_m, x.heading_rad
        cos_h, sin_h = (np.cos(heading), np.sin(heading)) if heading_trig is None else heading_trig
        # Each own feature computed in float64 as before (scratch rows reused across calls) and
        # rounded to float32 once where it is stored into its column of obs (out= casts as an
        # assignment does).
        own = obs[:, : self.n_own].T  # (n_own, n) view: own[i] is feature i of every row
        to_t, d_t, tmp, tmp2 = _own_scratch(n)
        to_n, to_e = to_t
        np.subtract(x.target_m.T, pos.T, out=to_t)
        np.square(to_n, out=d_t)  # x ** 2 is np.square(x)
        np.square(to_e, out=tmp)
        np.add(d_t, tmp, out=d_t)
        np.sqrt(d_t, out=d_t)
        inv_area = 1.0 / self.area_m
        np.multiply(pos, inv_area, out=obs[:, 0:2])
        np.multiply(x.speed_m_s, 1.0 / self.v_max_m_s, out=own[2])
        own[3] = cos_h
        own[4] = sin_h
        np.multiply(to_t, inv_area, out=own[5:7])
        np.multiply(d_t, inv_area, out=own[7])
        np.maximum(d_t, 1e-9, out=d_t)
        np.divide(1.0, d_t, out=d_t)  # inv_d
        np.multiply(to_n, cos_h, out=tmp)  # cos(bearing to target - heading)
        np.multiply(to_e, sin_h, out=tmp2)
        np.add(tmp, tmp2, out=tmp)
        np.multiply(tmp, d_t, out=own[8])
        np.multiply(to_e, cos_h, out=tmp)  # sin(bearing to target - heading)
        np.multiply(to_n, sin_h, out=tmp2)
        np.subtract(tmp, tmp2, out=tmp)
        np.multiply(tmp, d_t, out=own[9])
        np.multiply(x.attack_time_s, 1.0 / max(self.t_safe_s, 1e-9), out=own[10])
        np.multiply(x.t_s, 1.0 / self.time_limit_s, out=own[11])

        flat = np.flatnonzero(x.hostile_valid)  # only valid slots (a few percent) are touched
        if flat.size == 0:
            return obs
        wi = flat // k  # world-major: np.nonzero's order
        rel = np.take(x.hostile_pos_m.reshape(-1, 2), flat, axis=0)
        rel -= np.take(pos, wi, axis=0)
        rng_m = np.sqrt(rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1])
        # Nearest first within each world: sort by (world, range); np.flatnonzero gives ties in slot
        # order (lexsort is stable; with one world it is the stable argsort by range).
        order = np.lexsort((rng_m, wi))
        wi, flat, rel, rng_m = wi[order], flat[order], np.take(rel, order, axis=0), rng_m[order]
        slot = np.arange(wi.size) - np.searchsorted(wi, wi, side="left")
        inv_r = 1.0 / self.sensor_range_m
        # Each slot value computed in float64 and rounded to float32 once when stored.
        rows = np.empty((wi.size, len(self.slot_features)), dtype=f32)
        rows[:, 0] = 1.0
        np.multiply(rel, inv_r, out=rows[:, 1:3])
        # Velocities are scaled in float32, as the world stores them (bit-identical to its sensor).
        vel = np.take(x.hostile_vel_m_s.reshape(-1, 2), flat, axis=0).astype(f32)
        np.multiply(vel, f32(1.0 / self.hostile_speed_m_s), out=rows[:, 3:5])
        np.multiply(rng_m, inv_r, out=rows[:, 5])
        if self.intent_leads:
            leads, predicted = self._intent_predictions(x)
            ki = flat - wi * k
            for j, h in enumerate(leads):
                np.multiply(predicted[wi, ki, h] - pos[wi], inv_r, out=rows[:, 6 + 2 * j : 8 + 2 * j])
        self.hostile_block(obs)[wi, slot] = rows
        return obs

    def _encode_one(self, x: DecisionInput) -> np.ndarray:
        """:meth:`encode` of one row (live flight) on Python floats: the same operations in the same
        order, so the same bits (tests/test_one_world.py), without NumPy's per-call cost on
        arrays of one or two elements (a third of a live decision's time went there).

        Why the bits agree: +, -, *, / and sqrt are correctly rounded in Python as in NumPy; cos and
        sin are NumPy's own; a float32 product is the float64 product of the two float32 values (exact:
        24 + 24 bits) rounded once to float32 when stored, as NumPy's float32 multiply rounds it.
        """
        (pn, pe), (tn, te) = x.pos_m[0].tolist(), x.target_m[0].tolist()
        cos_h, sin_h = np.cos(x.heading_rad).tolist()[0], np.sin(x.heading_rad).tolist()[0]
        to_n, to_e = tn - pn, te - pe
        d_t = math.sqrt(to_n * to_n + to_e * to_e)
        inv_d = 1.0 / max(d_t, 1e-9)
        inv_area = 1.0 / self.area_m
        values = [
            pn * inv_area,
            pe * inv_area,
            x.speed_m_s.tolist()[0] * (1.0 / self.v_max_m_s),
            cos_h,
            sin_h,
            to_n * inv_area,
            to_e * inv_area,
            d_t * inv_area,
            (to_n * cos_h + to_e * sin_h) * inv_d,
            (to_e * cos_h - to_n * sin_h) * inv_d,
            x.attack_time_s.tolist()[0] * (1.0 / max(self.t_safe_s, 1e-9)),
            x.t_s.tolist()[0] * (1.0 / self.time_limit_s),
        ]
        width = len(self.slot_features)
        valid = [k for k, v in enumerate(x.hostile_valid[0].tolist()) if v]
        if valid:
            inv_r = 1.0 / self.sensor_range_m
            vel_scale = float(np.float32(1.0 / self.hostile_speed_m_s))
            pos, vel = x.hostile_pos_m[0].tolist(), x.hostile_vel_m_s[0].astype(np.float32).tolist()
            rel = {k: (pos[k][0] - pn, pos[k][1] - pe) for k in valid}
            rng = {k: math.sqrt(r[0] * r[0] + r[1] * r[1]) for k, r in rel.items()}
            leads: tuple[int, ...] = ()
            if self.intent_leads:
                leads, predicted_m = self._intent_predictions(x)
                predicted = predicted_m[0].tolist()
            for k in sorted(valid, key=rng.__getitem__):  # nearest first; sorted is stable: ties in slot order
                rn, re = rel[k]
                values += (1.0, rn * inv_r, re * inv_r, vel[k][0] * vel_scale, vel[k][1] * vel_scale, rng[k] * inv_r)
                for h in leads:
                    values += ((predicted[k][h][0] - pn) * inv_r, (predicted[k][h][1] - pe) * inv_r)
        values += [0.0] * ((self.n_hostiles - len(valid)) * width)
        return np.array([values], dtype=np.float32)

    def _intent_predictions(self, x: DecisionInput) -> tuple[tuple[int, ...], np.ndarray]:
        """The index in ``x.lead_s`` of each of this layout's intent leads, and ``x.predicted_m``;
        :class:`InputError` if ``x`` has no predictions or lacks a lead (both encode paths ask here)."""
        if x.predicted_m is None or x.lead_s is None:
            raise InputError("ObservationLayout.encode: this layout needs intent predictions (predicted_m)")
        return _lead_indices(self.intent_leads, self.dt_s, tuple(np.ravel(x.lead_s).tolist())), x.predicted_m


_SCRATCH: dict[tuple[int, int], np.ndarray] = {}
"""Float64 scratch rows of :meth:`ObservationLayout.encode`, per (thread, N): reused across calls."""


def _own_scratch(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Float64 scratch of length ``n`` for this thread (contents garbage): ``(2, n)`` rows and three rows."""
    key = (threading.get_ident(), n)
    buf = _SCRATCH.get(key)
    if buf is None:
        if len(_SCRATCH) >= 16:  # many sizes or threads: start again rather than grow
            _SCRATCH.clear()
        buf = _SCRATCH[key] = np.empty((5, n))
    return buf[0:2], buf[2], buf[3], buf[4]


@functools.lru_cache(maxsize=64)
def _lead_indices(leads: tuple[int, ...], dt_s: float, lead_s: tuple[float, ...]) -> tuple[int, ...]:
    """Index in ``lead_s`` of each of ``leads`` (decision steps of ``dt_s``), by ``np.isclose``'s rule;
    :class:`InputError` if one is missing. Cached: every decision asks for the same leads."""
    have = np.asarray(lead_s, dtype=float)
    out = []
    for lead in leads:
        want_s = lead * dt_s
        h = np.flatnonzero(np.abs(have - want_s) <= 1e-8 + 1e-5 * abs(want_s))
        if h.size != 1:
            raise InputError(f"ObservationLayout.encode: no prediction at lead {lead} (have {list(lead_s)})")
        out.append(int(h[0]))
    return tuple(out)
