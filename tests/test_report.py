"""``icsrl report``: a tiny run writes every file, with the same layouts for every method."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from icsrl_mav import methods
from icsrl_mav.baselines.simple import StraightLinePolicy
from icsrl_mav.cli import main
from icsrl_mav.errors import ConfigError
from icsrl_mav.methods import MethodSpec, PaperRow
from icsrl_mav.report import ReportConfig, average_intent, build_report


def test_tiny_report_writes_every_file(tmp_path: Path) -> None:
    out = tmp_path / "results"
    code = main(
        ["report", "--episodes", "3", "--seed", "2", "--out", str(out), "--methods", "straight", "random", "gt",
         "--scenarios", "static", "dynamic", "--no-progress"]
    )  # fmt: skip
    assert code == 0
    md = (tmp_path / "results.md").read_text()
    data = json.loads((out / "results.json").read_text())
    for name in ("returns_boxplot.png", "trajectory_gallery.png"):
        png = (out / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
        assert f"results/{name}" in md
    assert set(data["scenarios"]) == {"static", "dynamic"}
    for scenario, runs in data["scenarios"].items():
        assert list(runs) == ["straight", "random", "gt"]
        for method, summary in runs.items():
            assert summary["episodes"] == 3 and len(summary["returns"]) == 3
            assert summary["scenario"] == scenario and summary["method"] == method
    assert data["command"] == (
        f"icsrl report --episodes 3 --seed 2 --out {out} --methods straight random gt --scenarios static dynamic "
        "--no-progress"
    )
    assert data["command"] in md
    assert "| Game theory (`gt`) |" in md and "| Straight line (`straight`) |" in md
    # The paper's numbers sit beside ours.
    assert "77.0%" in md and "1.41" in md
    assert data["paper"]["gt"] == {"success_rate": 0.77, "aec": 1.41, "pa": None}


def test_every_method_meets_the_same_layouts(tmp_path: Path) -> None:
    report = build_report(
        ReportConfig(episodes=2, seed=5, out_dir=tmp_path / "r", methods=("straight", "random"), scenarios=("static",),
                     progress=False),
        log=lambda _: None,
    )  # fmt: skip
    runs = report.runs["static"]
    a, b = runs["straight"].trajectory, runs["random"].trajectory
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.friendly[0], b.friendly[0])  # same start
    np.testing.assert_array_equal(a.waypoints, b.waypoints)  # same patrols
    assert len(report.files) == 4 and all(p.exists() for p in report.files)


def test_intent_metrics_are_averaged_by_weight() -> None:
    parts = [{"pa": 0.5, "ade_m": 10.0, "predictions": 100}, {"pa": 1.0, "ade_m": 20.0, "predictions": 300}]
    avg = average_intent(parts)
    assert avg == {"pa": pytest.approx(0.875), "ade_m": pytest.approx(17.5), "predictions": 400.0}
    assert average_intent([]) is None


def test_bad_config_is_rejected() -> None:
    with pytest.raises(ConfigError):
        ReportConfig(episodes=0)


class FakeIntentPolicy(StraightLinePolicy):
    """Straight line that claims an intent model with a fixed PA (to test the PA column)."""

    def intent_metrics(self) -> dict[str, float]:
        return {"pa": 0.625, "ade_m": 12.0, "predictions": 10}


def test_pa_column_comes_from_intent_metrics(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = MethodSpec("ics", "ICS-RL", "fake", "test_report:FakeIntentPolicy", paper=PaperRow(0.88, 0.24, 0.802))
    monkeypatch.setitem(methods.METHODS, "ics", fake)
    report = build_report(
        ReportConfig(episodes=2, seed=0, out_dir=tmp_path / "r", methods=("straight", "ics"), scenarios=("static",),
                     progress=False),
        log=lambda _: None,
    )  # fmt: skip
    assert report.runs["static"]["ics"].intent == {"pa": 0.625, "ade_m": 12.0, "predictions": 10.0}
    assert report.runs["static"]["straight"].intent is None
    md = (tmp_path / "r.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| ICS-RL"))
    assert "62.5%" in row and "80.2%" in row  # ours and the paper's PA


def test_parallel_jobs_give_the_same_numbers(tmp_path: Path) -> None:
    def summaries(jobs: int) -> dict:
        report = build_report(
            ReportConfig(episodes=3, seed=1, out_dir=tmp_path / f"j{jobs}", methods=("straight", "random"),
                         progress=False, jobs=jobs),
            log=lambda _: None,
        )  # fmt: skip
        return {
            (s, m): (run.summary["success_rate"], run.summary["aec"], run.returns.tolist())
            for s, runs in report.runs.items()
            for m, run in runs.items()
        }

    serial, parallel = summaries(1), summaries(2)
    assert list(serial) == list(parallel) == [
        (s, m) for s in ("static", "dynamic", "contested") for m in ("straight", "random")
    ]  # fmt: skip
    assert serial == parallel


def test_methods_that_cannot_be_built_are_skipped_without_building_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    missing = MethodSpec(
        "ddqn", "Standard DDQN", "needs a checkpoint", "test_report:NoSuchClass", requires=("policies/nope",)
    )
    absent = MethodSpec("ca", "CA-DDQN", "module missing", "icsrl_mav.no_such_module:Policy")
    for name in [n for n in methods.METHODS if n != "straight"]:
        monkeypatch.delitem(methods.METHODS, name)
    monkeypatch.setitem(methods.METHODS, "ddqn", missing)
    monkeypatch.setitem(methods.METHODS, "ca", absent)
    report = build_report(
        ReportConfig(episodes=1, seed=0, out_dir=tmp_path / "r", scenarios=("static",), progress=False),
        log=lambda _: None,
    )
    assert list(report.runs["static"]) == ["straight"]
    assert "needs policies/nope" in report.skipped["ddqn"]
    assert "icsrl_mav.no_such_module is not available" in report.skipped["ca"]
    assert "`ddqn`: needs policies/nope" in (tmp_path / "r.md").read_text()


class StaticOnlyPolicy(StraightLinePolicy):
    """A learned method whose policy exists for one scenario only (e.g. a per-scenario checkpoint)."""

    def __init__(self, config: object, seed: int | None = None) -> None:
        from icsrl_mav.errors import CheckpointError

        if getattr(config, "name", None) != "static":
            raise CheckpointError(f"no policy for {getattr(config, 'name', None)}")
        super().__init__(config, seed)  # type: ignore[arg-type]


def test_a_cell_without_its_policy_is_skipped_and_the_rest_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(methods.METHODS, "ics", MethodSpec("ics", "ICS-RL", "fake", "test_report:StaticOnlyPolicy"))
    report = build_report(
        ReportConfig(episodes=1, seed=0, out_dir=tmp_path / "r", methods=("straight", "ics"),
                     scenarios=("static", "contested"), progress=False),
        log=lambda _: None,
    )  # fmt: skip
    assert list(report.runs["static"]) == ["straight", "ics"]
    assert list(report.runs["contested"]) == ["straight"]
    assert report.skipped == {"ics on contested": "CheckpointError: no policy for contested"}
    assert "`ics on contested`: CheckpointError" in (tmp_path / "r.md").read_text()
