"""``icsrl demo`` flies its seeded mission through MAVLink and writes the picture and the logs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.one_world
def test_demo_flies_the_seeded_mission_and_writes_its_picture_and_logs(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "icsrl_mav", "demo", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["outcome"] == "success" and summary["method"] == "ics", summary
    assert (tmp_path / "demo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len((tmp_path / "decisions.jsonl").read_text().splitlines()) == summary["decisions"] > 100
    assert (tmp_path / "flight.tlog").stat().st_size > 0 and (tmp_path / "vehicle.tlog").stat().st_size > 0
