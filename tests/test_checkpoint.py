"""Checkpoints: safetensors + JSON round trip, integrity, and mismatch messages that name the field."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch
from torch import nn

from icsrl_mav.checkpoint import (
    META_FILE,
    CheckpointMeta,
    describe_differences,
    load_checkpoint,
    load_state,
    read_meta,
    save_checkpoint,
)
from icsrl_mav.errors import CheckpointError
from icsrl_mav.intent.features import IntentLayout
from icsrl_mav.intent.model import IntentLSTM, IntentModelConfig
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.scenario import get_scenario

LAYOUT = {"features": ["a", "b", "c"], "window_steps": 4}


def _meta(**changes: object) -> CheckpointMeta:
    base = {
        "model_class": "tests.Net",
        "model_config": {"hidden": 8, "layers": 2, "dims": [3, 8, 2]},
        "observation_layout": LAYOUT,
        "scenario_digest": get_scenario("static").digest(),
        "command": "icsrl train-test --seed 7",
        "seed": 7,
        "metrics": {"loss": 0.25},
    }
    return CheckpointMeta(**(base | changes))  # type: ignore[arg-type]


def test_round_trip_keeps_tensors_and_metadata_for_several_groups(tmp_path: Path) -> None:
    torch.manual_seed(0)
    experts = {"navigation": nn.Linear(3, 4), "stealth": nn.Linear(3, 4), "stats": {"mean": torch.arange(3.0)}}
    save_checkpoint(tmp_path, experts, _meta())
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        META_FILE,
        "navigation.safetensors",
        "stats.safetensors",
        "stealth.safetensors",
    ]
    ckpt = load_checkpoint(
        tmp_path, model_class="tests.Net", model_config={"hidden": 8, "layers": 2, "dims": [3, 8, 2]}
    )
    assert ckpt.meta == _meta(package_version=ckpt.meta.package_version)
    assert ckpt.meta.package_version != "" and ckpt.meta.seed == 7
    restored = nn.Linear(3, 4)
    ckpt.load_into(restored, "stealth")
    for name, tensor in experts["stealth"].state_dict().items():
        assert torch.equal(restored.state_dict()[name], tensor)
    assert torch.equal(ckpt.groups["stats"]["mean"], torch.arange(3.0))
    assert json.loads((tmp_path / META_FILE).read_text())["format"] == "icsrl-checkpoint/1"


def test_architecture_mismatch_names_each_differing_field(tmp_path: Path) -> None:
    save_checkpoint(tmp_path, {"model": nn.Linear(3, 4)}, _meta())
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(tmp_path, model_class="tests.Other", model_config={"hidden": 16, "layers": 2, "dims": [3, 8]})
    text = str(err.value)
    assert "model_class: checkpoint has 'tests.Net', expected 'tests.Other'" in text
    assert "model_config.hidden: checkpoint has 8, expected 16" in text
    assert "model_config.dims: checkpoint has 3 entries" in text
    assert "layers" not in text  # equal fields are not reported


def test_observation_layout_and_scenario_mismatch(tmp_path: Path) -> None:
    save_checkpoint(tmp_path, {"model": nn.Linear(3, 4)}, _meta())
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(
            tmp_path,
            observation_layout={"features": ["a", "x", "c"], "window_steps": 4, "dt_s": 1.0},
            scenario_digest="0123456789abcdef",
        )
    text = str(err.value)
    assert "observation_layout.features[1]: checkpoint has 'b', expected 'x'" in text
    assert "observation_layout.dt_s: checkpoint has no such field, expected 1.0" in text
    assert re.search(r"scenario_digest: checkpoint has '[0-9a-f]{16}', expected '0123456789abcdef'", text)


def test_tensor_shape_mismatch_and_corruption_are_reported(tmp_path: Path) -> None:
    save_checkpoint(tmp_path, {"model": nn.Linear(3, 4)}, _meta())
    ckpt = load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match=r"tensor 'weight': checkpoint shape \(4, 3\), module shape \(5, 3\)"):
        ckpt.load_into(nn.Linear(3, 5))
    with pytest.raises(CheckpointError, match="no tensor group 'critic'"):
        ckpt.load_into(nn.Linear(3, 4), "critic")
    with pytest.raises(CheckpointError, match="missing tensor 'extra'"):

        class Bigger(nn.Linear):
            def __init__(self) -> None:
                super().__init__(3, 4)
                self.extra = nn.Parameter(torch.zeros(1))

        load_state(Bigger(), ckpt.groups["model"])
    data = bytearray((tmp_path / "model.safetensors").read_bytes())
    data[-1] ^= 0xFF
    (tmp_path / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="not a checkpoint"):
        read_meta(tmp_path / "nowhere")


def test_describe_differences_is_empty_for_equal_values() -> None:
    a = {"x": [1, 2.0, {"y": "z"}], "b": True}
    assert describe_differences(a, json.loads(json.dumps(a))) == []
    assert describe_differences({"b": True}, {"b": 1}) == ["b: checkpoint has True, expected 1"]


def test_intent_predictor_round_trip_and_layout_mismatch(tmp_path: Path) -> None:
    torch.manual_seed(1)
    layout = IntentLayout(window_steps=6, horizon_steps=3)
    model = IntentLSTM(IntentModelConfig(hidden_size=8, horizon_steps=3))
    with torch.no_grad():
        model.head.weight.normal_()  # a non-trivial output
    predictor = IntentPredictor(model, layout)
    predictor.save(tmp_path, scenario_digest="d" * 16, command="test", seed=1, metrics={"pa": 0.5})
    loaded = IntentPredictor.load(tmp_path)
    track = torch.randn(4, 6, 4, generator=torch.Generator().manual_seed(2)).numpy() * 50
    own = track + 500.0
    assert (loaded.predict(track, own).positions_m == predictor.predict(track, own).positions_m).all()
    assert loaded.meta is not None and loaded.meta.metrics == {"pa": 0.5}
    with pytest.raises(CheckpointError, match=r"observation_layout\.window_steps: checkpoint has 6, expected 8"):
        IntentPredictor.load(tmp_path, layout=IntentLayout(window_steps=8, horizon_steps=3))


def test_no_pickle_in_the_checkpoint_path() -> None:
    root = Path(__file__).resolve().parents[1] / "icsrl_mav"
    files = [root / "checkpoint.py", *sorted((root / "intent").glob("*.py")), *sorted((root / "tracking").glob("*.py"))]
    for path in files:
        text = path.read_text()
        assert "torch.load(" not in text and "import pickle" not in text, path
