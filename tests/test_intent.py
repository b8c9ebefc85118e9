"""Intent model: dataset shapes, feature frame, metrics, a short training run, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from icsrl_mav.cli import main as cli_main
from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.intent.dataset import RolloutConfig, collect
from icsrl_mav.intent.evaluate import prediction_errors, summarise
from icsrl_mav.intent.features import (
    FEATURE_NAMES,
    IntentLayout,
    build_features,
    cv_positions,
    decode_positions,
    encode_targets,
)
from icsrl_mav.intent.metrics import PA_HORIZON_S, PA_RADIUS_M, displacement_errors, score
from icsrl_mav.intent.model import IntentLSTM, IntentModelConfig
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.intent.train import TrainConfig, train
from icsrl_mav.scenario import get_scenario

SHORT = RolloutConfig(max_steps=120)


@pytest.fixture(scope="module")
def small_dataset():
    return collect(
        get_scenario("static"), 3, seed=5, layout=IntentLayout(window_steps=8, horizon_steps=5), rollout=SHORT
    )


def test_dataset_shapes_and_windows_line_up(small_dataset) -> None:
    ds = small_dataset
    k = get_scenario("static").n_hostiles
    assert ds.track.shape[0] == 3 * k and ds.track.shape[2] == 4 and ds.own.shape == ds.track.shape
    assert ds.truth.shape == (*ds.track.shape[:2], 2) and ds.mode.shape == ds.track.shape[:2]
    t = ds.index[:, 1]
    assert (t >= 7).all() and (t + 5 < ds.lengths[ds.index[:, 0]]).all()
    track, own, future = ds.windows(np.arange(10))
    assert track.shape == (10, 8, 4) and own.shape == (10, 8, 4) and future.shape == (10, 5, 2)
    traj, t0 = ds.index[3]
    np.testing.assert_array_equal(track[3, -1], ds.track[traj, t0])
    np.testing.assert_array_equal(future[3, 0], ds.truth[traj, t0 + 1])
    # The tracker follows the truth to within the sensor noise.
    err = np.linalg.norm(ds.track[traj, : ds.lengths[traj], :2] - ds.truth[traj, : ds.lengths[traj]], axis=1)
    assert np.median(err) < 10.0
    assert ds.future_modes(np.arange(4)).shape == (4, 6)


def test_dataset_is_deterministic_for_a_seed(small_dataset) -> None:
    again = collect(get_scenario("static"), 3, seed=5, layout=small_dataset.layout, rollout=SHORT)
    np.testing.assert_array_equal(again.track, small_dataset.track)
    np.testing.assert_array_equal(again.index, small_dataset.index)
    other = collect(get_scenario("static"), 3, seed=6, layout=small_dataset.layout, rollout=SHORT)
    assert not np.array_equal(other.truth[:, 0], small_dataset.truth[:, 0])


def test_features_are_invariant_to_rotating_and_shifting_the_scene() -> None:
    rng = np.random.default_rng(0)
    track = np.cumsum(rng.normal(0, 5, (2, 6, 4)), axis=1)
    own = track + rng.normal(0, 800, (2, 6, 4))
    angle = 0.7
    r = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def move(x: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[..., :2] = x[..., :2] @ r.T + np.array([1234.0, -567.0])
        out[..., 2:] = x[..., 2:] @ r.T
        return out

    f1, _ = build_features(track, own)
    f2, _ = build_features(move(track), move(own))
    assert f1.shape == (2, 6, len(FEATURE_NAMES))
    np.testing.assert_allclose(f1, f2, atol=1e-4)
    np.testing.assert_allclose(f1[:, -1, :2], 0.0, atol=1e-6)  # the anchor is the latest position
    np.testing.assert_allclose(f1[:, -1, 3], 0.0, atol=1e-6)  # and its velocity lies on the x axis


def test_targets_decode_back_and_zero_output_is_the_cv_forecast() -> None:
    rng = np.random.default_rng(1)
    track = rng.normal(0, 100, (3, 4, 4))
    _, rot = build_features(track, track + 100)
    lead = np.array([1.0, 2.0, 3.0])
    future = rng.normal(0, 100, (3, 3, 2))
    targets = encode_targets(future, track[:, -1], rot, lead)
    np.testing.assert_allclose(decode_positions(targets, track[:, -1], rot, lead), future, atol=1e-3)
    np.testing.assert_allclose(
        decode_positions(np.zeros((3, 3, 2)), track[:, -1], rot, lead), cv_positions(track[:, -1], lead)
    )


def test_metrics_definitions() -> None:
    errors = np.array([[1.0, 3.0, 30.0], [2.0, 4.0, 10.0]])
    s = score(errors, 2, 25.0)
    assert s.pa == 0.5 and s.fde_m == 20.0 and s.ade_m == pytest.approx(50.0 / 6)
    s1 = score(errors, 0, 1.5)
    assert s1.pa == 0.5 and s1.ade_m == 1.5
    assert displacement_errors(np.zeros((1, 1, 2)), np.array([[[3.0, 4.0]]]))[0, 0] == 5.0
    with pytest.raises(ConfigError):
        IntentLayout(horizon_steps=5).horizon_index(6.0)
    assert IntentLayout(horizon_steps=5).horizon_index(5.0) == 4


def test_short_training_drops_the_loss_and_beats_last_position() -> None:
    config = get_scenario("static")
    layout = IntentLayout(window_steps=8, horizon_steps=5)
    train_set = collect(config, 6, seed=11, layout=layout, rollout=RolloutConfig(max_steps=200), stride=2)
    held_out = collect(config, 2, seed=12, layout=layout, rollout=RolloutConfig(max_steps=200))
    result = train(
        train_set,
        IntentModelConfig(hidden_size=16, horizon_steps=5),
        TrainConfig(steps=200, batch_size=256, lr=5e-3, val_every=50, val_samples=2000, seed=0),
    )
    assert result.final_loss < 0.8 * result.first_loss
    summary = summarise(
        prediction_errors(IntentPredictor(result.model, layout), held_out), held_out, PA_HORIZON_S, PA_RADIUS_M
    )
    assert summary["ade_m"] < 0.5 * summary["last_position"]["ade_m"]
    assert summary["pa"] > summary["last_position"]["pa"]
    assert (
        summary["samples"] == len(held_out)
        and summary["horizon_s"] == PA_HORIZON_S
        and summary["radius_m"] == PA_RADIUS_M
    )


def test_predictor_is_deterministic_and_checks_inputs() -> None:
    torch.manual_seed(0)
    model = IntentLSTM(IntentModelConfig(hidden_size=8, horizon_steps=4))
    with torch.no_grad():
        model.head.weight.normal_()
    predictor = IntentPredictor(model, IntentLayout(window_steps=5, horizon_steps=4))
    rng = np.random.default_rng(0)
    track = rng.normal(0, 50, (3, 5, 4))
    own = rng.normal(0, 500, (3, 5, 4))
    a = predictor.predict(track, own)
    b = predictor.predict(track.copy(), own.copy())
    np.testing.assert_array_equal(a.positions_m, b.positions_m)
    assert a.positions_m.shape == (3, 4, 2) and a.next_step_m.shape == (3, 2) and a.at(4.0).shape == (3, 2)
    assert a.next_heading_rad.shape == (3,)
    with pytest.raises(InputError):
        predictor.predict(track[:, :4], own[:, :4])
    track[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        predictor.predict(track, own)


def test_cli_train_then_evaluate_writes_the_documented_keys(tmp_path: Path) -> None:
    out = tmp_path / "intent"
    rc = cli_main(
        ["train-intent", "--episodes", "2", "--seed", "3", "--out", str(out), "--steps", "20", "--hidden-size", "8",
         "--window", "6", "--horizon-steps", "5", "--batch-size", "64", "--no-progress"]
    )  # fmt: skip
    assert rc == 0 and (out / "model.safetensors").is_file() and (out / "checkpoint.json").is_file()
    meta = json.loads((out / "checkpoint.json").read_text())
    assert meta["seed"] == 3 and meta["scenario_digest"] == get_scenario("static").digest()
    assert meta["command"].startswith("icsrl") and meta["metrics"]["training"]["train_samples"] > 0
    path = tmp_path / "eval.json"
    rc = cli_main(
        ["evaluate-intent", "--checkpoint", str(out), "--episodes", "2", "--seed", "4", "--horizon", "3",
         "--radius", "20", "--json", str(path), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    result = json.loads(path.read_text())
    for key in ("pa", "ade_m", "fde_m"):
        assert isinstance(result[key], float)
        assert isinstance(result["kf_cv"][key], float) and isinstance(result["last_position"][key], float)
    assert result["horizon_s"] == 3.0 and result["radius_m"] == 20.0 and result["samples"] > 0
    assert cli_main(["evaluate-intent", "--checkpoint", str(out), "--horizon", "7", "--episodes", "1"]) == 2


SHIPPED = Path(__file__).resolve().parents[1] / "policies" / "intent"


def _shipped_summary(episodes: int, seed: int, max_steps: int | None) -> dict:
    predictor = IntentPredictor.load(SHIPPED)
    rollout = RolloutConfig(max_steps=max_steps)
    data = collect(get_scenario("static"), episodes, seed, predictor.layout, rollout=rollout)
    return summarise(prediction_errors(predictor, data), data, PA_HORIZON_S, PA_RADIUS_M)


def test_shipped_model_is_small_loads_and_beats_the_filter_deterministically() -> None:
    size = sum(p.stat().st_size for p in SHIPPED.iterdir())
    assert size < 1_000_000, f"policies/intent is {size} bytes"
    first = _shipped_summary(3, seed=2001, max_steps=300)
    again = _shipped_summary(3, seed=2001, max_steps=300)
    assert first == again
    assert first["ade_m"] < 0.85 * first["kf_cv"]["ade_m"], (first["ade_m"], first["kf_cv"]["ade_m"])
    assert first["pa"] >= 0.9


@pytest.mark.slow
def test_shipped_model_meets_the_targets_on_held_out_seeds() -> None:
    result = _shipped_summary(40, seed=3000, max_steps=None)
    assert result["pa"] >= 0.90
    assert result["ade_m"] <= 0.75 * result["kf_cv"]["ade_m"], (result["ade_m"], result["kf_cv"]["ade_m"])


def test_training_is_deterministic_for_a_seed(small_dataset) -> None:
    def run() -> dict[str, torch.Tensor]:
        cfg = TrainConfig(steps=15, batch_size=64, val_every=5, val_samples=200, seed=4)
        return train(small_dataset, IntentModelConfig(hidden_size=8, horizon_steps=5), cfg).model.state_dict()

    a, b = run(), run()
    assert all(torch.equal(a[k], b[k]) for k in a)
