"""The container stack, for real: compose flies a whole mission, on sim_vehicle and on ArduCopter SITL;
the policy image flies a host vehicle.

The images are built without any registry by ``scripts/containers.sh prepare`` (Debian's docker.io,
a dockerd started here, a debootstrapped base image, a host-built wheelhouse installed with
``--no-index``). ``scripts/test.sh`` runs it before pytest and sets ``ICSRL_CONTAINERS_PREPARED=1``;
run alone, the ``stack`` fixture runs it itself. Where docker cannot start the tests skip with the
reason the set-up found; a later set-up step that fails fails the tests, naming the step. The
ArduCopter SITL image is built where ``icsrl_mav.sitl.find_arducopter`` finds a build (the bundle in
``ICSRL_SITL_BUNDLES``, or ``ICSRL_ARDUCOPTER_SITL``); elsewhere its tests skip with what was looked for.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from icsrl_mav.scenario import get_scenario
from sim_vehicle.testing import VehicleProcess

ROOT = Path(__file__).resolve().parents[1]
STATE = Path(os.environ.get("ICSRL_CONTAINERS_STATE", ROOT / "build" / "containers"))
"""Where ``scripts/containers.sh prepare`` writes ``prepare.json`` (the same variable moves both)."""
COMPOSE_FILE = ROOT / "docker" / "compose.yaml"
ARDUCOPTER_COMPOSE_FILE = ROOT / "docker" / "compose.arducopter.yaml"
ARDUCOPTER_SEED = 4711
"""The hostiles' seed of the ArduCopter mission (--threats sim:SEED): the shipped policy succeeds on it."""
PREPARE_WALL_S = 1800
SET_UP_TIMEOUT = pytest.mark.timeout(PREPARE_WALL_S + 900)
"""The first test that uses ``stack`` may run a cold set-up (about 4 min here at load 4) inside its timeout."""
MISSION_WALL_S = 900
"""Wall caps, generous: the mission runs in lockstep, its wall time follows the machine's load."""
SEED = 4
"""The demo's seed (tests/test_demo.py): the shipped ICS-RL policy succeeds on it."""
CONTAINER_UID = 10002
"""The policy image's user (docker/policy.Dockerfile)."""


@dataclass(frozen=True)
class Stack:
    """The images ``scripts/containers.sh prepare`` built."""

    vehicle: str
    policy: str
    broker: str
    compose: list[str]
    arducopter: str | None = None
    arducopter_missing: str = ""
    """Why there is no ArduCopter image (no SITL build found); empty where there is one."""


_seconds: dict[str, float] = {}


def _compose_command() -> list[str]:
    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.fail("container set-up passed but neither `docker compose` nor `docker-compose` runs")


def _stack_from_status(status: dict) -> Stack:
    """The images, or a skip (docker cannot start here) or a failure (a later set-up step failed)."""
    if not status["available"]:
        pytest.skip(f"docker cannot run here: {status['reason']}")
    if status["failed_step"]:
        pytest.fail(f"container set-up step {status['failed_step']!r} failed: {status['reason']}")
    images = status["images"]
    arducopter = images.get("arducopter")
    missing = status.get("arducopter_missing") or ""
    if not arducopter and not missing:  # a prepare.json from before the arducopter step
        missing = "the set-up built no ArduCopter image (run bash scripts/containers.sh prepare again)"
    return Stack(images["vehicle"], images["policy"], images["broker"], _compose_command(), arducopter, missing)


def _arducopter_image(stack: Stack) -> str:
    """The ArduCopter SITL image, or a skip saying why the set-up built none."""
    if not stack.arducopter:
        pytest.skip(f"no ArduCopter SITL image: {stack.arducopter_missing}")
    return stack.arducopter


@pytest.fixture(scope="session")
def stack() -> Iterator[Stack]:
    start = time.monotonic()
    if os.environ.get("ICSRL_CONTAINERS_PREPARED") != "1" or not (STATE / "prepare.json").exists():
        done = subprocess.run(
            ["bash", str(ROOT / "scripts" / "containers.sh"), "prepare"],
            capture_output=True,
            text=True,
            timeout=PREPARE_WALL_S,
        )
        if not (STATE / "prepare.json").exists():
            pytest.fail(f"scripts/containers.sh prepare wrote no status (exit {done.returncode}): {done.stderr}")
    built = _stack_from_status(json.loads((STATE / "prepare.json").read_text()))
    _seconds["fixture"] = time.monotonic() - start
    yield built
    STATE.mkdir(parents=True, exist_ok=True)
    (STATE / "tests.json").write_text(json.dumps({"seconds": {k: round(v, 1) for k, v in _seconds.items()}}))


