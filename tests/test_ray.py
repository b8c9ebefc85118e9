"""Ray scale-out on a local Ray instance (2 CPUs): ``icsrl evaluate``, ``icsrl report`` and ``icsrl train
--seeds`` with ``--ray`` write the files of a local run (the same episodes and metrics, the same
networks), a worker killed mid-task is replaced and the run still gives the same numbers, and an
error raised inside a task reaches the user as the one clear error a local run gives."""

from __future__ import annotations

import csv
import json
import os
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ray = pytest.importorskip("ray")

from icsrl_mav.cli import main  # noqa: E402
from icsrl_mav.methods import REPO_ROOT  # noqa: E402

VOLATILE = {"decision_time_ms_per_step", "wall_s", "env_steps_per_s", "command"}
"""Timings (and the command line, which names --ray) differ between any two runs; nothing else may."""


@pytest.fixture(scope="module", autouse=True)
def ray_instance() -> Iterator[None]:
    """One local Ray instance for the module; ``--ray`` runs use this connection (see ``ray_session``).

    Its session files (sockets, logs, spilled objects) and its workers' temporary files (``TMPDIR``:
    a worker unpacks a shipped policy there) go to a folder of its own, removed after, not Ray's
    machine-wide ``/tmp/ray``; directly in ``/tmp``, since Ray's socket paths must fit in 107 bytes
    and pytest's temporary folders are too deep for that."""
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with tempfile.TemporaryDirectory(prefix="icsrl-ray-", dir="/tmp") as temp_dir:
        saved_tmpdir = os.environ.get("TMPDIR")
        os.environ["TMPDIR"] = temp_dir  # the raylet and its workers inherit it
        try:
            ray.init(
                address="local",  # a new instance, whatever else runs on this machine
                num_cpus=2,
                include_dashboard=False,
                object_store_memory=100 * 1024 * 1024,
                logging_level="WARNING",
                log_to_driver=False,
                _temp_dir=temp_dir,
            )
            yield
        finally:
            ray.shutdown()
            if saved_tmpdir is None:
                os.environ.pop("TMPDIR", None)
            else:
                os.environ["TMPDIR"] = saved_tmpdir


def stable(data: Any) -> Any:
    """``data`` without the timing fields (at any depth)."""
    if isinstance(data, dict):
        return {k: stable(v) for k, v in data.items() if k not in VOLATILE}
    if isinstance(data, list):
        return [stable(v) for v in data]
    return data


def evaluate_json(path: Path, *args: str) -> dict[str, Any]:
    assert main(["evaluate", *args, "--no-progress", "--json", str(path)]) == 0
    return json.loads(path.read_text())


@pytest.mark.parametrize(
    ("method", "policy", "episodes"),
    [("random", None, 250), ("ddqn", REPO_ROOT / "policies" / "ddqn" / "all", 40)],
    ids=["random-3-batches", "ddqn-policy-shipped-as-bytes"],
)
def test_evaluate_on_ray_writes_the_json_of_a_local_run(
    method: str, policy: Path | None, episodes: int, tmp_path: Path
) -> None:
    args = ["--method", method, "--episodes", str(episodes), "--seed", "7"]
    if policy is not None:
        args += ["--policy", str(policy)]
    local = evaluate_json(tmp_path / "local.json", *args)
    on_ray = evaluate_json(tmp_path / "ray.json", *args, "--ray", "local")
    assert on_ray["episodes"] == episodes
    assert set(on_ray) == set(local)
    assert stable(on_ray) == stable(local)


def test_report_on_ray_writes_the_files_of_a_local_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    args = ["report", "--episodes", "150", "--seed", "4", "--out", "results", "--methods", "straight", "random",
            "--scenarios", "static", "dynamic", "--no-progress"]  # fmt: skip
    for name, extra in (("local", []), ("ray", ["--ray", "local"])):
        (tmp_path / name).mkdir()
        monkeypatch.chdir(tmp_path / name)
        assert main([*args, *extra]) == 0
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert sorted(p.relative_to(on_ray) for p in on_ray.rglob("*")) == sorted(
        p.relative_to(local) for p in local.rglob("*")
    )
    data = json.loads((on_ray / "results" / "results.json").read_text())
    assert stable(data) == stable(json.loads((local / "results" / "results.json").read_text()))
    # the command line records every argument it was run with, --ray included; nothing else differs
    assert data["command"].endswith("--scenarios static dynamic --ray local --no-progress"), data["command"]
    assert all(len(run["returns"]) == 150 for runs in data["scenarios"].values() for run in runs.values())
    assert _table_without_timing(on_ray / "results.md") == _table_without_timing(local / "results.md")
    for figure in ("returns_boxplot.png", "trajectory_gallery.png"):  # drawn from the same numbers: the same bytes
        assert (on_ray / "results" / figure).read_bytes() == (local / "results" / figure).read_bytes(), figure


