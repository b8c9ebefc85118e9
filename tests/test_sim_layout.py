"""The vehicle's shape: parts of a size one can read, no import cycles, the personality chosen once,
and no command line or policy code loaded by running the vehicle."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle.ardupilot import ArduPilot
from sim_vehicle.config import VehicleConfig
from sim_vehicle.params import PX4_SPECS, SPECS
from sim_vehicle.px4 import Px4
from sim_vehicle.vehicle import PERSONALITIES, Vehicle

SIM_VEHICLE_DIR = Path(__file__).resolve().parent.parent / "sim_vehicle"
MAX_CLASS_LINES = 450
MAX_FUNCTION_LINES = 150


def _modules() -> dict[str, ast.Module]:
    return {f"sim_vehicle.{p.stem}": ast.parse(p.read_text()) for p in sorted(SIM_VEHICLE_DIR.glob("*.py"))}


def test_no_class_over_450_lines_and_no_function_over_150_lines() -> None:
    too_long = []
    for name, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1  # type: ignore[operator]
                limit = MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES
                if lines > limit:
                    too_long.append(f"{name}.{node.name}: {lines} lines (> limit {limit})")
    assert not too_long, too_long


def test_sim_vehicle_modules_import_each_other_without_cycles() -> None:
    """Every import counts, function-level ones included."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, tree in modules.items():
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d in modules and d != name}

    def cycle_from(start: str) -> list[str] | None:
        stack = [(start, [start])]
        while stack:
            node, path = stack.pop()
            for dep in graph[node]:
                if dep == start:
                    return [*path, start]
                if dep not in path:
                    stack.append((dep, [*path, dep]))
        return None

    cycles = [c for c in (cycle_from(m) for m in graph) if c]
    assert not cycles, " ; ".join(" -> ".join(c) for c in cycles)


def test_running_the_vehicle_loads_no_command_line_and_no_policy() -> None:
    code = (
        "import sys, sim_vehicle.cli, sim_vehicle.server, sim_vehicle.vehicle\n"
        "print(' '.join(m for m in sys.modules if m.startswith(('icsrl_mav', 'torch'))))"
    )
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    bad = [m for m in loaded.stdout.split() if m.startswith(("icsrl_mav.commands", "icsrl_mav.cli", "torch"))]
    bad += [m for m in loaded.stdout.split() if m.split(".")[1:2] in (["agents"], ["intent"], ["tracking"])]
    assert not bad, f"running the vehicle loads {bad}"


def test_the_vehicle_asks_its_personality_and_never_which_one_it_is() -> None:
    """No ``self.px4`` branches: the name ``px4`` appears once in vehicle.py, as a key of PERSONALITIES."""
    tree = ast.parse((SIM_VEHICLE_DIR / "vehicle.py").read_text())
    attrs = [ast.unparse(n) for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr.startswith("px4")]
    names = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Constant) and n.value in ("px4", "ardupilot")]
    assert not attrs, f"vehicle.py asks which personality it is: {attrs}"
    assert len(names) == 2, f"personality names in vehicle.py on lines {names} (expected the registry's two keys)"


@pytest.mark.parametrize(
    ("autopilot", "personality", "specs"), [("ardupilot", ArduPilot, SPECS), ("px4", Px4, PX4_SPECS)]
)
def test_the_personality_is_chosen_once_from_the_configuration(autopilot: str, personality: type, specs: tuple) -> None:
    v = Vehicle(VehicleConfig(autopilot=autopilot))
    assert PERSONALITIES[autopilot] is personality and isinstance(v.autopilot, personality)
    assert v.params.specs == specs
    autopilot_id = mav.MAV_AUTOPILOT_PX4 if autopilot == "px4" else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert v.heartbeat().autopilot == autopilot_id