def _log_folder(tmp_path: Path) -> Path:
    """A host folder the container's user may write into."""
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o777)
    return out


def _assert_mission_succeeded(out: Path, returncode: int, output: str) -> None:
    """The exit code, the summary and the decision log all say: target reached."""
    assert returncode == 0, f"policy container exited {returncode}:\n{output[-4000:]}"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "success" and summary["exit_code"] == 0 and summary["lockstep"], summary
    records = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert len(records) == summary["decisions"] > 100, (len(records), summary)
    assert [r["step"] for r in records] == list(range(len(records))), "decision steps not consecutive"
    config = get_scenario("static")
    last = records[-1]
    distance_m = math.hypot(last["own"]["north_m"] - last["target"][0], last["own"]["east_m"] - last["target"][1])
    # success is declared within one decision step of the last decision
    reach_m = config.success_radius_m + config.v_max_m_s * config.dt_s
    assert distance_m <= reach_m, f"last decision {distance_m:.0f} m from the target (> {reach_m:.0f} m)"
    assert (out / "flight.tlog").stat().st_size > 0


@SET_UP_TIMEOUT
def test_compose_stack_flies_a_whole_mission_and_the_policy_exits_0(stack: Stack, tmp_path: Path) -> None:
    out = _log_folder(tmp_path)
    project = f"icsrl-test-{os.getpid()}"
    env = {
        **os.environ,
        "ICSRL_VEHICLE_IMAGE": stack.vehicle,
        "ICSRL_POLICY_IMAGE": stack.policy,
        "ICSRL_BROKER_IMAGE": stack.broker,
        "ICSRL_OUT": str(out),
        "ICSRL_SEED": str(SEED),
    }
    compose = [*stack.compose, "-f", str(COMPOSE_FILE), "-p", project]
    start = time.monotonic()
    try:
        done = subprocess.run(
            [*compose, "up", "--no-build", "--exit-code-from", "policy"],
            capture_output=True,
            text=True,
            env=env,
            timeout=MISSION_WALL_S,
        )
    finally:
        subprocess.run([*compose, "down", "--volumes", "--timeout", "5"], capture_output=True, env=env, timeout=120)
    _seconds["compose mission"] = time.monotonic() - start
    _assert_mission_succeeded(out, done.returncode, done.stdout + done.stderr)
    # the policy streamed its decisions to the stack's broker (--publish mqtt://broker:1883/icsrl)
    publish = json.loads((out / "summary.json").read_text())["mqtt"]["publish"]
    assert publish["connects"] >= 1 and publish["published"] > 100, publish


