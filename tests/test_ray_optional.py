"""Ray is optional: without it nothing changes and ``--ray`` says how to install it; the pieces of
``icsrl_mav.scale`` that need no cluster (configuration, folders as bytes, the flags) check their input."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from icsrl_mav.cli import main
from icsrl_mav.errors import ClusterError, ConfigError
from icsrl_mav.scale import INSTALL_HINT, RayConfig, pack_folder, unpack_folder

WITHOUT_RAY = """
import sys
sys.modules["ray"] = None  # `import ray` now raises ImportError, as where Ray is not installed
from icsrl_mav.cli import build_parser, main
build_parser()
assert "ray" not in sys.modules or sys.modules["ray"] is None
"""


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300, check=False, cwd=cwd
    )


def test_without_ray_a_local_run_works_and_ray_flags_say_how_to_install_it(tmp_path: Path) -> None:
    done = _python(
        WITHOUT_RAY
        + """
code = main(["evaluate", "--method", "straight", "--episodes", "3", "--no-progress"])
assert code == 0, code
for argv in (["evaluate", "--episodes", "3"], ["report", "--episodes", "3"],
             ["train", "--method", "ddqn", "--seeds", "0,1", "--out", "unused"]):
    assert main([*argv, "--ray", "local", "--no-progress"]) == 2, argv
""",
        tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert "success rate" in done.stdout
    errors = [line for line in done.stderr.splitlines() if "error" in line]
    assert [e.split(":")[0] for e in errors] == ["icsrl evaluate", "icsrl report", "icsrl train"]
    assert all(INSTALL_HINT in e for e in errors) and "Traceback" not in done.stderr
    assert not (tmp_path / "unused").exists()  # nothing written before the error


def test_ray_config_rejects_what_cannot_work() -> None:
    with pytest.raises(ConfigError, match="local, auto or a cluster address"):
        RayConfig("  ")
    with pytest.raises(ConfigError, match="local only"):
        RayConfig("10.0.0.1:6379", num_cpus=2)
    with pytest.raises(ConfigError, match="max_retries"):
        RayConfig("auto", max_retries=-1)
    assert RayConfig("local", num_cpus=2, object_store_mb=100).num_cpus == 2


def test_folders_travel_as_bytes_and_stay_inside_their_folder(tmp_path: Path) -> None:
    src = tmp_path / "src"
    (src / "main").mkdir(parents=True)
    (src / "ensemble.json").write_text("{}")
    (src / "main" / "model.safetensors").write_bytes(b"\x00\x01tensor")
    files = pack_folder(src)
    assert files == {"ensemble.json": b"{}", "main/model.safetensors": b"\x00\x01tensor"}
    unpack_folder(files, tmp_path / "dst")
    assert pack_folder(tmp_path / "dst") == files
    for bad in ("../escape", "/etc/passwd"):
        with pytest.raises(ClusterError, match="not a path inside"):
            unpack_folder({bad: b"x"}, tmp_path / "dst")
    assert not (tmp_path / "escape").exists()


@pytest.mark.parametrize("seeds", ["1,1", "0,-2", "a,b", ","])
def test_train_seeds_must_be_distinct_integers(seeds: str, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--method", "ddqn", "--seeds", seeds, "--out", "unused"])
    assert exit_info.value.code == 2
    assert "--seeds" in capsys.readouterr().err


def test_ray_and_mavlink_or_jobs_do_not_combine(tmp_path: Path, capsys) -> None:
    assert main(["evaluate", "--episodes", "1", "--via-mavlink", "--ray", "local"]) == 2
    assert "--ray and --via-mavlink" in capsys.readouterr().err
    out = str(tmp_path / "r")
    assert main(["report", "--episodes", "1", "--jobs", "2", "--ray", "local", "--out", out]) == 2
    assert "not both" in capsys.readouterr().err


def test_a_cluster_address_where_nothing_listens_fails_at_once(capsys) -> None:
    pytest.importorskip("ray")
    with socket.socket() as probe:  # a port that was free a moment ago: nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert main(["evaluate", "--episodes", "1", "--no-progress", "--ray", f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    # Our probe's message, not Ray's (which comes after minutes of retries).
    assert f"nothing answers at 127.0.0.1:{port}" in err and "Traceback" not in err
