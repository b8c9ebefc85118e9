"""The ``icsrl`` command line.

Each sub-command lives in its own module under ``icsrl_mav/commands/`` and provides
``register(subparsers)``, which adds its parser and sets ``func`` to a handler taking the
parsed ``argparse.Namespace`` and returning an exit code. Modules are discovered, so a new
command is a new file. Heavy imports (torch, pymavlink) belong inside the handlers.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from icsrl_mav import commands
from icsrl_mav.errors import IcsrlError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icsrl",
        description="ICS-RL UAV infiltration: evaluate, train and fly policies over MAVLink.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):  # shared helpers, not commands
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except IcsrlError as exc:
        print(f"icsrl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"icsrl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
