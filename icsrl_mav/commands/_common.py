"""Helpers shared by the command modules."""

from __future__ import annotations

import dataclasses
import json
import os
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


def check_writable(path: Path | None, flag: str) -> None:
    """Fail before any work if ``path`` (an output file) cannot be written."""
    if path is None:
        return
    folder = path.parent if str(path.parent) else Path(".")
    existing = next((p for p in [folder, *folder.parents] if p.exists()), Path("."))
    if path.is_dir():
        raise ConfigError(f"{flag} {path}: is a directory")
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {path}: cannot write under {existing}")


def add_method_arguments(parser: Any, default_method: str) -> None:
    """``--method NAME`` (any registered method) and ``--policy DIR`` (a learned method's checkpoint)."""
    from icsrl_mav.methods import METHODS

    parser.add_argument(
        "--method",
        default=default_method,
        choices=list(METHODS),
        help="decision method (default: %(default)s, the shipped ICS-RL policy)",
    )
    parser.add_argument(
        "--policy", type=Path, default=None, metavar="DIR", help="checkpoint folder of a learned method"
    )
