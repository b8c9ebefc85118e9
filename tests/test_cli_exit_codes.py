"""Errors map to exit codes once (``cli.EXIT_CODES``); a command says what an error means where it
is raised (``raised_as``); parameters set for a flight are restored on the way out; the live loop's
modules keep to their ring."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from icsrl_mav import cli
from icsrl_mav.commands._common import raised_as
from icsrl_mav.errors import (
    CheckpointError,
    ConfigError,
    IcsrlError,
    LinkError,
    LinkLost,
    LinkUnavailable,
    MissionNotFlown,
)
from icsrl_mav.link.vehicle_params import applied_params

PACKAGE = Path(__file__).resolve().parents[1] / "icsrl_mav"


@pytest.mark.parametrize(
    ("error", "code", "label"),
    [
        (MissionNotFlown("arming refused"), 1, "mission not flown"),
        (LinkLost("no answer"), 3, "link lost"),
        (LinkUnavailable("connection refused"), 3, "error"),
        (LinkError("a plain link error: as before, 2"), 2, "error"),
        (ConfigError("bad value"), 2, "error"),
        (CheckpointError("missing"), 2, "error"),
        (IcsrlError("any other"), 2, "error"),
    ],
)
def test_each_error_has_its_exit_code_and_word(error: IcsrlError, code: int, label: str) -> None:
    assert cli.exit_code(error) == (code, label)


def test_main_prints_the_word_and_returns_the_code(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from icsrl_mav.commands import fly

    def refuse(args: object) -> int:
        raise LinkLost("the vehicle stopped answering")

    monkeypatch.setattr(fly, "run", refuse)
    assert cli.main(["fly", "--connect", "tcp:127.0.0.1:5760"]) == 3
    assert capsys.readouterr().err == "icsrl fly: link lost: the vehicle stopped answering\n"


def test_raised_as_keeps_the_message_and_passes_other_errors() -> None:
    with pytest.raises(LinkUnavailable, match=r"^refused$") as caught, raised_as(LinkError, LinkUnavailable):
        raise LinkError("refused")
    assert isinstance(caught.value.__cause__, LinkError)
    with pytest.raises(ConfigError), raised_as(LinkError, LinkUnavailable):
        raise ConfigError("not a link error")


class FakeSession:
    """The parameter protocol of a session: ``param``, ``set_param``, ``param_types``."""

    def __init__(self, values: dict[str, float]) -> None:
        self.values = dict(values)
        self.param_types: dict[str, int] = {}

    def param(self, name: str) -> float | None:
        return self.values.get(name)

    def set_param(self, name: str, value: float) -> float | None:
        if name not in self.values:
            return None
        self.values[name] = value
        return value


def test_applied_params_restore_the_old_values_after_an_error_in_the_block() -> None:
    session = FakeSession({"A": 1.0, "B": 2.0})
    said: list[str] = []
    with pytest.raises(LinkLost), applied_params(session, {"A": 5.0, "B": 6.0}, say=said.append, warn=said.append):  # type: ignore[arg-type]
        assert session.values == {"A": 5.0, "B": 6.0}
        raise LinkLost("mid-flight")
    assert session.values == {"A": 1.0, "B": 2.0}
    assert said == ["set A = 5, was 1", "set B = 6, was 2", "restored A = 1", "restored B = 2"]


def test_a_parameter_the_vehicle_lacks_restores_those_already_set() -> None:
    session = FakeSession({"A": 1.0})
    said: list[str] = []
    with pytest.raises(ConfigError, match="no parameter NOPE"):  # noqa: SIM117 (the block must not run)
        with applied_params(session, {"A": 5.0, "NOPE": 1.0}, say=said.append, warn=said.append):  # type: ignore[arg-type]
            raise AssertionError("the block ran")
    assert session.values == {"A": 1.0} and said == ["set A = 5, was 1", "restored A = 1"]


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, at module level or inside functions."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_the_live_loop_imports_no_vehicle_and_link_no_runtime() -> None:
    for path in sorted((PACKAGE / "runtime").glob("*.py")) + sorted((PACKAGE / "link").rglob("*.py")):
        bad = [
            m
            for m in _imports(path)
            if m.startswith(("sim_vehicle", "torch", "icsrl_mav.agents", "icsrl_mav.commands"))
        ]
        assert not bad, f"{path.relative_to(PACKAGE)} imports {bad}"
    for path in sorted((PACKAGE / "link").rglob("*.py")):
        bad = [m for m in _imports(path) if m.startswith("icsrl_mav.runtime")]
        assert not bad, f"{path.relative_to(PACKAGE)} imports {bad} (the edge's loop uses link/, not the other way)"
