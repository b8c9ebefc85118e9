"""The vehicle's shape: the personality chosen once, and no command line or policy code loaded by running
the vehicle. Its import cycles and the size of its parts are checked with the rest of the code, in
tests/test_import_graph.py."""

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
