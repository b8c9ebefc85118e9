"""Every bad command-line value ends the command before any work (issue 24): exit code 2, exactly one
``PROG: error: ...`` line naming the option and what is wrong, no traceback, nothing created.

One table: every command of ``icsrl`` and ``python -m sim_vehicle`` with its bad values (a bad output
path and a bad number for each, and every case that once ran on, traced back or did work before it
failed). Values are checked by the argparse ``type=`` functions of ``icsrl_mav/commands/_common.py``
(at parse time) or, for how options combine, at the top of the command before anything starts. The
cases marked ``SUB`` (those that used to start work before failing) run as subprocesses, the others
through the command line's ``main`` in this process (the same parser, faster). ``{tmp}`` is the
test's own folder, holding one plain file ``a-file``; ``/proc`` stands for a folder where nothing can
be created (not even by root); nothing is written to either.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from icsrl_mav import cli as icsrl_cli
from icsrl_mav.methods import REPO_ROOT
from sim_vehicle import cli as sim_cli

SUB = True
"""Run this case as a subprocess (``python -m icsrl_mav`` / ``python -m sim_vehicle``)."""
TLOG = str(REPO_ROOT / "tests" / "data" / "mavproxy_straight.tlog")
TRAIN = ["train", "--method", "ddqn", "--preset", "ci", "--out", "{tmp}/run"]
TRAIN_CA = ["train", "--method", "ca", "--preset", "ci", "--out", "{tmp}/run"]
FLY = ["fly", "--connect", "tcp:127.0.0.1:1"]
BRIDGE = ["bridge", "--connect", "tcp:127.0.0.1:1", "--broker", "mqtt://127.0.0.1:1/t"]
SIM = ["python -m sim_vehicle"]
"""Stands for the vehicle's own command line (``python -m sim_vehicle ARGS``)."""