def _table_without_timing(path: Path) -> list[str]:
    """The markdown, with the decision-time column (column 7 of the tables) removed and ``--ray
    local`` dropped from the command lines it quotes (they record every argument)."""
    return [
        "|".join(c for i, c in enumerate(line.split("|")) if i != 7) if line.startswith("|") else line
        for line in path.read_text().replace(" --ray local", "").splitlines()
    ]


def test_a_worker_killed_mid_task_is_replaced_and_the_numbers_stay(tmp_path: Path) -> None:
    args = ["--method", "straight", "--episodes", "2000", "--seed", "11"]
    local = evaluate_json(tmp_path / "local.json", *args)
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_one_batch_worker, args=(stop, killed), daemon=True)
    killer.start()
    try:
        on_ray = evaluate_json(tmp_path / "ray.json", *args, "--ray", "local")
    finally:
        stop.set()
        killer.join(timeout=30)
    assert killed, "no worker was seen running an evaluation batch, so none was killed"
    assert not Path(f"/proc/{killed[0]}").exists() or _state(killed[0]) == "Z"
    assert stable(on_ray) == stable(local)


def _kill_one_batch_worker(stop: threading.Event, killed: list[int]) -> None:
    """SIGKILL the first worker process of this test's Ray instance seen running an evaluation batch."""
    while not stop.is_set():
        for pid in _descendants(os.getpid()):
            try:
                title = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if title.startswith(b"ray::_evaluation_batch"):
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.005)


def _descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [root]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def test_an_error_inside_a_task_is_the_clear_error_of_a_local_run(tmp_path: Path, capsys) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "checkpoint.json").write_text("{not json")
    args = ["evaluate", "--method", "ddqn", "--policy", str(broken), "--episodes", "5", "--no-progress"]
    assert main(args) == 2
    local_error = capsys.readouterr().err
    assert main([*args, "--ray", "local"]) == 2
    ray_error = capsys.readouterr().err
    assert ray_error.startswith("icsrl evaluate: error: ") and "Traceback" not in ray_error
    # The policy travelled as bytes into a scratch folder on the worker; the error still names the user's.
    assert ray_error == local_error and str(broken) in ray_error


def test_a_training_sweep_on_ray_writes_the_files_of_a_local_sweep(tmp_path: Path) -> None:
    from icsrl_mav.agents.store import load_q_network

    args = ["train", "--method", "ddqn", "--preset", "ci", "--set", "total_env_steps=1000", "--set", "eval_episodes=2",
            "--seeds", "0,1", "--no-progress"]  # fmt: skip
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert main([*args, "--out", str(local)]) == 0
    assert main([*args, "--out", str(on_ray), "--ray", "local"]) == 0
    for seed in (0, 1):
        a, b = local / f"seed_{seed}", on_ray / f"seed_{seed}"
        files = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file() and "tensorboard" not in p.parts)
        assert files == sorted(
            str(p.relative_to(b)) for p in b.rglob("*") if p.is_file() and "tensorboard" not in p.parts
        )
        assert {"checkpoint.json", "model.safetensors", "training_record.json", "train_log.csv"} <= set(files)
        record = json.loads((b / "training_record.json").read_text())
        assert record["seed"] == seed and record["final"]["env_steps"] == 1000
        for name in files:
            if name.endswith(".json"):
                assert stable(_json_without_hashes(b / name)) == stable(_json_without_hashes(a / name)), name
            elif name.endswith(".jsonl"):
                assert [stable(json.loads(x)) for x in (b / name).read_text().splitlines()] == [
                    stable(json.loads(x)) for x in (a / name).read_text().splitlines()
                ], name
            elif name.endswith(".csv"):
                assert _csv_without_timing(b / name) == _csv_without_timing(a / name), name
        # Loading checks every tensor file against its recorded sha256: the bytes came back whole.
        net_a, _ = load_q_network(a)
        net_b, meta_b = load_q_network(b)
        assert meta_b.seed == seed
        state_a, state_b = net_a.state_dict(), net_b.state_dict()
        assert list(state_a) == list(state_b)
        assert all(state_a[k].equal(state_b[k]) for k in state_a)


def _json_without_hashes(path: Path) -> Any:
    """The JSON file, without the tensor files' sha256 (safetensors writes its metadata in no fixed
    order, so equal tensors can hash differently between runs; the tensors are compared instead)."""
    data = json.loads(path.read_text())
    for group in data.get("tensor_groups", {}).values():
        group.pop("sha256", None)
    return data


def _csv_without_timing(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in VOLATILE} for row in csv.DictReader(path.open())]
