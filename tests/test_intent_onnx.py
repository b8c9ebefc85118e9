"""The intent model's ONNX Runtime inference path (intent/onnx_graph.py) against its torch module.

The shipped checkpoint's path is also compared on real and random windows in
tests/test_agents_inference.py; here: graphs of other shapes (two layers, another width and
horizon), batch invariance (what lets a decision in flight equal the same decision in a batched
evaluation) and the copy of the weights.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icsrl_mav.intent.features import IntentLayout
from icsrl_mav.intent.model import IntentLSTM, IntentModelConfig
from icsrl_mav.intent.onnx_graph import OnnxIntentNetwork
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.methods import REPO_ROOT

TOLERANCE = 1e-5
"""The issue's agreement bound with torch (network outputs are corrections in units of 10 m)."""


def _model(layers: int, hidden: int, horizon: int, seed: int = 0) -> IntentLSTM:
    torch.manual_seed(seed)
    model = IntentLSTM(IntentModelConfig(hidden_size=hidden, num_layers=layers, horizon_steps=horizon))
    with torch.no_grad():  # the head starts at zero (the CV forecast): give it weights to compare
        model.head.weight.normal_(0, 0.5)
        model.head.bias.normal_(0, 0.5)
    return model.eval()


@pytest.mark.parametrize(("layers", "hidden", "horizon"), [(1, 8, 3), (2, 16, 5), (1, 64, 10)])
def test_the_graph_computes_the_module_forward(layers: int, hidden: int, horizon: int) -> None:
    model = _model(layers, hidden, horizon)
    network = OnnxIntentNetwork(model)
    feats = torch.randn(7, 12, model.config.input_size) * 2.0
    with torch.no_grad():
        reference = model(feats).numpy()
    out = network(np.ascontiguousarray(feats.numpy().swapaxes(0, 1)))
    assert out.shape == (7, horizon, 2) and out.dtype == np.float32
    np.testing.assert_allclose(out, reference, rtol=0, atol=TOLERANCE)
    assert np.abs(reference).max() > 0.1  # the comparison is not between zeros


def test_a_window_gives_the_same_prediction_alone_and_in_a_batch() -> None:
    predictor = IntentPredictor.load(REPO_ROOT / "policies" / "intent")
    window = predictor.layout.window_steps
    rng = np.random.default_rng(5)
    start, vel = rng.uniform(0, 10_000, (300, 1, 2)), rng.uniform(-15, 15, (300, 1, 2))
    turn = rng.uniform(-0.5, 0.5, (300, window, 2)).cumsum(axis=1)  # not straight lines only
    t = np.arange(window)[None, :, None]
    track = np.concatenate([start + vel * t + turn, np.repeat(vel, window, axis=1)], axis=-1)
    own = np.concatenate([start + 800.0 + 25.0 * t, np.full((300, window, 2), 25.0)], axis=-1)
    batch = predictor.positions(track, own)
    for i in (0, 1, 137, 299):
        np.testing.assert_array_equal(predictor.positions(track[i : i + 1], own[i : i + 1])[0], batch[i])
    np.testing.assert_array_equal(predictor.positions(track[:5], own[:5]), batch[:5])


def test_the_predictor_keeps_the_weights_it_was_built_with() -> None:
    model = _model(1, 8, 3)
    predictor = IntentPredictor(model, IntentLayout(window_steps=6, horizon_steps=3))
    rng = np.random.default_rng(0)
    track, own = rng.normal(0, 100, (2, 6, 4)), rng.normal(0, 100, (2, 6, 4))
    before = predictor.positions(track, own)
    with torch.no_grad():
        model.head.bias.add_(1.0)  # training further does not reach a built predictor
    np.testing.assert_array_equal(predictor.positions(track, own), before)
    assert not np.array_equal(IntentPredictor(model, predictor.layout).positions(track, own), before)


def test_the_bound_buffers_give_the_results_of_a_plain_run() -> None:
    """Small batches run on buffers bound to the session once (io_binding): the bits of a plain run on
    a copy, the same buffer every call for a size, and a result that is not overwritten by the next."""
    model = _model(1, 16, 4, seed=3)
    network = OnnxIntentNetwork(model)
    rng = np.random.default_rng(0)
    results = []
    for batch in (1, 3, 1, 16, 17):
        buffer = network.input_buffer(6, batch)
        assert buffer.shape == (6, batch, model.config.input_size) and buffer.flags.c_contiguous
        assert (buffer is network.input_buffer(6, batch)) == (batch <= 16)  # larger batches: a new array
        buffer[:] = rng.normal(0.0, 2.0, buffer.shape)
        out = network(buffer)
        np.testing.assert_array_equal(out, network(buffer.copy()))
        with torch.no_grad():
            reference = model(torch.from_numpy(buffer.swapaxes(0, 1).copy())).numpy()
        np.testing.assert_allclose(out, reference, rtol=0, atol=TOLERANCE)
        results.append((batch, out, out.copy()))
    for _, out, kept in results:
        np.testing.assert_array_equal(out, kept)  # later calls did not write into an earlier answer
