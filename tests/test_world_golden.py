"""Golden trajectories: the world's public state, hashed step by step, must not change by accident.

Every scenario in ``SCENARIOS`` x seeds (0, 1, 2), plus three variants (``measure_all=True``,
``step_external`` with sub-stepping, ``substeps=2``), runs 16 worlds for 600 decision steps
under seeded random commands (uniform in +-a_max, +-w_max), resetting ended episodes each step.
After every step each public quantity (``pos``, ``h_pos``, ``meas_pos`` NaN included,
``observe()``, reward terms, ...) is hashed: the raw bytes, dtype and shape go into one running
sha256 per quantity, whose (truncated) digest is stored at steps 100, 200, ..., 600, and one short digest
of all quantities together is stored for every step. A mismatch therefore names the case, the
first step that differs and the quantities that differ by the next checkpoint.

The stored hashes are in ``tests/data/golden_world.json``. They pin floating-point results, so
they belong to one numpy build (the file records its version). A deliberate behaviour change
regenerates them, and the commit says why:

    .venv/bin/python tests/test_world_golden.py --regenerate
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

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

GOLDEN = Path(__file__).parent / "data" / "golden_world.json"
REGENERATE = "python tests/test_world_golden.py --regenerate"
N_WORLDS = 16
N_STEPS = 600
CHECKPOINT_EVERY = 100
SEEDS = (0, 1, 2)
CHECKPOINT_HEX = 12  # running digests truncated to 48 bits: ample against accidental equality
STEP_DIGEST_HEX = 4  # per-step digest of all quantities: 16 bits locate the first differing step
EXTERNAL_DT_S = 1.5  # step_external with 1.5 s: two hostile sub-steps of 0.75 s


def quantities(world: World, terms: RewardTerms) -> dict[str, np.ndarray]:
    """The public state hashed after every step, in a fixed order."""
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
"""The order in which :func:`quantities` returns them (and the golden file lists their digests)."""


def array_bytes(a: np.ndarray) -> bytes:
    a = np.ascontiguousarray(a)
    return f"{a.dtype.str}{a.shape}".encode() + a.tobytes()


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


def run_case(case: Case) -> dict[str, object]:
    """Run one case; per-quantity running digests at each checkpoint and one digest per step.

    Returns ``{"checkpoints": {"100": [digest per quantity, in QUANTITIES order], ...},
    "per_step": "<STEP_DIGEST_HEX hex digits per step, concatenated>"}``.
    """
    running = [hashlib.sha256() for _ in QUANTITIES]
    checkpoints: dict[str, list[str]] = {}
    per_step = []
    for step, (world, terms) in enumerate(drive(case), start=1):
        state = quantities(world, terms)
        if tuple(state) != QUANTITIES:
            raise AssertionError("quantities() must list exactly QUANTITIES, in order")
        combined = hashlib.sha256()
        for h, value in zip(running, state.values(), strict=True):
            raw = array_bytes(value)
            h.update(raw)
            combined.update(raw)
        per_step.append(combined.hexdigest()[:STEP_DIGEST_HEX])
        if step % CHECKPOINT_EVERY == 0:
            checkpoints[str(step)] = [h.hexdigest()[:CHECKPOINT_HEX] for h in running]
    return {"checkpoints": checkpoints, "per_step": "".join(per_step)}


def step_digests(record: dict[str, object]) -> Iterator[str]:
    text = str(record["per_step"])
    return (text[i : i + STEP_DIGEST_HEX] for i in range(0, len(text), STEP_DIGEST_HEX))


def describe_mismatch(name: str, expected: dict[str, object], actual: dict[str, object]) -> str | None:
    """None if the runs agree, else which step first differs and which quantities differ."""
    first = next(
        (i + 1 for i, (e, a) in enumerate(zip(step_digests(expected), step_digests(actual), strict=True)) if e != a),
        None,
    )
    exp_cp: dict[str, list[str]] = expected["checkpoints"]  # type: ignore[assignment]
    act_cp: dict[str, list[str]] = actual["checkpoints"]  # type: ignore[assignment]
    for step in sorted(exp_cp, key=int):
        differing = [q for q, e, a in zip(QUANTITIES, exp_cp[step], act_cp[step], strict=True) if e != a]
        if differing:
            where = f"step {first}" if first is not None else f"a step up to {step}"
            return (
                f"{name}: public state first differs at {where} of {N_STEPS}; "
                f"quantities differing by step {step}: {', '.join(differing)}"
            )
    if first is not None:
        return f"{name}: combined state differs at step {first} of {N_STEPS}"
    return None


def load_golden() -> dict[str, object]:
    return json.loads(GOLDEN.read_text())


CASES = cases()


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_world_matches_golden_trajectory(case: Case) -> None:
    golden = load_golden()
    expected = golden["cases"].get(case.name)  # type: ignore[union-attr]
    assert expected is not None, f"no golden hashes for {case.name}; regenerate with `{REGENERATE}`"
    message = describe_mismatch(case.name, expected, run_case(case))
    if message is not None:
        note = ""
        if golden.get("numpy") != np.__version__:
            note = f" (golden made with numpy {golden.get('numpy')}, this is {np.__version__})"
        pytest.fail(f"{message}{note}. If the change is deliberate, regenerate with `{REGENERATE}`")


def test_golden_file_covers_exactly_the_cases_and_quantities() -> None:
    golden = load_golden()
    assert sorted(golden["cases"]) == sorted(c.name for c in CASES)  # type: ignore[arg-type]
    assert tuple(golden["quantities"]) == QUANTITIES  # type: ignore[arg-type]


def test_golden_runs_exercise_every_hostile_mode_and_episode_end() -> None:
    """The golden runs are not vacuous: hostiles intercept and search, episodes end in several ways."""
    modes, outcomes = set(), set()
    for world, _ in drive(CASES[0]):
        modes.update(world.h_mode.ravel().tolist())
        outcomes.update(world.outcome[world.done].tolist())
    assert modes == {PATROL, INTERCEPT, SEARCH}
    assert {SUCCESS, SHOT_DOWN, OUT_OF_AREA} <= outcomes


def test_a_changed_quantity_is_reported_with_its_step() -> None:
    expected = run_case(CASES[0])
    actual = json.loads(json.dumps(expected))
    digests = list(step_digests(actual))
    digests[341] = "0" * STEP_DIGEST_HEX if digests[341] != "0" * STEP_DIGEST_HEX else "f" * STEP_DIGEST_HEX
    actual["per_step"] = "".join(digests)
    for step in ("400", "500", "600"):
        actual["checkpoints"][step][QUANTITIES.index("h_pos")] = "0" * CHECKPOINT_HEX
    message = describe_mismatch("x", expected, actual)
    assert message is not None
    assert "step 342 of 600" in message and "by step 400: h_pos" in message


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def regenerate(progress: Callable[[str], None] = print) -> None:
    out: dict[str, object] = {
        "about": "Golden world trajectories for tests/test_world_golden.py (see its docstring).",
        "regenerate": REGENERATE,
        "generated_at_commit": git_commit(),
        "numpy": np.__version__,
        "n_worlds": N_WORLDS,
        "n_steps": N_STEPS,
        "quantities": list(QUANTITIES),
        "cases": {},
    }
    for case in CASES:
        progress(case.name)
        out["cases"][case.name] = run_case(case)  # type: ignore[index]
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
