"""Reproduction across machines, against the committed report (``docs/results/results.json``).

What a seed reproduces:

- **The same machine**: everything, bit for bit (every episode's return, every decision): the
  report run twice, through Ray or locally, gives the same files (``tests/test_ray.py``), and
  evaluation is deterministic for a seed (``tests/test_env.py``, ``tests/test_report.py``).
- **Another x86-64 CPU**: NumPy's, torch's and ONNX Runtime's SIMD kernels differ between CPUs
  in the last bits, and a learned policy's choice flips where two actions' values are that close,
  so a few episodes fly another path; most of them still end the same way. The committed figures
  hold within ``SUCCESS_TOLERANCE`` successful episodes and ``EXPOSURE_TOLERANCE`` exposure events
  of each 1000-episode cell (docs/results.md says so). Measured on an AMD EPYC without AVX-512
  (the report was made on a CPU with it), for ics, ca and ddqn on all three scenarios and gt on
  ``static``, with NumPy's and torch's AVX2 kernels and again without them (the same numbers
  both times): 6 of the 10 cells equal episode for episode (every return), the other 4 with 8-91
  episodes on another path but at most 1 successful episode and 4 exposure events apart (ics
  ``static``, the one-step policy shipped before 2026-12-25: 959 against 958 successes, 113
  against 115 exposure events). The committed report is now this CPU's (an EPYC without AVX-512).

This test re-runs one cell of the report in full, ICS-RL on ``static`` (1000 episodes, seed 0:
the product's method, on a cell that differs between CPUs), whatever SIMD level it runs on;
``scripts/test.sh`` runs it a second time with the dispatch narrowed.
"""

from __future__ import annotations

import json

import pytest

from icsrl_mav.methods import REPO_ROOT
from icsrl_mav.report.run import evaluate_batches
from icsrl_mav.scenario import get_scenario

pytestmark = pytest.mark.cpu_sensitive

COMMITTED = REPO_ROOT / "docs" / "results" / "results.json"
SUCCESS_TOLERANCE = 5
"""Successful episodes of 1000 (0.5 points of SR) another CPU may differ by."""
EXPOSURE_TOLERANCE = 15
"""Exposure events of 1000 episodes (AEC +- 0.015) another CPU may differ by."""
CELL = ("static", "ics")


def test_the_committed_report_cell_reproduces_within_the_stated_tolerance() -> None:
    report = json.loads(COMMITTED.read_text())
    scenario, method = CELL
    committed = report["scenarios"][scenario][method]
    episodes, seed = report["episodes"], report["seed"]
    digest = get_scenario(scenario).digest()
    assert digest == committed["scenario_digest"], "the scenario changed since the report: regenerate it"
    result, _ = evaluate_batches(method, get_scenario(scenario), episodes, seed, progress=False)
    summary = result.summary()
    successes = round(summary["success_rate"] * episodes)
    exposures = round(summary["aec"] * episodes)
    committed_successes = round(committed["success_rate"] * episodes)
    committed_exposures = round(committed["aec"] * episodes)
    assert abs(successes - committed_successes) <= SUCCESS_TOLERANCE, (
        f"{method} on {scenario}: {successes} of {episodes} episodes succeeded here, {committed_successes} in "
        f"{COMMITTED.name} (tolerance {SUCCESS_TOLERANCE})"
    )
    assert abs(exposures - committed_exposures) <= EXPOSURE_TOLERANCE, (
        f"{method} on {scenario}: {exposures} exposure events here, {committed_exposures} in {COMMITTED.name} "
        f"(tolerance {EXPOSURE_TOLERANCE})"
    )