def _tlog_autopilots(tlog: Path) -> set[int]:
    """The MAV_AUTOPILOT values of the vehicle's (system 1's) HEARTBEATs in a tlog."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    autopilots: set[int] = set()
    while (msg := log.recv_match(type="HEARTBEAT")) is not None:
        if msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
            autopilots.add(msg.autopilot)
    return autopilots


@SET_UP_TIMEOUT
def test_compose_stack_on_arducopter_sitl_flies_a_mission_and_the_policy_exits_0(stack: Stack, tmp_path: Path) -> None:
    arducopter = _arducopter_image(stack)
    out = _log_folder(tmp_path)
    project = f"icsrl-ardu-test-{os.getpid()}"
    env = {
        **os.environ,
        "ICSRL_ARDUCOPTER_IMAGE": arducopter,
        "ICSRL_POLICY_IMAGE": stack.policy,
        "ICSRL_BROKER_IMAGE": stack.broker,
        "ICSRL_OUT": str(out),
        "ICSRL_SEED": str(ARDUCOPTER_SEED),
        "ICSRL_SCENARIO": "static",
        "ICSRL_SPEEDUP": "5",
    }
    compose = [*stack.compose, "-f", str(ARDUCOPTER_COMPOSE_FILE), "-p", project]
    start = time.monotonic()
    try:
        done = subprocess.run(
            [*compose, "up", "--no-build", "--exit-code-from", "policy"],
            capture_output=True,
            text=True,
            env=env,
            timeout=MISSION_WALL_S,
        )
    finally:
        subprocess.run([*compose, "down", "--volumes", "--timeout", "5"], capture_output=True, env=env, timeout=120)
    _seconds["compose mission on ArduCopter"] = time.monotonic() - start
    output = done.stdout + done.stderr
    assert done.returncode == 0, f"policy container exited {done.returncode}:\n{output[-6000:]}"
    # what the policy container printed: the mission's outcome line (icsrl fly, docs/fly.md)
    outcome = [line for line in output.splitlines() if "fly: outcome:" in line]
    assert len(outcome) == 1 and "fly: outcome: success after" in outcome[0], output[-6000:]
    # ArduPilot's own start-up lines: the autopilot served the policy's connection
    assert "Starting sketch 'ArduCopter'" in output and "Connection on serial port 5760" in output, output[-6000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "success" and summary["exit_code"] == 0, summary
    assert summary["connect"] == "tcp:arducopter:5760" and summary["lockstep"] is False, summary
    # the mission is flown scaled to what ArduCopter flies (WPNAV_SPEED over the scenario's v_max)
    assert 0 < summary["scale"] < 1, summary
    records = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert len(records) == summary["decisions"] > 100, (len(records), summary)
    assert [r["step"] for r in records] == list(range(len(records))), "decision steps not consecutive"
    # the vehicle in the flight log is ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA = 3), not sim_vehicle
    assert _tlog_autopilots(out / "flight.tlog") == {3}
    publish = summary["mqtt"]["publish"]
    assert publish["connects"] >= 1 and publish["published"] > 100, publish


def _image_size(image: str) -> int:
    inspect = ["docker", "image", "inspect", "--format", "{{.Size}}", image]
    return int(subprocess.run(inspect, capture_output=True, text=True, check=True).stdout)


@SET_UP_TIMEOUT
def test_arducopter_image_holds_the_autopilot_on_the_base_and_nothing_else(stack: Stack) -> None:
    arducopter = _arducopter_image(stack)
    script = (
        "ls /opt/arducopter; /opt/arducopter/arducopter --help >/dev/null && echo runs; "
        "[ -e /opt/venv ] || echo no-venv; id -u; pwd"
    )
    done = subprocess.run(
        ["docker", "run", "--rm", "--entrypoint", "/bin/sh", arducopter, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["arducopter", "copter.parm", "runs", "no-venv", "10003", "/var/lib/arducopter"]
    # the base's layers, then only the autopilot's: the binary (4.3 MB), its defaults and its user
    base = "icsrl-mav/base:bookworm"
    layers, base_layers = _layers(arducopter), _layers(base)
    assert layers[: len(base_layers)] == base_layers
    added_mb = (_image_size(arducopter) - _image_size(base)) / 1e6
    assert 4 < added_mb < 10, f"the ArduCopter image adds {added_mb:.1f} MB to its base"


@SET_UP_TIMEOUT
def test_arducopter_turns_healthy_without_a_connection_then_serves_mavlink_and_stops_on_sigterm(stack: Stack) -> None:
    from pymavlink import mavutil

    arducopter = _arducopter_image(stack)
    run = ["docker", "run", "-d", "--rm", "-p", "127.0.0.1::5760", arducopter]
    started = subprocess.run(run, capture_output=True, text=True, timeout=120)
    assert started.returncode == 0, started.stderr
    container = started.stdout.strip()
    try:
        status = _wait_healthy(container)
        log = subprocess.run(["docker", "logs", container], capture_output=True, text=True).stdout
        assert status == "healthy", f"health {status!r}; its log: {log[-2000:]}"
        # the health check connects to nothing: the simulation still waits for its first client
        assert "Waiting for connection" in log and "Connection on serial port" not in log, log
        port = subprocess.run(["docker", "port", container, "5760"], capture_output=True, text=True).stdout
        link = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port.split(':')[-1].strip()}", source_system=250)
        try:
            heartbeat = link.wait_heartbeat(timeout=30)
        finally:
            link.close()
        assert heartbeat is not None and heartbeat.autopilot == 3, heartbeat  # MAV_AUTOPILOT_ARDUPILOTMEGA
        assert _wait_healthy(container) == "healthy"
        start = time.monotonic()
        stop = subprocess.run(["docker", "stop", "--time", "20", container], capture_output=True, timeout=60)
        assert stop.returncode == 0 and time.monotonic() - start < 10, "ArduCopter did not stop on SIGTERM"
    finally:
        subprocess.run(["docker", "rm", "-f", container], capture_output=True, timeout=120)


@SET_UP_TIMEOUT
def test_policy_container_flies_a_vehicle_outside_compose(stack: Stack, tmp_path: Path) -> None:
    out = _log_folder(tmp_path)
    argv = [sys.executable, "-m", "sim_vehicle"]
    start = time.monotonic()
    with VehicleProcess(argv, "--lockstep", "--seed", str(SEED), "--epoch", "1700000000") as vehicle:
        # The way a user points the image at their own SITL: host networking, --connect to its port.
        docker = ["docker", "run", "--rm", "--init", "--network", "host", "-v", f"{out}:/out", stack.policy]
        fly = ["fly", "--connect", vehicle.address, "--seed", str(SEED), "--on-exit", "land"]
        done = subprocess.run(
            [*docker, *fly, "--log", "/out", "--json", "/out/summary.json"],
            capture_output=True,
            text=True,
            timeout=MISSION_WALL_S,
        )
    _seconds["external vehicle mission"] = time.monotonic() - start
    _assert_mission_succeeded(out, done.returncode, done.stdout + done.stderr + "".join(vehicle.output))


def _wait_healthy(container: str, wall_s: float = 120.0) -> str:
    """The container's health status once it is no longer ``starting`` (or at the wall cap)."""
    deadline = time.monotonic() + wall_s
    status = "starting"
    while time.monotonic() < deadline:
        inspect = ["docker", "inspect", "--format", "{{.State.Health.Status}}", container]
        status = subprocess.run(inspect, capture_output=True, text=True).stdout.strip()
        if status not in ("starting", ""):
            return status
        time.sleep(0.5)
    return status


