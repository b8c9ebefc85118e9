"""The ``icsrl`` command line.

Each sub-command lives in its own module under ``icsrl_mav/commands/`` and provides
``register(subparsers)``, which adds its parser and sets ``func`` to a handler taking the
parsed ``argparse.Namespace`` and returning an exit code. Modules are discovered, so a new
command is a new file. Heavy imports (torch, pymavlink) belong inside the handlers.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from icsrl_mav import commands
from icsrl_mav.errors import IcsrlError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icsrl",
        description="ICS-RL UAV infiltration: evaluate, train and fly policies over MAVLink.",
    )
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        metavar="N",
        help="torch intra-op threads of this process and its workers (default 1: the learned policies are small, "
        "and more threads than free cores make each decision many times slower; icsrl train uses "
        "DQNConfig.torch_threads)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):  # shared helpers, not commands
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def set_torch_threads(n: int) -> None:
    """``n`` intra-op threads here and in worker processes started from here (through the environment,
    so torch is not imported just for this)."""
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(n)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.torch_threads < 1:
        parser.error(f"--torch-threads must be >= 1 (got {args.torch_threads})")
    set_torch_threads(args.torch_threads)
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
