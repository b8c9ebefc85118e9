"""A method runs only with a policy folder made for it, in every command that takes one; a log
with no MAVLink frames is refused by ``icsrl replay``."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from icsrl_mav.cli import main
from icsrl_mav.errors import ConfigError
from icsrl_mav.link.tlog import TlogWriter
from icsrl_mav.methods import REPO_ROOT, get_method, policy_method

POLICIES = REPO_ROOT / "policies"


@pytest.fixture
def ddqn_copy(tmp_path: Path) -> Path:
    """The shipped ddqn policy, copied (tensors included) into a folder whose name says nothing."""
    folder = tmp_path / "some_policy"
    shutil.copytree(POLICIES / "ddqn" / "all", folder)
    return folder


@pytest.fixture
def ics_copy(tmp_path: Path) -> Path:
    folder = tmp_path / "another_policy"
    shutil.copytree(POLICIES / "ics", folder)
    return folder


def tlog_with_heartbeats(path: Path, n: int = 3) -> Path:
    """A real .tlog of ``n`` vehicle HEARTBEATs (frames, but no mission header or decisions)."""
    encoder = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(path) as log:
        for i in range(n):
            msg = mav.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3)
            log.write(1_700_000_000_000_000 + i * 1_000_000, bytes(msg.pack(encoder)))
    return path


def error_of(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    return capsys.readouterr().err


def assert_names_both(err: str, asked: str, made_for: str, folder: Path) -> None:
    assert f"method {asked!r}" in err or f"not {asked!r}" in err, err
    assert f"made for method {made_for!r}" in err, err
    assert str(folder) in err, err


@pytest.mark.parametrize(
    ("folder", "method"),
    [
        (POLICIES / "ddqn", "ddqn"),
        (POLICIES / "ddqn" / "all", "ddqn"),
        (POLICIES / "ca", "ca"),
        (POLICIES / "ics", "ics"),
        (POLICIES / "ics" / "contested", "ics"),
    ],
)
def test_a_shipped_policy_folder_names_the_method_it_was_made_for(folder: Path, method: str) -> None:
    assert policy_method(folder) == method


def test_a_folder_holding_policies_of_two_methods_is_refused(tmp_path: Path) -> None:
    shutil.copytree(POLICIES / "ca" / "static", tmp_path / "static")
    shutil.copytree(POLICIES / "ics" / "contested", tmp_path / "contested")
    with pytest.raises(ConfigError, match="several methods"):
        policy_method(tmp_path)


def test_a_policy_that_records_no_method_is_left_to_the_loader(tmp_path: Path) -> None:
    (tmp_path / "checkpoint.json").write_text("{not json")
    assert policy_method(tmp_path) is None
    assert get_method("ddqn").unavailable(tmp_path) is None  # the loader names the corrupt file


@pytest.mark.parametrize(
    ("asked", "policy", "made_for"),
    [("ics", POLICIES / "ddqn", "ddqn"), ("ca", POLICIES / "ics", "ics"), ("ddqn", POLICIES / "ca" / "static", "ca")],
)
def test_evaluate_refuses_a_policy_made_for_another_method(
    asked: str, policy: Path, made_for: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["evaluate", "--method", asked, "--policy", str(policy), "--episodes", "1", "--no-progress"]
    err = error_of(capsys, argv)
    assert_names_both(err, asked, made_for, policy)


def test_evaluate_refuses_a_copied_policy_by_what_it_records_not_its_name(
    ddqn_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = error_of(capsys, ["evaluate", "--method", "ics", "--policy", str(ddqn_copy), "--episodes", "1"])
    assert_names_both(err, "ics", "ddqn", ddqn_copy)
    # The same folder under its own method runs.
    out = tmp_path / "ok.json"
    argv = ["evaluate", "--method", "ddqn", "--policy", str(ddqn_copy), "--episodes", "1", "--no-progress"]
    assert main([*argv, "--json", str(out)]) == 0
    assert out.is_file()


def test_fly_refuses_a_mismatched_policy_before_it_connects(
    ddqn_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    start = time.monotonic()
    argv = ["fly", "--connect", "tcp:127.0.0.1:9", "--method", "ca", "--policy", str(ddqn_copy)]
    err = error_of(capsys, argv)
    assert_names_both(err, "ca", "ddqn", ddqn_copy)
    assert time.monotonic() - start < 10.0


def test_demo_refuses_a_mismatched_policy_before_it_starts_the_vehicle(
    ics_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    err = error_of(capsys, ["demo", "--method", "ca", "--policy", str(ics_copy), "--out", str(out)])
    assert_names_both(err, "ca", "ics", ics_copy)
    assert not out.exists()


def test_plot_episode_refuses_a_mismatched_policy(ddqn_copy: Path, tmp_path: Path, capsys) -> None:
    png = tmp_path / "e.png"
    err = error_of(capsys, ["plot-episode", "--method", "ics", "--policy", str(ddqn_copy), "--out", str(png)])
    assert_names_both(err, "ics", "ddqn", ddqn_copy)
    assert not png.exists()


def test_replay_refuses_a_mismatched_policy(ddqn_copy: Path, tmp_path: Path, capsys) -> None:
    log = tlog_with_heartbeats(tmp_path / "flight.tlog")
    err = error_of(capsys, ["replay", str(log), "--method", "ics", "--policy", str(ddqn_copy)])
    assert_names_both(err, "ics", "ddqn", ddqn_copy)


def test_train_init_refuses_a_policy_of_another_method(ics_copy: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    err = error_of(capsys, ["train", "--method", "ca", "--init", str(ics_copy), "--out", str(out), "--no-progress"])
    assert f"--init {ics_copy}" in err and "made for method 'ics', not 'ca'" in err, err
    assert not out.exists()


def test_the_old_spelling_checkpoint_is_the_policy_flag(ddqn_copy: Path, capsys) -> None:
    err = error_of(capsys, ["evaluate", "--method", "ics", "--checkpoint", str(ddqn_copy), "--episodes", "1"])
    assert_names_both(err, "ics", "ddqn", ddqn_copy)


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (b"", "holds no MAVLink frames (the file is empty)"),
        # the format is told by the content, not the name: a text file named .tlog is foreign
        (b"hello, this is not a flight log\n" * 40, "is not a tlog or dataflash log: it starts 68 65 6c 6c 6f"),
    ],
    ids=["empty", "text"],
)
def test_replay_of_a_file_without_mavlink_frames_exits_2(
    content: bytes, why: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "flight.tlog"
    log.write_bytes(content)
    report = tmp_path / "r.json"
    err = error_of(capsys, ["replay", str(log), "--json", str(report)])
    assert f"{log} {why}" in err, err
    assert not report.exists()


def test_replay_of_a_log_with_frames_but_no_decisions_still_reports(tmp_path: Path, capsys) -> None:
    log = tlog_with_heartbeats(tmp_path / "flight.tlog")
    assert main(["replay", str(log)]) == 0
    assert "3 frames" in capsys.readouterr().out


def test_a_shipped_policy_of_another_method_is_refused_too(
    ics_copy: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """What ``icsrl report`` (which takes no --policy) builds: the folder a method ships with."""
    import dataclasses

    from icsrl_mav import methods

    monkeypatch.setattr(methods, "REPO_ROOT", tmp_path)
    swapped = dataclasses.replace(methods.METHODS["ca"], requires=(ics_copy.name,))
    reason = swapped.unavailable()
    assert reason is not None and f"{ics_copy.name} was made for method 'ics', not 'ca'" in reason, reason
    assert dataclasses.replace(methods.METHODS["ics"], requires=(ics_copy.name,)).unavailable() is None
    assert methods.METHODS["ics"].unavailable() is not None  # policies/ics is not under tmp_path