@SET_UP_TIMEOUT
def test_vehicle_and_broker_images_report_healthy_by_their_own_health_checks(stack: Stack) -> None:
    started: list[str] = []
    try:
        for image in (stack.vehicle, stack.broker):
            run = subprocess.run(["docker", "run", "-d", "--rm", image], capture_output=True, text=True, timeout=120)
            assert run.returncode == 0, run.stderr
            started.append(run.stdout.strip())
        for container, image in zip(started, (stack.vehicle, stack.broker), strict=True):
            status = _wait_healthy(container)
            log = subprocess.run(["docker", "logs", container], capture_output=True, text=True)
            assert status == "healthy", f"{image}: health {status!r}; its log: {(log.stdout + log.stderr)[-2000:]}"
    finally:
        for container in started:
            subprocess.run(["docker", "rm", "-f", container], capture_output=True, timeout=120)


def python_in_policy_image(stack: Stack, script: str) -> list[str]:
    """``python -c script`` in the policy image; its output's words (it must exit 0)."""
    done = subprocess.run(
        ["docker", "run", "--rm", "--entrypoint", "python", stack.policy, "-c", script],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.split()


@SET_UP_TIMEOUT
def test_policy_image_holds_cpu_torch_and_no_dev_tools(stack: Stack) -> None:
    script = (
        "import importlib.util as u, torch; "
        "print(torch.__version__, torch.cuda.is_available(), "
        "[m for m in ('pytest', 'ruff', 'filterpy', 'MAVProxy') if u.find_spec(m)])"
    )
    assert python_in_policy_image(stack, script) == ["2.13.0+cpu", "False", "[]"]


@SET_UP_TIMEOUT
def test_policy_image_is_slim_and_imports_every_runtime_requirement(stack: Stack) -> None:
    # docker/policy.Dockerfile removes torch's headers and C++ tests and the packages' test suites
    modules = ["numpy", "scipy", "gymnasium", "torch", "safetensors", "pymavlink", "matplotlib", "tqdm"]
    modules += ["aiomqtt", "onnx", "onnxruntime", "icsrl_mav.agents", "icsrl_mav.cli"]
    script = (
        "import importlib, os, torch; "
        f"[importlib.import_module(m) for m in {modules!r}]; "
        "root = os.path.dirname(torch.__file__); "
        "print(sorted(d for d in ('include', 'test', 'share') if os.path.exists(os.path.join(root, d))), "
        "os.listdir(os.path.join(root, 'bin')))"
    )
    assert python_in_policy_image(stack, script) == ["[]", "['torch_shm_manager']"]


def _layers(image: str) -> list[str]:
    inspect = ["docker", "image", "inspect", "--format", "{{json .RootFS.Layers}}", image]
    return json.loads(subprocess.run(inspect, capture_output=True, text=True, check=True).stdout)


@SET_UP_TIMEOUT
def test_vehicle_and_policy_images_share_the_base_and_dependency_layers(stack: Stack) -> None:
    # the base, the vehicle's requirement list, /opt/venv with numpy and pymavlink (the Dockerfiles' shared start)
    vehicle, policy = _layers(stack.vehicle), _layers(stack.policy)
    assert vehicle[:3] == policy[:3], (vehicle, policy)
    assert vehicle[3] != policy[3]


@SET_UP_TIMEOUT
def test_vehicle_image_holds_no_torch(stack: Stack) -> None:
    script = "import importlib.util as u; print(u.find_spec('torch') is None, u.find_spec('pymavlink') is not None)"
    done = subprocess.run(
        ["docker", "run", "--rm", "--entrypoint", "python", stack.vehicle, "-c", script],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "True"], done.stdout


def test_set_up_reports_a_daemon_it_cannot_reach_as_the_reason_to_skip(tmp_path: Path) -> None:
    if subprocess.run(["pgrep", "-x", "dockerd"], capture_output=True).returncode != 0:
        pytest.skip("no dockerd runs here to be unreachable (the set-up would start one)")
    env = {**os.environ, "ICSRL_CONTAINERS_STATE": str(tmp_path), "DOCKER_HOST": f"unix://{tmp_path}/none.sock"}
    script = ["bash", str(ROOT / "scripts" / "containers.sh"), "prepare"]
    done = subprocess.run(script, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr  # the test run goes on; the container tests skip
    status = json.loads((tmp_path / "prepare.json").read_text())
    assert status["available"] is False and status["failed_step"] == "daemon", status
    assert "does not answer" in status["reason"] and "none.sock" in status["reason"], status
    with pytest.raises(pytest.skip.Exception, match="docker cannot run here: daemon: a dockerd runs"):
        _stack_from_status(status)
    with pytest.raises(pytest.fail.Exception, match="step 'images' failed: images: docker build"):
        _stack_from_status({**status, "available": True, "failed_step": "images", "reason": "images: docker build"})


def test_set_up_without_an_arducopter_build_gives_the_reason_to_skip(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("ICSRL_SITL_BUNDLES", "ICSRL_ARDUCOPTER_SITL")}
    env.update({"ICSRL_CONTAINERS_STATE": str(tmp_path), "PYTHON": sys.executable})
    script = ["bash", str(ROOT / "scripts" / "containers.sh"), "arducopter"]
    done = subprocess.run(script, capture_output=True, text=True, env=env, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr  # no image, no failure: its tests skip
    reason = (tmp_path / "arducopter.missing").read_text().strip()
    assert reason.startswith("no ArduCopter SITL: ICSRL_ARDUCOPTER_SITL is not set"), reason
    assert "ICSRL_SITL_BUNDLES" in reason and reason in done.stdout
    with pytest.raises(pytest.skip.Exception, match="no ArduCopter SITL image: no ArduCopter SITL"):
        _arducopter_image(Stack("vehicle", "policy", "broker", [], None, reason))


# --- the image helpers on the host (no docker needed) ------------------------------------------
def test_heartbeat_check_passes_on_a_vehicle_and_names_a_closed_port() -> None:
    check = [sys.executable, str(ROOT / "docker" / "heartbeat_check.py")]
    with VehicleProcess([sys.executable, "-m", "sim_vehicle"], "--lockstep") as vehicle:
        ok = subprocess.run([*check, f"127.0.0.1:{vehicle.port}", "--timeout", "30"], capture_output=True, text=True)
        port = vehicle.port
    assert ok.returncode == 0, ok.stderr
    closed = subprocess.run([*check, f"127.0.0.1:{port}", "--timeout", "5"], capture_output=True, text=True)
    assert closed.returncode == 1
    assert f"tcp:127.0.0.1:{port} refused the connection" in closed.stderr


def test_requirements_lists_pyproject_dependencies_and_refuses_unknown_names(tmp_path: Path) -> None:
    script = [sys.executable, str(ROOT / "docker" / "requirements.py"), str(ROOT / "pyproject.toml")]
    everything = subprocess.run(script, capture_output=True, text=True, check=True).stdout.split()
    assert "torch==2.13.0" in everything
    vehicle = subprocess.run([*script, "numpy", "pymavlink"], capture_output=True, text=True, check=True).stdout
    assert [line.split(">")[0] for line in vehicle.split()] == ["numpy", "pymavlink"]
    unknown = subprocess.run([*script, "tensorflow"], capture_output=True, text=True)
    assert unknown.returncode == 2 and "tensorflow not in" in unknown.stderr
