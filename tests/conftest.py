"""Shared pytest set-up: slow tests run only with --runslow; the header names NumPy's SIMD dispatch;
every temporary file of the run stays in pytest's own temporary folder."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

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


@pytest.fixture(scope="session", autouse=True)
def private_temp_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The run's own temporary folder as ``TMPDIR`` (and ``tempfile``'s default): what the code and
    the programs the tests start (mavsdk_server, MAVProxy, Ray workers, ...) put in "the temporary
    folder" lands in pytest's temporary tree, not in the machine's ``/tmp``."""
    folder = tmp_path_factory.mktemp("tmp")
    saved_env, saved_default = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"], tempfile.tempdir = str(folder), None
    try:
        yield folder
    finally:
        tempfile.tempdir = saved_default
        if saved_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved_env


@pytest.fixture(scope="module")
def broker() -> Iterator[Any]:
    """A real Mosquitto broker for a test module (``tests/mosquitto.py``); skips where it is missing."""
    from mosquitto import Mosquitto, mosquitto_binary

    if mosquitto_binary() is None:
        pytest.skip("mosquitto is not installed and could not be (scripts/setup.sh installs Debian's as root)")
    with Mosquitto() as b:
        yield b


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip_slow = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)
