"""Golden trajectories: the world's public state must not change by accident, on any x86-64 CPU.

Every scenario in ``SCENARIOS`` x seeds (0, 1, 2), plus three variants (``measure_all=True``,
``step_external`` with sub-stepping, ``substeps=2``), runs 16 worlds for 600 decision steps
under seeded random commands (uniform in +-a_max, +-w_max), resetting ended episodes each step.

What is compared, and how exactly:

- **Exactly, every step**: what does not depend on the CPU: hostile modes, visibility,
  outcomes, step counts, exposure counts and where each continuous quantity is NaN. Their
  bytes go into one running sha256 per quantity (truncated digests stored at steps 100, 200,
  ..., 600) and one short digest of all of them per step, so a mismatch names the first step
  that differs and the quantities that differ by the next checkpoint.
- **Within** ``TOLERANCE`` (1e-5 in each quantity's own unit: m, s, rad, m/s, reward), at steps
  100, ..., 600: every continuous quantity (positions, headings, speeds, times, reward terms,
  ``observe()``, ...). NumPy's SIMD kernels for transcendental functions differ between CPUs
  in the last bits (float32 ``arctan2`` with and without AVX-512 differs by an ulp of about
  2.4e-7 rad; perturbing every ``sin``/``cos``/``arctan2``/``exp``/... result of the world by
  one ulp moves positions by at most about 1e-11 m over 600 steps). Each quantity is stored as
  ``N_PROJECTIONS`` fixed random projections ``sum_i w_i x_i`` (``w_i`` uniform in [-1, 1],
  seeded by the quantity's name, summed with ``math.fsum``); a run passes when every
  projection is within ``TOLERANCE * sum_i |w_i|`` of the stored one, which holds whenever
  every element is within ``TOLERANCE`` of the stored run's. A real change of behaviour moves
  them by far more (``test_a_small_change_of_behaviour_fails``).

``test_the_comparison_tolerates_last_bit_differences`` runs a case with every transcendental
result of the world moved by one ulp (what another CPU's kernels do) and requires it to pass.
CI also runs this module a second time with NumPy's dispatch narrowed
(``NPY_DISABLE_CPU_FEATURES``, ``scripts/test.sh``).

The stored values are in ``tests/data/golden_world.json``. A deliberate behaviour change
regenerates them, and the commit says why:

    .venv/bin/python tests/test_world_golden.py --regenerate
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import re
import subprocess
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

import icsrl_mav.observation
import icsrl_mav.world.core
import icsrl_mav.world.hostiles
import icsrl_mav.world.kinematics
import icsrl_mav.world.scoring
import icsrl_mav.world.sensing
import icsrl_mav.world.spawn
import icsrl_mav.world.target
from icsrl_mav.scenario import SCENARIOS, ScenarioConfig
from icsrl_mav.world import (
    INTERCEPT,
    OUT_OF_AREA,
    PATROL,
    SEARCH,
    SHOT_DOWN,
    SUCCESS,
    RewardTerms,
    World,
    step_friendly,
)

pytestmark = pytest.mark.cpu_sensitive

GOLDEN = Path(__file__).parent / "data" / "golden_world.json"
REGENERATE = "python tests/test_world_golden.py --regenerate"
N_WORLDS = 16
N_STEPS = 600
CHECKPOINT_EVERY = 100
SEEDS = (0, 1, 2)
CHECKPOINT_HEX = 12  # running digests truncated to 48 bits: ample against accidental equality
STEP_DIGEST_HEX = 4  # per-step digest of the exact quantities: 16 bits locate the first differing step
EXTERNAL_DT_S = 1.5  # step_external with 1.5 s: two hostile sub-steps of 0.75 s
TOLERANCE = 1e-5  # per element, in the quantity's own unit; what another CPU moves is below 3e-7
N_PROJECTIONS = 4


def quantities(world: World, terms: RewardTerms) -> dict[str, np.ndarray]:
    """The public state after every step, in a fixed order."""
    return {
        "pos": world.pos,
        "speed": world.speed,
        "heading": world.heading,
        "target": world.target,
        "centre": world.centre,
        "h_pos": world.h_pos,
        "h_heading": world.h_heading,
        "h_mode": world.h_mode,
        "h_waypoints": world.h_waypoints,
        "hostile_velocity": world.hostile_velocity(),
        "meas_pos": world.meas_pos,
        "meas_vel": world.meas_vel,
        "visible": world.visible,
        "outcome": world.outcome,
        "t_s": world.t_s,
        "steps": world.steps,
        "attack_time_s": world.attack_time_s,
        "exposure_events": world.exposure_events,
        "exposure_time_s": world.exposure_time_s,
        "path_length_m": world.path_length_m,
        "terms": np.stack([terms.progress_m, terms.goal, terms.threat, terms.out, terms.fail]),
        "observe": world.observe(),
    }


QUANTITIES = (
    "pos",
    "speed",
    "heading",
    "target",
    "centre",
    "h_pos",
    "h_heading",
    "h_mode",
    "h_waypoints",
    "hostile_velocity",
    "meas_pos",
    "meas_vel",
    "visible",
    "outcome",
    "t_s",
    "steps",
    "attack_time_s",
    "exposure_events",
    "exposure_time_s",
    "path_length_m",
    "terms",
    "observe",
)
"""The order in which :func:`quantities` returns them."""
EXACT = ("h_mode", "visible", "outcome", "steps", "exposure_events")
"""Integer and boolean quantities: the same bits on every CPU."""
CONTINUOUS = tuple(q for q in QUANTITIES if q not in EXACT)
"""Floating-point quantities: compared within TOLERANCE; where each is NaN is compared exactly."""
EXACT_KEYS = (*EXACT, *(f"isnan({q})" for q in CONTINUOUS))
"""The exactly compared items, in the order the golden file lists their digests."""


def array_bytes(a: np.ndarray) -> bytes:
    a = np.ascontiguousarray(a)
    return f"{a.dtype.str}{a.shape}".encode() + a.tobytes()


def exact_items(state: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The exactly compared arrays of one step, in EXACT_KEYS order."""
    for q in EXACT:
        if state[q].dtype.kind == "f":
            raise AssertionError(f"{q} is listed as exact but is floating point")
    return [state[q] for q in EXACT] + [np.isnan(state[q]) for q in CONTINUOUS]


