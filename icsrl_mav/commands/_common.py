"""Helpers shared by the command modules (and ``sim_vehicle``'s command line).

The argument validators are argparse ``type=`` functions: a bad value ends the command before
any work with argparse's one-line error (``error: argument --seed: ...``) and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from icsrl_mav.errors import ConfigError


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON to ``path`` (creating folders) and say so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {path}")


def default(cls: type, name: str) -> Any:
    """The default of dataclass field ``name`` of ``cls`` (so CLI defaults are never copied)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
    raise KeyError(f"{cls.__name__} has no field {name!r} with a default")


def plural(n: int | None, word: str, words: str | None = None) -> str:
    """``1 exposure``, ``3 exposures``, ``0 exposures``; ``exposures unknown`` for None."""
    many = words or f"{word}s"
    if n is None:
        return f"{many} unknown"
    return f"{n} {word if n == 1 else many}"


def outcome_text(outcome: str | None) -> str:
    """``outcome: success``; ``outcome: none (no end reached)`` where the scenario did not end."""
    return f"outcome: {outcome}" if outcome is not None else "outcome: none (no end reached)"


def check_writable(path: Path | None, flag: str) -> None:
    """Fail before any work if ``path`` (an output file) cannot be written: its folder must exist
    (a typo is an error, not a new folder), and a probe file is created and removed there (the
    only check that holds for root, read-only mounts and pseudo file systems such as /proc)."""
    if path is None:
        return
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ConfigError(f"{flag} {path}: is a directory")
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{flag} {path}: cannot write under {folder} (not a folder)")
    if not folder.is_dir():
        raise ConfigError(f"{flag} {path}: folder {str(folder)!r} does not exist (it is not created)")
    try:
        _probe_writable(path, str(path))
    except argparse.ArgumentTypeError as exc:
        raise ConfigError(f"{flag} {exc}") from None


def add_method_arguments(parser: Any, default_method: str) -> None:
    """``--method NAME`` (any registered method) and ``--policy DIR`` (a learned method's checkpoint)."""
    from icsrl_mav.methods import METHODS

    parser.add_argument("--method", default=default_method, choices=list(METHODS), help="decision method")
    add_policy_argument(parser, "default: the method's shipped policy under policies/")


def add_policy_argument(parser: Any, default_text: str) -> None:
    """``--policy DIR`` (old spelling ``--checkpoint``): a learned method's policy folder, one made for
    that method (a folder made for another is refused, ``MethodSpec.unavailable``)."""
    parser.add_argument(
        "--policy",
        "--checkpoint",
        dest="policy",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"policy folder of a learned method, made for that method ({default_text})",
    )


# --- argument validators (argparse type=) -------------------------------------------------------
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
    """An integer >= 0 (seeds, counts)."""
    value = _number(text, int)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative (must be >= 0)")
    return value


def positive_int(text: str) -> int:
    value = _number(text, int)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be > 0")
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
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: folder {str(folder)!r} does not exist")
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
    """A folder to write into: an existing writable folder, or a new one (parents included) under
    the nearest existing folder, which must be writable."""
    path = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    existing = next(p for p in [path, *path.parents] if p.exists() or p == Path(p.anchor or "."))
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: {str(existing)!r} exists and is not a folder")
    _probe_writable(existing / ".icsrl-probe", text)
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
