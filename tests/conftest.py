"""Shared pytest options: slow tests run only with --runslow; the header names NumPy's SIMD dispatch."""

from __future__ import annotations

import os

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", default=False, help="also run tests marked slow")


def pytest_report_header(config: pytest.Config) -> str:
    """Which SIMD kernels NumPy (and torch) run: results marked ``cpu_sensitive`` may depend on it."""
    from numpy._core import _multiarray_umath as umath

    enabled = [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]
    narrowed = os.environ.get("NPY_DISABLE_CPU_FEATURES", "")
    torch_level = os.environ.get("ATEN_CPU_CAPABILITY", "")
    return (
        f"numpy dispatch: baseline {' '.join(umath.__cpu_baseline__)}, found {' '.join(enabled) or 'nothing more'}"
        + (f"; disabled by NPY_DISABLE_CPU_FEATURES: {narrowed}" if narrowed else "")
        + (f"; torch ATEN_CPU_CAPABILITY={torch_level}" if torch_level else "")
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip_slow = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)