def projection_weights(name: str, size: int) -> np.ndarray:
    """Fixed weights for one quantity: uniform in [-1, 1] (exact on every CPU), seeded by its name."""
    rng = np.random.default_rng([zlib.crc32(name.encode()), size])
    return rng.uniform(-1.0, 1.0, (N_PROJECTIONS, size))


def projections(name: str, value: np.ndarray) -> list[float]:
    """``N_PROJECTIONS`` weighted sums of the (NaN -> 0) elements, each correctly rounded (fsum)."""
    x = np.nan_to_num(np.asarray(value, dtype=np.float64).ravel(), nan=0.0)
    return [math.fsum((w * x).tolist()) for w in projection_weights(name, x.size)]


def projection_bound(name: str, size: int) -> list[float]:
    """How far each projection may move when every element moves by at most TOLERANCE."""
    return [TOLERANCE * float(np.abs(w).sum()) for w in projection_weights(name, size)]


@dataclass(frozen=True)
class Case:
    """One golden run: a scenario, a seed and how the friendly is moved."""

    name: str
    config: ScenarioConfig
    seed: int
    measure_all: bool = False
    external: bool = False


def cases() -> list[Case]:
    out = [Case(f"{name}-seed{seed}", config, seed) for name, config in SCENARIOS.items() for seed in SEEDS]
    out.append(Case("static-seed0-measure_all", SCENARIOS["static"], 0, measure_all=True))
    out.append(Case("dynamic-seed0-step_external", SCENARIOS["dynamic"], 0, external=True))
    out.append(Case("contested-seed0-substeps2", SCENARIOS["contested"].replace(substeps=2), 0))
    return out


def drive(case: Case) -> Iterator[tuple[World, RewardTerms]]:
    """Step the case's worlds N_STEPS times; yield after each step, reset ended episodes after."""
    c = case.config
    world = World(c, N_WORLDS, seed=case.seed, measure_all=case.measure_all)
    rng = np.random.default_rng(1000 + case.seed)
    limits = np.array([c.a_max_m_s2, c.w_max_rad_s])
    for _ in range(N_STEPS):
        commands = rng.uniform(-1.0, 1.0, (N_WORLDS, 2)) * limits
        if case.external:
            pos, speed, heading = step_friendly(
                c, world.pos, world.speed, world.heading, commands[:, 0], commands[:, 1], EXTERNAL_DT_S
            )
            terms = world.step_external(pos, speed, heading, EXTERNAL_DT_S)
        else:
            terms = world.step(commands)
        yield world, terms
        world.reset(world.done)


