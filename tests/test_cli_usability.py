"""What a new user meets first: names instead of indices, one mission time, plain wording, one
spelling per concept, choices and defaults in ``--help``, nothing cited from outside the repository."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from icsrl_mav.cli import main
from icsrl_mav.commands._common import outcome_text, plural
from icsrl_mav.methods import REPO_ROOT
from icsrl_mav.report.data import ReportConfig


def test_evaluate_prints_and_stores_the_expert_usage_by_expert_name(tmp_path: Path, capsys) -> None:
    out = tmp_path / "e.json"
    assert main(["evaluate", "--method", "ics", "--episodes", "2", "--no-progress", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    summary = json.loads(out.read_text())
    assert summary["expert_names"] == ["nav", "main", "eva"]
    by_name = summary["expert_usage_by_name"]
    assert list(by_name) == ["nav", "main", "eva"] and list(by_name.values()) == summary["expert_usage"]
    assert abs(sum(by_name.values()) - 1.0) < 1e-3
    row = next(line for line in table.splitlines() if line.startswith("expert usage"))
    assert row.split(None, 2)[2] == " / ".join(f"{n} {100 * v:.1f}%" for n, v in by_name.items()), row


def test_a_method_without_experts_reports_no_usage(tmp_path: Path, capsys) -> None:
    out = tmp_path / "e.json"
    assert main(["evaluate", "--method", "straight", "--episodes", "2", "--no-progress", "--json", str(out)]) == 0
    assert "expert usage" not in capsys.readouterr().out
    assert "expert_usage_by_name" not in json.loads(out.read_text())


@pytest.mark.parametrize(
    ("n", "text"), [(0, "0 exposures"), (1, "1 exposure"), (2, "2 exposures"), (None, "exposures unknown")]
)
def test_counts_are_pluralised(n: int | None, text: str) -> None:
    assert plural(n, "exposure") == text


def test_an_outcome_that_was_never_reached_is_said_so() -> None:
    assert outcome_text(None) == "outcome: none (no end reached)"
    assert outcome_text("success") == "outcome: success"


def test_the_reports_generated_by_line_records_every_argument() -> None:
    config = ReportConfig(episodes=5, seed=3, out_dir=Path("out/r"), methods=("gt",), jobs=2, progress=False)
    assert config.reproduce() == "icsrl report --episodes 5 --seed 3 --out out/r --methods gt --jobs 2 --no-progress"
    on_ray = ReportConfig(episodes=5, scenarios=("static",), ray="local")
    assert on_ray.reproduce() == "icsrl report --episodes 5 --seed 0 --out docs/results --scenarios static --ray local"


def test_the_report_says_what_its_box_plot_draws(tmp_path: Path) -> None:
    out = tmp_path / "results"
    argv = ["report", "--episodes", "2", "--methods", "straight", "--scenarios", "static", "--out", str(out)]
    assert main([*argv, "--torch-threads", "1", "--no-progress"]) == 0
    md = (tmp_path / "results.md").read_text()
    assert "its line is the median, its triangle the mean" in md
    assert "shared/" not in md and "`docs/architecture.md`" in md
    assert "--no-progress" in md.splitlines()[2], md.splitlines()[2]


def test_no_file_of_the_package_cites_a_file_outside_the_repository() -> None:
    cited = [
        f"{path.relative_to(REPO_ROOT)}:{i}"
        for path in sorted((REPO_ROOT / "icsrl_mav").rglob("*"))
        if path.is_file() and path.suffix in (".py", ".md", ".txt", ".json")
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1)
        if "shared/" in line
    ]
    assert not cited, cited


def _commands() -> dict[str, object]:
    import argparse

    from icsrl_mav.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_command_lists_the_scenarios_in_one_order_and_shows_its_choices() -> None:
    from icsrl_mav.scenario import SCENARIOS

    order = list(SCENARIOS)
    seen = 0
    for name, command in _commands().items():
        for action in command._actions:  # type: ignore[attr-defined]
            if {"--scenario", "--scenarios"} & set(action.option_strings):
                assert action.choices is not None, f"icsrl {name} {action.option_strings[0]} shows no choices"
                assert [c for c in action.choices if c in SCENARIOS] == order, (name, list(action.choices))
                seen += 1
    assert seen >= 8  # demo, evaluate, evaluate-intent, fly, plot-episode, replay, report, sim, train, train-intent


def test_every_option_shows_its_default_in_help() -> None:
    for name, command in _commands().items():
        text = " ".join(command.format_help().split())  # type: ignore[attr-defined]
        for action in command._actions:  # type: ignore[attr-defined]
            if not action.option_strings or action.default in (None, False, "==SUPPRESS=="):
                continue
            shown = action.default if not isinstance(action.default, list | tuple) else " ".join(action.default)
            assert "default" in (action.help or "") or f"(default: {action.default})" in text, (
                f"icsrl {name} --help: {action.option_strings[0]} hides its default {shown!r}"
            )


@pytest.mark.parametrize(
    ("argv", "dest", "value"),
    [
        (["evaluate", "--checkpoint", "p"], "policy", Path("p")),
        (["evaluate-intent", "--checkpoint", "p"], "policy", Path("p")),
        (["evaluate-intent", "--threads", "3"], "torch_threads", 3),
        (["train-intent", "--threads", "3"], "torch_threads", 3),
        (["evaluate", "--torch-threads", "2"], "torch_threads", 2),
        (["--torch-threads", "2", "evaluate"], "torch_threads", 2),
        (["evaluate"], "torch_threads", 1),
        (["replay", str(REPO_ROOT / "tests/data/mavproxy_straight.tlog"), "--checkpoint", "p"], "policy", Path("p")),
    ],
)
def test_one_name_per_concept_the_old_spellings_kept(argv: list[str], dest: str, value: object) -> None:
    from icsrl_mav.cli import build_parser

    assert getattr(build_parser().parse_args(argv), dest) == value


def test_demo_refuses_an_unknown_scenario_naming_the_choices(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--scenario", "nope"])
    assert exc.value.code == 2
    assert "choose from 'static', 'dynamic', 'contested'" in capsys.readouterr().err


def test_fly_reports_a_refused_connection_before_it_loads_the_policy() -> None:
    import socket
    import subprocess
    import sys

    with socket.socket() as s:  # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    script = (
        "import sys\nfrom icsrl_mav.cli import main\n"
        f"rc = main(['fly', '--connect', 'tcp:127.0.0.1:{port}', '--method', 'ics'])\n"
        "print('torch loaded' if 'torch' in sys.modules else 'torch not loaded')\nsys.exit(rc)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 3, done.stdout + done.stderr
    assert "Connection refused" in done.stderr and "torch not loaded" in done.stdout, done.stdout + done.stderr


def test_setup_prints_each_step_with_its_seconds(tmp_path: Path) -> None:
    import os
    import shutil
    import subprocess

    (tmp_path / "scripts").mkdir()
    shutil.copy(REPO_ROOT / "scripts" / "setup.sh", tmp_path / "scripts" / "setup.sh")
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    tools = tmp_path / "tools"
    tools.mkdir()
    for path, body in ((bin_dir / "python", "exit 0"), (bin_dir / "pip", "sleep 1"), (tools / "mosquitto", "exit 0")):
        path.write_text(f"#!/bin/sh\n{body}\n")
        path.chmod(0o755)
    env = {**os.environ, "PATH": f"{tools}:{os.environ['PATH']}"}
    done = subprocess.run(["bash", str(tmp_path / "scripts" / "setup.sh")], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert "setup: PyTorch 2.13.0 (CPU wheel) ..." in lines, lines
    timed = [line for line in lines if ": done in " in line]
    assert len(timed) == 2 and all(line.endswith(" s") for line in timed), lines
    assert int(timed[0].rsplit(" ", 2)[1]) >= 1, timed  # the stub pip sleeps 1 s
    assert lines[-1].startswith("setup: ready in "), lines


def test_the_demos_output_folder_is_ignored_by_git() -> None:
    import subprocess

    done = subprocess.run(["git", "check-ignore", "-q", "demo/demo.png"], cwd=REPO_ROOT, capture_output=True, text=True)
    if done.returncode == 128:
        pytest.skip(f"not a git checkout: {done.stderr.strip()}")
    assert done.returncode == 0, "demo/ (icsrl demo's default --out) is not in .gitignore"


@pytest.mark.parametrize(
    ("autopilot", "custom_mode", "name"),
    [("PX4", 6 << 16, "OFFBOARD"), ("PX4", 4 << 16 | 3 << 24, "LOITER"), ("ARDUPILOTMEGA", 4, "GUIDED"),
     ("ARDUPILOTMEGA", 9, "LAND"), ("ARDUPILOTMEGA", 99, "99")],
)  # fmt: skip
def test_modes_are_named_as_the_autopilot_names_them(autopilot: str, custom_mode: int, name: str) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from icsrl_mav.link.autopilot import mode_name
    from icsrl_mav.link.telemetry import VehicleIdentity

    kind = getattr(mav, f"MAV_AUTOPILOT_{autopilot}")
    vehicle = VehicleIdentity(1, 1, kind, mav.MAV_TYPE_QUADROTOR, custom_mode=custom_mode)
    assert mode_name(vehicle) == name
