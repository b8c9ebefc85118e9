"""The ``icsrl`` command line.

Each sub-command lives in its own module under ``icsrl_mav/commands/`` and provides
``register(subparsers)``, which adds its parser and sets ``func`` to a handler taking the
parsed ``argparse.Namespace`` and returning an exit code. Modules are discovered, so a new
command is a new file. Heavy imports (torch, pymavlink) belong inside the handlers.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import pkgutil
import sys
from typing import Any

from icsrl_mav import commands
from icsrl_mav.commands._common import positive_int
from icsrl_mav.errors import (
    EXIT_BAD_ARGS,
    EXIT_LINK_LOST,
    EXIT_MISSION_FAILED,
    IcsrlError,
    LinkLost,
    LinkUnavailable,
    MissionNotFlown,
)

EXIT_CODES: tuple[tuple[type[IcsrlError], int, str], ...] = (
    (MissionNotFlown, EXIT_MISSION_FAILED, "mission not flown"),
    (LinkLost, EXIT_LINK_LOST, "link lost"),
    (LinkUnavailable, EXIT_LINK_LOST, "error"),
    (IcsrlError, EXIT_BAD_ARGS, "error"),
)
"""An error a command raises -> (exit code, the word before its message: ``icsrl fly: link lost:
...``); the first row whose type the error is an instance of decides."""
EXIT_INTERRUPTED = 130


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` shows each option's default, unless its help already says it (or there is none
    worth saying: a flag, an unset optional value)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """Every ``icsrl`` parser: defaults shown in ``--help``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


TORCH_THREADS_HELP = (
    "torch intra-op threads of this process and its workers (the learned policies are small, and more threads "
    "than free cores make each decision many times slower; icsrl train uses DQNConfig.torch_threads)"
)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="icsrl",
        description="ICS-RL UAV infiltration: evaluate, train and fly policies over MAVLink.",
    )
    parser.add_argument("--torch-threads", type=positive_int, default=1, metavar="N", help=TORCH_THREADS_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=Parser)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):  # shared helpers, not commands
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    for name, command in sub.choices.items():
        # The same flag after the command (icsrl evaluate --torch-threads 2); --threads: its old spelling
        # in train-intent and evaluate-intent.
        flags = ["--torch-threads", *(["--threads"] if name in ("train-intent", "evaluate-intent") else [])]
        command.add_argument(
            *flags,
            dest="torch_threads",
            type=positive_int,
            default=argparse.SUPPRESS,
            metavar="N",
            help="as icsrl --torch-threads N, given after the command (default: 1)",
        )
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
    set_torch_threads(args.torch_threads)
    # A line said is a line seen, also through a pipe (`icsrl fly | tee`, a supervisor reading fly's
    # progress to act on it): stdout is otherwise block-buffered when it is not a terminal.
    if isinstance(sys.stdout, io.TextIOWrapper):
        sys.stdout.reconfigure(line_buffering=True)
    try:
        return int(args.func(args) or 0)
    except IcsrlError as exc:
        code, label = exit_code(exc)
        print(f"icsrl {args.command}: {label}: {exc}", file=sys.stderr)
        return code
    except KeyboardInterrupt:
        print(f"icsrl {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def exit_code(exc: IcsrlError) -> tuple[int, str]:
    """(exit code, label) of ``exc`` from :data:`EXIT_CODES`."""
    return next((code, label) for kind, code, label in EXIT_CODES if isinstance(exc, kind))


if __name__ == "__main__":
    sys.exit(main())