def run_case(case: Case) -> dict[str, Any]:
    """Run one case: exact digests and continuous projections at each checkpoint, one exact digest per step.

    Returns ``{"checkpoints": {"100": {"exact": [digest per EXACT_KEYS item], "continuous":
    {quantity: [projection, ...]}}, ...}, "sizes": {quantity: element count}, "per_step": "<hex>"}``.
    """
    running = [hashlib.sha256() for _ in EXACT_KEYS]
    checkpoints: dict[str, dict[str, Any]] = {}
    sizes: dict[str, int] = {}
    per_step = []
    for step, (world, terms) in enumerate(drive(case), start=1):
        state = quantities(world, terms)
        if tuple(state) != QUANTITIES:
            raise AssertionError("quantities() must list exactly QUANTITIES, in order")
        combined = hashlib.sha256()
        for h, value in zip(running, exact_items(state), strict=True):
            raw = array_bytes(value)
            h.update(raw)
            combined.update(raw)
        per_step.append(combined.hexdigest()[:STEP_DIGEST_HEX])
        if step % CHECKPOINT_EVERY == 0:
            checkpoints[str(step)] = {
                "exact": [h.hexdigest()[:CHECKPOINT_HEX] for h in running],
                "continuous": {q: projections(q, state[q]) for q in CONTINUOUS},
            }
            sizes = {q: int(np.size(state[q])) for q in CONTINUOUS}
    return {"checkpoints": checkpoints, "sizes": sizes, "per_step": "".join(per_step)}


def step_digests(record: dict[str, Any]) -> Iterator[str]:
    text = str(record["per_step"])
    return (text[i : i + STEP_DIGEST_HEX] for i in range(0, len(text), STEP_DIGEST_HEX))


def describe_mismatch(name: str, expected: dict[str, Any], actual: dict[str, Any]) -> str | None:
    """None if the runs agree (exact items equal, continuous ones within TOLERANCE), else what differs first."""
    first = next(
        (i + 1 for i, (e, a) in enumerate(zip(step_digests(expected), step_digests(actual), strict=True)) if e != a),
        None,
    )
    if expected["sizes"] != actual["sizes"]:
        return f"{name}: quantity sizes differ: {expected['sizes']} != {actual['sizes']}"
    for step in sorted(expected["checkpoints"], key=int):
        exp_cp, act_cp = expected["checkpoints"][step], actual["checkpoints"][step]
        differing = [k for k, e, a in zip(EXACT_KEYS, exp_cp["exact"], act_cp["exact"], strict=True) if e != a]
        if differing:
            where = f"step {first}" if first is not None else f"a step up to {step}"
            return (
                f"{name}: exact state first differs at {where} of {N_STEPS}; "
                f"differing by step {step}: {', '.join(differing)}"
            )
        beyond = []
        for q in CONTINUOUS:
            bounds = projection_bound(q, expected["sizes"][q])
            moved = [abs(a - e) for e, a in zip(exp_cp["continuous"][q], act_cp["continuous"][q], strict=True)]
            if any(m > b for m, b in zip(moved, bounds, strict=True)):
                # max |sum w_i d_i| / sum |w_i| is a lower bound on the largest element's deviation
                at_least = max(m / b * TOLERANCE for m, b in zip(moved, bounds, strict=True))
                beyond.append(f"{q} (some element off by at least {at_least:.2g})")
        if beyond:
            return f"{name}: at step {step} of {N_STEPS} beyond the tolerance {TOLERANCE:g}: {', '.join(beyond)}" + (
                f"; the exact state first differs at step {first}" if first is not None else ""
            )
    if first is not None:
        return f"{name}: exact state differs at step {first} of {N_STEPS}"
    return None


def load_golden() -> dict[str, Any]:
    return json.loads(GOLDEN.read_text())


