"""Bad command-line input (issue 13) ends both command lines before any work, with one line and
exit code 2: ``python -m sim_vehicle`` and ``icsrl sim`` share the vehicle's options; ``icsrl
fly`` checks its own the same way (argparse ``type=``), ``icsrl evaluate`` through
``EvaluationConfig`` and ``check_writable`` before it runs anything. Parsing runs in-process (each case is
the real argparse parser of that command); a subprocess per command line shows there is no
traceback and that nothing was created."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from icsrl_mav import cli as icsrl_cli
from sim_vehicle import cli as sim_cli

VEHICLE_CASES = [
    (["--epoch", "inf"], "--epoch: 'inf' is not a finite number"),
    (["--epoch", "nan"], "--epoch: 'nan' is not a finite number"),
    (["--seed", "-1"], "--seed: -1 is outside 0..16777215"),
    (["--seed", "99999999999"], "--seed: 99999999999 is outside 0..16777215"),
    (["--seed", "1.5"], "--seed: '1.5' is not an integer"),
    (["--out", "udpout:999.1.1.1:1"], "host '999.1.1.1' does not resolve"),
    (["--out", "udpin:127.0.0.1:14550"], "unsupported kind 'udpin'"),
    (["--udp-in", "127.0.0.1:70000"], "bad port 70000"),
    (["--tcp", "127.0.0.1:notaport"], "port 'notaport' is not a number"),
    (["--tlog", "{tmp}/missing/x.tlog"], "folder '{tmp}/missing' does not exist"),
    (["--tlog", "/proc/icsrl-x.tlog"], "cannot write there"),
    (["--speedup", "0"], "--speedup: 0 is outside [0.01, 1000]"),
    (["--speedup", "1e-300"], "--speedup: 1e-300 is outside [0.01, 1000]"),
    (["--speedup", "inf"], "--speedup: 'inf' is not a finite number"),
    (["--sysid", "0"], "--sysid: 0 is outside 1..255"),
    (["--home", "91,0,0"], "-90 <= LAT <= 90"),
    (["--home", "1,2"], "expected LAT,LON,ALT"),
    (["--setpoint-timeout", "0"], "--setpoint-timeout: 0 is outside [0.1, 30]"),
    (["--seed-key", "-3"], "--seed-key: -3 is negative"),
    (["--airborne", "0"], "--airborne: 0 is outside (0, 1000]"),
    (["--gcs-timeout", "1"], "--gcs-timeout: 1 is outside [2, 120]"),
    (["--duration", "-1"], "--duration: -1 must be > 0"),
    (["--signing-key-file", "{tmp}/missing.key"], "{tmp}/missing.key: no such file"),
]
ICSRL_CASES = [
    (["evaluate", "--seed", "-1"], "seed must lie in [0, 2**63), got -1"),
    (["evaluate", "--episodes", "0"], "episodes must be >= 1, got 0"),
    (["evaluate", "--json", "/proc/icsrl-x.json"], "cannot write there"),
    (["evaluate", "--json", "{tmp}/missing/x.json"], "folder '{tmp}/missing' does not exist"),
    (["fly", "--connect", "tcp:127.0.0.1:1", "--seed", "-1"], "--seed: -1 is negative"),
    (["fly", "--connect", "tcp:127.0.0.1:1", "--rate-hz", "inf"], "--rate-hz: 'inf' is not a finite number"),
    (["fly", "--connect", "tcp:127.0.0.1:1", "--json", "{tmp}/missing/s.json"], "does not exist"),
    (["fly", "--connect", "tcp:127.0.0.1:1", "--log", "{tmp}/a-file/log"], "exists and is not a folder"),
    (["fly", "--connect", "tcp:127.0.0.1:1", "--log", "/proc/icsrl-log"], "cannot write there"),
    (["fly", "--connect", "tcp:127.0.0.1:1", "--signing-key-file", "{tmp}/missing.key"], "no such file"),
]


def in_tmp(argv: list[str], message: str, tmp_path: Path) -> tuple[list[str], str]:
    """The case with ``{tmp}`` made this test's own folder (holding one plain file, ``a-file``):
    no case depends on what exists elsewhere on the machine. ``/proc`` stands for a folder where
    nothing can be created (the kernel's; no program can add a file there, and root's permissions
    do not help); nothing is written to it."""
    (tmp_path / "a-file").write_text("")
    return [a.replace("{tmp}", str(tmp_path)) for a in argv], message.replace("{tmp}", str(tmp_path))


def parse_error(main: Callable[[list[str]], int], argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``main(argv)``; the one error line. A value refused by its argparse ``type=`` exits
    (SystemExit 2); one refused by the command's configuration (``EvaluationConfig``) returns 2."""
    try:
        code = main(argv)
    except SystemExit as exited:
        code = exited.code
    err = capsys.readouterr().err
    assert code == 2, f"{argv}: exit code {code}, expected 2; stderr: {err}"
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, f"{argv}: expected one error line, got {err!r}"
    return errors[0]


@pytest.mark.parametrize(("argv", "message"), VEHICLE_CASES, ids=[" ".join(a) for a, _ in VEHICLE_CASES])
def test_bad_vehicle_options_end_python_m_sim_vehicle_and_icsrl_sim_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    argv, message = in_tmp(argv, message, tmp_path)
    for main, full in ((sim_cli.main, argv), (icsrl_cli.main, ["sim", *argv])):
        line = parse_error(main, [*full, "--duration", "1"] if "--duration" not in argv else full, capsys)
        assert message in line, f"{full}: {line!r} does not say {message!r}"


@pytest.mark.parametrize(("argv", "message"), ICSRL_CASES, ids=[" ".join(a) for a, _ in ICSRL_CASES])
def test_bad_icsrl_options_end_before_any_work_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    argv, message = in_tmp(argv, message, tmp_path)
    line = parse_error(icsrl_cli.main, argv, capsys)
    assert message in line, f"{argv}: {line!r} does not say {message!r}"


@pytest.mark.parametrize(
    "argv",
    [
        [sys.executable, "-m", "sim_vehicle", "--tlog", "{tmp}/missing/dir/x.tlog", "--epoch", "inf"],
        [sys.executable, "-m", "icsrl_mav", "sim", "--tlog", "{tmp}/missing/dir/x.tlog"],
        [sys.executable, "-m", "icsrl_mav", "evaluate", "--seed", "-1", "--json", "{tmp}/missing/dir/x.json"],
    ],
    ids=["sim_vehicle", "icsrl sim", "icsrl evaluate"],
)
def test_a_bad_option_gives_no_traceback_and_creates_nothing(argv: list[str], tmp_path: Path) -> None:
    argv, _ = in_tmp(argv, "", tmp_path)
    run = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 2, f"exit code {run.returncode}; stderr: {run.stderr}"
    assert "Traceback" not in run.stderr and run.stderr.count("error:") == 1, run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"], "something was created for a bad command line"
