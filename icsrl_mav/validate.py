"""Argument validators (argparse ``type=`` functions) that know no command: numbers in ranges,
files to read and write, the signing key file.

Both command lines use them: ``icsrl`` (through :mod:`icsrl_mav.commands._common`, which adds the
validators that know the ground station: connection strings, broker URLs, seeds) and the
vehicle's ``python -m sim_vehicle`` / ``icsrl sim`` (:mod:`sim_vehicle.cli`), so the vehicle does
not import the command line. A bad value ends the command before any work with argparse's one-line
error (``error: argument --seed: ...``) and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from icsrl_mav.errors import ConfigError


def _number(text: str, kind: type) -> Any:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def int_in(low: int, high: int) -> Callable[[str], int]:
    """An integer in ``low..high`` (both included)."""

    def parse(text: str) -> int:
        value = _number(text, int)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is outside {low}..{high}")
        return value

    parse.__name__ = f"integer in {low}..{high}"
    return parse


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (an index, a count that may be zero)."""
    value = _number(text, int)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative (must be >= 0)")
    return value


def positive_int(text: str) -> int:
    """A count: an integer >= 1."""
    value = _number(text, int)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def finite_float(text: str) -> float:
    """Any finite number (no nan, inf)."""
    return float(_number(text, float))


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _number(text, float)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value:g} must be > 0")
    return float(value)


def float_in(low: float, high: float, *, low_open: bool = False) -> Callable[[str], float]:
    """A finite number in ``[low, high]`` (``(low, high]`` with ``low_open``)."""

    def parse(text: str) -> float:
        value = float(_number(text, float))
        if value > high or value < low or (low_open and value == low):
            raise argparse.ArgumentTypeError(f"{value:g} is outside {'(' if low_open else '['}{low:g}, {high:g}]")
        return value

    parse.__name__ = f"number in [{low:g}, {high:g}]"
    return parse


def output_file(text: str) -> Path:
    """A file to write: not a folder, in an existing folder that we may write to (nothing is
    created here, so a typo in the folder is an error, not a new folder)."""
    path = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a folder, expected a file")
    folder = path.parent
    if folder.exists() and not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: cannot write under {str(folder)!r} (not a folder)")
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: folder {str(folder)!r} does not exist (it is not created)")
    _probe_writable(path, text)
    return path


def _probe_writable(path: Path, text: str) -> None:
    """Open ``path`` for appending (it exists) or create and remove a scratch file beside it: the
    only check that also holds for root, read-only mounts and pseudo file systems."""
    try:
        if path.exists():
            with path.open("ab"):
                pass
        else:
            with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".icsrl-probe-"):
                pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: cannot write there ({exc.strerror or exc})") from None


def output_dir(text: str) -> Path:
    """A folder to write into: an existing folder we may write to, or a new one whose parent exists
    and may be written to (only the last part is created, later, by the command: a typo in the
    parent is an error, not a tree of new folders)."""
    path = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    if path.exists():
        if not path.is_dir():
            raise argparse.ArgumentTypeError(f"{text}: exists and is not a folder")
        _probe_writable(path / ".icsrl-probe", text)
        return path
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: {str(parent)!r} exists and is not a folder")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: folder {str(parent)!r} does not exist (it is not created)")
    _probe_writable(path, text)
    return path


def input_file(text: str) -> Path:
    """An existing, readable file."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    if not os.access(path, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text}: not readable")
    return path


def signing_key_file(text: str) -> bytes:
    """A MAVLink 2 signing key file (32 bytes as 64 hex digits) -> the key."""
    from icsrl_mav.link.signing_key import read_signing_key

    try:
        return read_signing_key(input_file(text))
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