CASES = cases()
WORLD_MODULES: tuple[ModuleType, ...] = (
    icsrl_mav.world.core,
    icsrl_mav.world.hostiles,
    icsrl_mav.world.kinematics,
    icsrl_mav.world.scoring,
    icsrl_mav.world.sensing,
    icsrl_mav.world.spawn,
    icsrl_mav.world.target,
    icsrl_mav.observation,
)
TRANSCENDENTAL = ("sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "hypot", "exp", "expm1", "log", "log1p")


class _OneUlpNumpy:
    """``numpy`` with every transcendental result moved by one ulp at random: what another CPU's
    SIMD kernels may do (seeded; everything else is numpy itself)."""

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def __getattr__(self, name: str) -> Any:
        attr = getattr(np, name)
        if name not in TRANSCENDENTAL:
            return attr

        def moved(*args: Any, **kwargs: Any) -> Any:
            result = attr(*args, **kwargs)
            arr = np.asarray(result)
            if arr.dtype.kind != "f" or arr.size == 0:
                return result
            toward = np.where(self._rng.random(arr.shape) < 0.5, np.inf, -np.inf).astype(arr.dtype)
            new = np.where(self._rng.random(arr.shape) < 0.5, np.nextafter(arr, toward), arr)
            if isinstance(result, np.ndarray):
                result[...] = new
                return result
            return new.astype(arr.dtype)[()]

        return moved


@contextlib.contextmanager
def one_ulp_transcendentals(seed: int) -> Iterator[None]:
    saved = [m.np for m in WORLD_MODULES]  # type: ignore[attr-defined]
    for m in WORLD_MODULES:
        m.np = _OneUlpNumpy(seed)  # type: ignore[attr-defined]
    try:
        yield
    finally:
        for m, np_module in zip(WORLD_MODULES, saved, strict=True):
            m.np = np_module  # type: ignore[attr-defined]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_world_matches_golden_trajectory(case: Case) -> None:
    golden = load_golden()
    expected = golden["cases"].get(case.name)
    assert expected is not None, f"no golden values for {case.name}; regenerate with `{REGENERATE}`"
    message = describe_mismatch(case.name, expected, run_case(case))
    if message is not None:
        pytest.fail(f"{message}. If the change is deliberate, regenerate with `{REGENERATE}`")


def test_golden_file_covers_exactly_the_cases_and_quantities() -> None:
    golden = load_golden()
    assert sorted(golden["cases"]) == sorted(c.name for c in CASES)
    assert tuple(golden["exact"]) == EXACT_KEYS
    assert tuple(golden["continuous"]) == CONTINUOUS
    assert golden["tolerance"] == TOLERANCE


def test_golden_runs_exercise_every_hostile_mode_and_episode_end() -> None:
    """The golden runs are not vacuous: hostiles intercept and search, episodes end in several ways."""
    modes, outcomes = set(), set()
    for world, _ in drive(CASES[0]):
        modes.update(world.h_mode.ravel().tolist())
        outcomes.update(world.outcome[world.done].tolist())
    assert modes == {PATROL, INTERCEPT, SEARCH}
    assert {SUCCESS, SHOT_DOWN, OUT_OF_AREA} <= outcomes


@pytest.mark.parametrize("case", [CASES[0], CASES[-1]], ids=[CASES[0].name, CASES[-1].name])
def test_the_comparison_tolerates_last_bit_differences(case: Case) -> None:
    """One ulp on every transcendental result changes bits (the old bit-for-bit check failed) but
    stays within the tolerance and changes no exact item."""
    expected = load_golden()["cases"][case.name]
    with one_ulp_transcendentals(seed=3):
        moved = run_case(case)
    assert moved["checkpoints"]["600"]["continuous"] != expected["checkpoints"]["600"]["continuous"]
    assert describe_mismatch(case.name, expected, moved) is None


def test_a_small_change_of_behaviour_fails() -> None:
    """A hostile 0.01 m/s faster (0.03% of its speed) is caught, and named, although no exact item may change."""
    case = CASES[0]
    faster = Case(case.name, case.config.replace(hostile_speed_m_s=case.config.hostile_speed_m_s + 0.01), case.seed)
    message = describe_mismatch(case.name, load_golden()["cases"][case.name], run_case(faster))
    assert message is not None and "h_pos" in message, message


def test_a_changed_exact_item_is_reported_with_its_step() -> None:
    expected = run_case(CASES[0])
    actual = json.loads(json.dumps(expected))
    digests = list(step_digests(actual))
    digests[341] = "0" * STEP_DIGEST_HEX if digests[341] != "0" * STEP_DIGEST_HEX else "f" * STEP_DIGEST_HEX
    actual["per_step"] = "".join(digests)
    for step in ("400", "500", "600"):
        actual["checkpoints"][step]["exact"][EXACT_KEYS.index("h_mode")] = "0" * CHECKPOINT_HEX
    message = describe_mismatch("x", expected, actual)
    assert message is not None
    assert "step 342 of 600" in message and "by step 400: h_mode" in message


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def regenerate(progress: Callable[[str], None] = print) -> None:
    out: dict[str, Any] = {
        "about": "Golden world trajectories for tests/test_world_golden.py (see its docstring).",
        "regenerate": REGENERATE,
        "generated_at_commit": git_commit(),
        "numpy": np.__version__,
        "n_worlds": N_WORLDS,
        "n_steps": N_STEPS,
        "tolerance": TOLERANCE,
        "exact": list(EXACT_KEYS),
        "continuous": list(CONTINUOUS),
        "cases": {},
    }
    for case in CASES:
        progress(case.name)
        out["cases"][case.name] = run_case(case)
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(out, indent=1)
    text = re.sub(r"\[\s+([^\[\]]*?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text)
    GOLDEN.write_text(text + "\n")
    progress(f"wrote {GOLDEN}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--regenerate", action="store_true", help="rewrite tests/data/golden_world.json")
    if parser.parse_args().regenerate:
        regenerate()
    else:
        parser.print_help()