# (argv, words the error line must hold, run as a subprocess)
CASES: list[tuple[list[str], list[str], bool]] = [
    # icsrl train
    ([*TRAIN, "--out", "/proc/x"], ["--out", "cannot write"], False),
    ([*TRAIN, "--out", "{tmp}/a-file"], ["--out", "not a folder"], False),
    ([*TRAIN, "--out", "{tmp}/missing/a/b"], ["--out", "does not exist"], SUB),
    ([*TRAIN, "--seed", "-1"], ["--seed", "negative"], SUB),
    ([*TRAIN, "--seed", "1.5"], ["--seed", "not an integer"], False),
    ([*TRAIN, "--seed", str(2**63)], ["--seed", "too large"], False),
    ([*TRAIN, "--seeds", "0,-1"], ["--seeds", "distinct seeds >= 0"], False),
    ([*TRAIN, "--tensorboard", "/proc/x"], ["--tensorboard", "cannot write"], SUB),
    ([*TRAIN, "--tensorboard", "{tmp}/missing/tb"], ["--tensorboard", "does not exist"], False),
    ([*TRAIN, "--set", "lr=abc"], ["--set", "not a float"], False),
    ([*TRAIN, "--set", "no_such_field=1"], ["--set", "FIELD=VALUE"], False),
    ([*TRAIN, "--set", "lr=nan"], ["lr"], False),
    ([*TRAIN, "--init", "{tmp}/missing"], ["--init", "no such policy folder"], False),
    ([*TRAIN, "--expert-weights", "eva.c_dest=300"], ["--expert-weights", "ddqn has no experts"], False),
    ([*TRAIN_CA, "--expert-weights", "eva=300"], ["--expert-weights", "EXPERT.FIELD=VALUE"], False),
    ([*TRAIN_CA, "--expert-weights", "pilot.c_dest=1"], ["--expert-weights", "no expert 'pilot'"], False),
    ([*TRAIN_CA, "--expert-weights", "eva.gamma=1"], ["--expert-weights", "no weight 'gamma'"], False),
    ([*TRAIN_CA, "--expert-weights", "eva.c_out=abc"], ["--expert-weights", "not a number"], False),
    ([*TRAIN_CA, "--expert-weights", "eva.c_out=nan"], ["--expert-weights", "not a finite number"], False),
    ([*TRAIN_CA, "--expert-weights", "eva.c_out=5"], ["--expert-weights", "c_out must be <= 0"], SUB),
    ([*TRAIN_CA, "--expert-weights", "nav.c_dest=-5"], ["--expert-weights", "c_dest must be >= 0"], False),
    ([*TRAIN_CA, "--expert-weights", "main.c_time=0.1"], ["--expert-weights", "c_time must be <= 0"], False),
    ([*TRAIN_CA, "--expert-weights", "eva.c_event=3"], ["--expert-weights", "c_event must be <= 0"], False),
    ([*TRAIN, "--set", "n_step=0"], ["n_step must be >= 1"], False),
    ([*TRAIN, "--set", "keep_best_exposure_cost=-0.1"], ["keep_best_exposure_cost must be >= 0"], False),
    # icsrl train-intent
    (["train-intent", "--out", "{tmp}/i", "--lr", "nan"], ["--lr", "not a finite number"], SUB),
    (["train-intent", "--out", "{tmp}/i", "--lr", "0"], ["--lr", "must be > 0"], False),
    (["train-intent", "--out", "{tmp}/i", "--steps", "-1"], ["--steps", "must be >= 1"], SUB),
    (["train-intent", "--out", "/proc/x"], ["--out", "cannot write"], SUB),
    (["train-intent", "--out", "{tmp}/a-file"], ["--out", "not a folder"], False),
    (["train-intent", "--out", "{tmp}/missing/a/b"], ["--out", "does not exist"], False),
    (["train-intent", "--out", "{tmp}/i", "--episodes", "0"], ["--episodes", "must be >= 1"], False),
    (["train-intent", "--out", "{tmp}/i", "--batch-size", "0"], ["--batch-size"], False),
    (["train-intent", "--out", "{tmp}/i", "--window", "-2"], ["--window"], False),
    (["train-intent", "--out", "{tmp}/i", "--stride", "0"], ["--stride"], False),
    (["train-intent", "--out", "{tmp}/i", "--seed", "-1"], ["--seed", "negative"], False),
    (["train-intent", "--out", "{tmp}/i", "--eval-episodes", "-1"], ["--eval-episodes", "negative"], False),
    (["train-intent", "--out", "{tmp}/i", "--q", "inf"], ["--q", "not a finite number"], False),
    # icsrl evaluate-intent
    (["evaluate-intent", "--json", "/proc/x.json"], ["--json", "cannot write"], SUB),
    (["evaluate-intent", "--json", "{tmp}/missing/x.json"], ["--json", "does not exist"], False),
    (["evaluate-intent", "--json", "{tmp}"], ["--json", "is a folder"], False),
    (["evaluate-intent", "--episodes", "0"], ["--episodes", "must be >= 1"], False),
    (["evaluate-intent", "--radius", "0"], ["--radius", "must be > 0"], False),
    (["evaluate-intent", "--horizon", "inf"], ["--horizon", "not a finite number"], False),
    (["evaluate-intent", "--seed", "-1"], ["--seed", "negative"], False),
    # icsrl report
    (["report", "--out", "/proc/x"], ["--out", "cannot write"], SUB),
    (["report", "--out", "{tmp}/a-file"], ["--out", "not a folder"], False),
    (["report", "--out", "{tmp}/missing/a/b"], ["--out", "does not exist"], False),
    (["report", "--out", "{tmp}/r", "--episodes", "0"], ["--episodes", "must be >= 1"], False),
    (["report", "--out", "{tmp}/r", "--seed", "-1"], ["--seed", "negative"], False),
    (["report", "--out", "{tmp}/r", "--jobs", "0"], ["--jobs", "must be >= 1"], False),
    # icsrl demo
    (["demo", "--out", "/proc/x"], ["--out", "cannot write"], False),
    (["demo", "--out", "/dev/null/x"], ["--out", "not a folder"], False),
    (["demo", "--out", "{tmp}/missing/a/b"], ["--out", "does not exist"], False),
    (["demo", "--out", "{tmp}/d", "--seed", "-1"], ["--seed", "outside 0..16777215"], SUB),
    (["demo", "--out", "{tmp}/d", "--seed", "16777216"], ["--seed", "outside 0..16777215"], False),
    (["demo", "--seed", "-1"], ["--seed", "outside"], False),  # the default folder (demo/ in {tmp}) either
    # icsrl plot-episode
    (["plot-episode", "--out", "/proc/x.png"], ["--out", "cannot write"], False),
    (["plot-episode", "--out", "{tmp}/missing/x.png"], ["--out", "does not exist"], False),
    (["plot-episode", "--out", "{tmp}"], ["--out", "is a folder"], False),
    (["plot-episode", "--out", "{tmp}/e.png", "--seed", "-1"], ["--seed", "negative"], False),
    (["plot-episode", "--out", "{tmp}/e.png", "--episode", "-1"], ["--episode", "negative"], False),
    (["plot-episode", "--out", "{tmp}/e.png", "--episodes", "0"], ["--episodes", "must be >= 1"], False),
    (["plot-episode", "--out", "{tmp}/e.png", "--episode", "5", "--episodes", "3"], ["--episode"], False),
    # icsrl replay
    (["replay", TLOG, "--seed", "-1"], ["--seed", "negative"], SUB),
    (["replay", TLOG, "--publish", "udpout:999.1.1.1:1"], ["--publish", "not an IPv4 address"], SUB),
    (["replay", TLOG, "--publish", "tcp:127.0.0.1:5760"], ["--publish", "udpout:HOST:PORT"], False),
    (["replay", TLOG, "--publish", "udpout:127.0.0.1:0"], ["--publish", "port 0"], False),
    (["replay", TLOG, "--publish", "udpout:127.0.0.1:1", "--speed", "0"], ["--speed must be a positive number"], False),
    (["replay", TLOG, "--speed", "nan"], ["--speed", "not a finite number"], False),
    (["replay", TLOG, "--speed", "2"], ["--speed", "--publish"], False),
    (["replay", TLOG, "--scale", "nan"], ["--scale", "not a finite number"], False),
    (["replay", TLOG, "--json", "/proc/x.json"], ["--json", "cannot write"], False),
    (["replay", TLOG, "--plot", "{tmp}/missing/x.png"], ["--plot", "does not exist"], False),
    (["replay", TLOG, "--threats", "sim:-1"], ["--threats", "sim:SEED"], False),
    (["replay", TLOG, "--threats", "sim:1", "--target-latlon", "999,0"], ["--target-latlon", "-90 <= LAT"], False),
    (["replay", TLOG, "--threats", "sim:1", "--target-ne", "1,inf"], ["--target-ne", "finite"], False),
    (["replay", TLOG, "--target-ne", "1,2"], ["--threats"], False),
    (["replay", "{tmp}/missing.tlog"], ["missing.tlog", "no such file"], False),
    (["replay", TLOG, "--decisions", "{tmp}/missing.jsonl"], ["--decisions", "no such file"], False),
    # icsrl fly
    (["fly", "--connect", "bogus"], ["--connect", "expected KIND:HOST:PORT"], SUB),
    (["fly", "--connect", "tcp:999.1.1.1:5760"], ["--connect", "not an IPv4 address"], False),
    (["fly", "--connect", "tcp:bad_host!:5760"], ["--connect", "not a host name"], False),
    (["fly", "--connect", "tcp:127.0.0.1:70000"], ["--connect", "outside 1..65535"], False),
    (["fly", "--connect", "{tmp}/missing.tlog"], ["--connect", "no such file"], False),
    ([*FLY, "--target-latlon", "999,0"], ["--target-latlon", "-90 <= LAT"], False),
    ([*FLY, "--target-latlon", "0,181"], ["--target-latlon", "-180 <= LON"], False),
    ([*FLY, "--target-ne", "1"], ["--target-ne", "two numbers"], False),
    ([*FLY, "--seed", "-1"], ["--seed", "negative"], False),
    ([*FLY, "--rate-hz", "inf"], ["--rate-hz", "not a finite number"], False),
    ([*FLY, "--link-lost", "0"], ["--link-lost", "must be > 0"], False),
    ([*FLY, "--takeoff-alt", "0"], ["--takeoff-alt", "outside"], False),
    ([*FLY, "--json", "/proc/x.json"], ["--json", "cannot write"], False),
    ([*FLY, "--log", "{tmp}/missing/a/b"], ["--log", "does not exist"], False),
    ([*FLY, "--threats", "sim:x"], ["--threats", "expected mavlink, sim:SEED"], False),
    ([*FLY, "--threats", "mqtt://h:notaport/x"], ["--threats", "bad port"], False),
    ([*FLY, "--publish", "http://h/x"], ["--publish", "mqtt://"], False),
    ([*FLY, "--scale", "0"], ["--scale", "must be > 0"], False),
    ([*FLY, "--scale", "fast"], ["--scale", "'measure'"], False),
    ([*FLY, "--scale", "0.5"], ["--scale needs --threats sim:SEED"], False),
    ([*FLY, "--set-params", "WPNAV_SPEED"], ["--set-params", "NAME=VALUE"], False),
    ([*FLY, "--set-params", "WPNAV_SPEED=nan"], ["--set-params", "finite"], False),
    # icsrl bridge
    (["bridge", "--connect", "bogus", "--broker", "mqtt://127.0.0.1:1/t"], ["--connect", "KIND:HOST:PORT"], SUB),
    (["bridge", "--connect", "udpout:999.1.1.1:1", "--broker", "mqtt://h/t"], ["--connect", "IPv4"], False),
    ([*BRIDGE, "--link-lost", "0"], ["--link-lost", "must be > 0"], SUB),
    ([*BRIDGE, "--duration", "-1"], ["--duration", "must be > 0"], False),
    (["bridge", "--connect", "tcp:127.0.0.1:1", "--broker", "http://h/t"], ["--broker", "mqtt://"], False),
    # icsrl evaluate
    (["evaluate", "--episodes", "1", "--compare"], ["--compare", "--via-mavlink"], SUB),
    (["evaluate", "--seed", "-1"], ["seed must lie in [0, 2**63)"], False),
    (["evaluate", "--episodes", "0"], ["episodes must be >= 1"], False),
    (["evaluate", "--json", "/proc/x.json"], ["--json", "cannot write"], False),
    (["evaluate", "--json", "{tmp}/missing/x.json"], ["--json", "does not exist"], False),
    # the global option, before and after the command
    (["--torch-threads", "0", "evaluate"], ["--torch-threads", "must be >= 1"], False),
    (["evaluate", "--torch-threads", "-1"], ["--torch-threads", "must be >= 1"], False),
    # icsrl sim and python -m sim_vehicle (the same options)
    (["sim", "--speedup", "1e-300"], ["--speedup", "outside [0.01, 1000]"], False),
    (["sim", "--tlog", "/proc/x.tlog"], ["--tlog", "cannot write"], False),
    ([*SIM, "--speedup", "1e-300"], ["--speedup", "outside [0.01, 1000]"], SUB),
    ([*SIM, "--speedup", "nan"], ["--speedup", "not a finite number"], False),
    ([*SIM, "--tlog", "{tmp}/missing/x.tlog"], ["--tlog", "does not exist"], False),
    ([*SIM, "--out", "udpout:999.1.1.1:1"], ["--out", "999.1.1.1"], False),
    ([*SIM, "--seed", "-1"], ["--seed", "outside"], False),
]


