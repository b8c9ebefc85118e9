"""The intent network as an ONNX graph, run by ONNX Runtime: the inference path of :class:`IntentPredictor`.

Why not torch: at the live pipeline's batch of 1 or 2 windows, ``torch.lstm`` (oneDNN) costs about
90 us with its caches warm and 200-470 us inside a decision, where the rest of the decision has
evicted them; ONNX Runtime's LSTM costs about 30 us warm and 80 us (p50) inside a decision
(``docs/fly.md``, "Decision latency"), and 10-25% more than torch at the evaluation's batches of
hundreds of windows. Its rows do not depend on the batch (a window gives the same bits alone and
among 300; tests/test_intent_onnx.py), so a decision in live flight equals the same decision inside
a batched evaluation. Training stays in torch (``IntentLSTM.forward``); this graph is built from
the module's weights when the predictor is made, and the two agree to float32 rounding (tests: 1e-5).

The graph: one ONNX ``LSTM`` node per layer (gates reordered from torch's i, f, g, o to ONNX's
i, o, f, c; the two biases side by side, as ONNX wants), the last layer's final hidden state,
then the head as one ``Gemm``. Input ``features`` ``(L, B, F)`` float32, time-major; output
``corrections`` ``(B, 2 K)`` float32.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

from icsrl_mav.intent.model import IntentLSTM

OPSET = 17
INPUT, OUTPUT = "features", "corrections"


def _onnx_gates(weight: np.ndarray) -> np.ndarray:
    """torch's gate blocks (i, f, g, o along axis 0) in ONNX's order (i, o, f, c)."""
    i, f, g, o = np.split(weight, 4, axis=0)
    return np.concatenate([i, o, f, g], axis=0)


def intent_graph(model: IntentLSTM) -> bytes:
    """The serialised ONNX model of ``model``'s :meth:`~IntentLSTM.forward` on time-major input."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    config = model.config
    hidden = config.hidden_size

    def array(name: str, value: torch.Tensor | np.ndarray) -> onnx.TensorProto:
        data = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value
        return numpy_helper.from_array(np.ascontiguousarray(data, dtype=np.float32), name)

    nodes, weights = [], []
    layer_input = INPUT
    for layer in range(config.num_layers):
        w_ih, w_hh, b_ih, b_hh = (getattr(model.lstm, f"{kind}_l{layer}").detach().numpy() for kind in _TORCH_WEIGHTS)
        names = [f"W{layer}", f"R{layer}", f"B{layer}"]
        weights += [
            array(names[0], _onnx_gates(w_ih)[None]),
            array(names[1], _onnx_gates(w_hh)[None]),
            array(names[2], np.concatenate([_onnx_gates(b_ih), _onnx_gates(b_hh)])[None]),
        ]
        seq, last = f"y{layer}", f"h{layer}"  # (L, 1, B, H) and (1, B, H)
        nodes.append(helper.make_node("LSTM", [layer_input, *names], [seq, last], hidden_size=hidden))
        if layer + 1 < config.num_layers:
            nodes.append(helper.make_node("Squeeze", [seq, "axis1"], [f"x{layer + 1}"]))
            layer_input = f"x{layer + 1}"
    axes = [("axis0", 0)] + ([("axis1", 1)] if config.num_layers > 1 else [])  # Squeeze's axes (unused: none)
    weights += [numpy_helper.from_array(np.array([axis], dtype=np.int64), name) for name, axis in axes]
    weights += [
        array("head_w", model.head.weight.t()),
        array("head_b", model.head.bias),
    ]
    nodes += [
        helper.make_node("Squeeze", [f"h{config.num_layers - 1}", "axis0"], ["h_t"]),
        helper.make_node("Gemm", ["h_t", "head_w", "head_b"], [OUTPUT]),
    ]
    graph = helper.make_graph(
        nodes,
        "intent_lstm",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["L", "B", config.input_size])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["B", 2 * config.horizon_steps])],
        weights,
    )
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="icsrl-mav")
    onnx.checker.check_model(proto)
    return proto.SerializeToString()


BOUND_BATCHES = 16
"""Batch sizes up to this run on buffers bound to the session once (:meth:`OnnxIntentNetwork.input_buffer`)."""


class OnnxIntentNetwork:
    """``features (L, B, F) float32 -> corrections (B, K, 2) float32`` through ONNX Runtime, one thread.

    Batches of up to :data:`BOUND_BATCHES` windows (live flight has one to five) can run on an
    input and an output buffer bound to the session once (``io_binding``): write the features into
    :meth:`input_buffer` and call with it. That skips building ONNX Runtime's input and output
    values on every call (about 15-30 us of a call right after other work, measured), with the
    same results as a call on any other array. The bound buffers make an object of this class
    unfit for use by several threads at once (each process here decides in one thread).

    The weights are those of the module when this object was built: a model trained further needs
    a new one (as :class:`~icsrl_mav.agents.network.DuelingForward` for the experts).
    """

    def __init__(self, model: IntentLSTM) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1  # a few small products per call: a thread pool only adds hand-offs
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3  # warnings about the CPU's features are not the user's business
        self._session = ort.InferenceSession(intent_graph(model), options, providers=["CPUExecutionProvider"])
        self._run = self._session.run
        self._horizon = model.config.horizon_steps
        self._inputs = model.config.input_size
        self._bound: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, Any]] = {}
        """(window, batch) -> (input buffer, output buffer, their binding)."""

    def input_buffer(self, window_steps: int, batch: int) -> np.ndarray:
        """A C-contiguous ``(L, B, F)`` float32 array to write features into: bound to the session for
        ``batch <= BOUND_BATCHES`` (the same array every time: valid until the next call), else new."""
        key = (window_steps, batch)
        if key in self._bound:
            return self._bound[key][0]
        if batch > BOUND_BATCHES:
            return np.empty((window_steps, batch, self._inputs), dtype=np.float32)
        features = np.zeros((window_steps, batch, self._inputs), dtype=np.float32)
        out = np.zeros((batch, 2 * self._horizon), dtype=np.float32)
        binding = self._session.io_binding()
        binding.bind_cpu_input(INPUT, features)
        binding.bind_output(OUTPUT, "cpu", 0, np.float32, out.shape, out.ctypes.data)
        self._bound[key] = (features, out, binding)
        return features

    def __call__(self, features_time_major: np.ndarray) -> np.ndarray:
        bound = self._bound.get(features_time_major.shape[:2])
        if bound is not None and bound[0] is features_time_major:
            self._session.run_with_iobinding(bound[2])
            return bound[1].reshape(-1, self._horizon, 2).copy()
        (out,) = self._run([OUTPUT], {INPUT: features_time_major})
        return out.reshape(-1, self._horizon, 2)

    @property
    def bound(self) -> set[tuple[int, int]]:
        """The ``(window, batch)`` shapes that have bound buffers (each has run at least once)."""
        return set(self._bound)

    def warm_up(self, window_steps: int, batch_sizes: Iterable[int]) -> None:
        """Run each batch size once on zeros, on its bound buffers (sizes already bound are skipped):
        ONNX Runtime plans a shape's buffers on its first run (0.25-0.45 ms for one window, against
        0.03-0.1 ms after), which a live decision should not wait for."""
        for batch in batch_sizes:
            if (window_steps, batch) in self._bound:
                continue
            buffer = self.input_buffer(window_steps, batch)
            buffer[:] = 0.0
            self(buffer)


_TORCH_WEIGHTS = ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
"""Per-layer weights of ``nn.LSTM`` (gate blocks i, f, g, o along the first axis)."""
