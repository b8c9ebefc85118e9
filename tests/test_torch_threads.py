"""``icsrl --torch-threads`` (default 1) reaches torch in this process and in the workers it starts."""

from __future__ import annotations

import os
import subprocess
import sys

import torch

from icsrl_mav.cli import set_torch_threads


def test_set_torch_threads_applies_here_and_through_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    before = torch.get_num_threads()
    try:
        set_torch_threads(1)
        assert torch.get_num_threads() == 1 and os.environ["OMP_NUM_THREADS"] == "1"
    finally:
        torch.set_num_threads(before)


def test_a_fresh_process_started_by_the_cli_gets_one_thread_by_default() -> None:
    code = (
        "import sys, torch; from icsrl_mav import cli; cli.set_torch_threads(cli.build_parser()"
        ".parse_args(['evaluate', '--method', 'straight']).torch_threads);"
        "import subprocess; print(torch.get_num_threads(), subprocess.run([sys.executable, '-c', "
        "'import torch; print(torch.get_num_threads())'], capture_output=True, text=True).stdout.strip())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.split() == ["1", "1"], out.stdout + out.stderr