def _id(argv: list[str]) -> str:
    return " ".join(a.replace(TLOG, "LOG") for a in argv)


def _prog(argv: list[str]) -> str:
    """The program name an error line starts with."""
    if argv[0] == SIM[0]:
        return "python -m sim_vehicle"
    return "icsrl" if argv[0].startswith("-") else f"icsrl {argv[0]}"


def _tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize(("argv", "words", "sub"), CASES, ids=[_id(a) for a, _, _ in CASES])
def test_a_bad_value_ends_the_command_with_one_error_line_and_nothing_done(
    argv: list[str],
    words: list[str],
    sub: bool,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    (tmp_path / "a-file").write_text("")
    before = _tree(tmp_path)
    prog = _prog(argv)
    vehicle = argv[0] == SIM[0]
    args = [a.replace("{tmp}", str(tmp_path)) for a in (argv[1:] if vehicle else argv)]
    if sub:
        head = [sys.executable, "-m", "sim_vehicle" if vehicle else "icsrl_mav"]
        run = subprocess.run([*head, *args], capture_output=True, text=True, timeout=120, cwd=tmp_path)
        code, err, out = run.returncode, run.stderr, run.stdout
    else:
        monkeypatch.chdir(tmp_path)  # default output folders (demo/) land in tmp_path
        try:
            code = (sim_cli.main if vehicle else icsrl_cli.main)(args)
        except SystemExit as exited:
            code = exited.code
        captured = capsys.readouterr()
        err, out = captured.err, captured.out
    assert code == 2, f"exit code {code}, expected 2; stderr: {err}"
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, f"expected one error line: {err!r}"
    line = errors[0].replace(str(tmp_path), "{tmp}")
    assert line.startswith(f"{prog}: error: "), line
    for word in words:
        assert word in line, f"{line!r} does not say {word!r}"
    assert out.strip() == "", f"work started: {out!r}"
    assert _tree(tmp_path) == before, "something was created for a bad command line"


@pytest.mark.parametrize(
    "argv",
    [
        [*FLY[:1], "--connect", "tcp:arducopter:5760"],
        [*FLY[:1], "--connect", "tcp:host.docker.internal:5760"],
        [*FLY[:1], "--connect", "tcp:icsrl_vehicle_1:5760"],
        [*FLY[:1], "--connect", "udpin:0.0.0.0:14540"],
        [*FLY[:1], "--connect", TLOG],
        [*FLY, "--target-latlon=-35.36,149.17", "--threats", "sim:3", "--scale", "measure"],
        [*FLY, "--target-ne=-800,300", "--set-params", "WPNAV_SPEED=1500,GUID_TIMEOUT=3", "--log", "{tmp}/new"],
        [*FLY, "--threats", "mqtt://127.0.0.1:1883/icsrl", "--publish", "mqtts://u:p@h:8883/x"],
        [*TRAIN[:-1], "{tmp}", "--seeds", "0,1", "--tensorboard", "{tmp}/tb"],
        ["replay", TLOG, "--publish", "udpout:127.0.0.1:14550", "--speed", "4", "--json", "{tmp}/r.json"],
        ["demo", "--out", "{tmp}/demo", "--seed", "16777215"],
        ["report", "--out", "{tmp}/a-new-report", "--episodes", "1"],
    ],
    ids=_id,
)
def test_good_values_still_parse(argv: list[str], tmp_path: Path) -> None:
    """The layer refuses only what is wrong: the spellings of the docs and the tests parse, and a new
    output folder under an existing one is fine."""
    (tmp_path / "a-file").write_text("")
    icsrl_cli.build_parser().parse_args([a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]
