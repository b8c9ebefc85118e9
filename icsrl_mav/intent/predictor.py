"""Pure, synchronous intent inference for the decision pipeline.

``IntentPredictor.load(dir)`` reads a checkpoint (safetensors + JSON, no pickle) and checks its
architecture and observation layout; ``predict(track, own)`` maps histories to predicted
hostile positions at every lead, deterministically (eval mode, no dropout, no sampling).
The histories come from :class:`~icsrl_mav.intent.history.HistoryRing`; the whole chain from a
``DecisionInput`` to predicted positions is :class:`~icsrl_mav.intent.stage.IntentStage`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from icsrl_mav.checkpoint import CheckpointMeta, load_checkpoint, read_meta, save_checkpoint
from icsrl_mav.errors import CheckpointError, ConfigError, InputError
from icsrl_mav.intent.features import IntentLayout, anchor_features, decode_anchor
from icsrl_mav.intent.model import IntentLSTM, IntentModelConfig
from icsrl_mav.intent.onnx_graph import OnnxIntentNetwork

MODEL_CLASS = f"{IntentLSTM.__module__}.{IntentLSTM.__qualname__}"


@dataclass(frozen=True, eq=False)
class IntentForecast:
    """Predicted hostile positions ``(B, K, 2)`` [north_m, east_m] at leads ``lead_s`` ``(K,)`` after t."""

    positions_m: np.ndarray
    lead_s: np.ndarray

    @property
    def next_step_m(self) -> np.ndarray:
        """Positions ``(B, 2)`` one decision step ahead (the paper's S^_{t+1})."""
        return self.positions_m[:, 0]

    @property
    def next_heading_rad(self) -> np.ndarray:
        """Heading ``(B,)`` (from north, clockwise) of the predicted motion between leads 1 and 2."""
        if self.positions_m.shape[1] < 2:
            raise ConfigError("next_heading_rad needs at least two predicted leads")
        d = self.positions_m[:, 1] - self.positions_m[:, 0]
        return np.arctan2(d[:, 1], d[:, 0])

    def at(self, horizon_s: float) -> np.ndarray:
        """Positions ``(B, 2)`` at lead ``horizon_s`` (a multiple of dt)."""
        k = np.flatnonzero(np.isclose(self.lead_s, horizon_s))
        if k.size != 1:
            raise ConfigError(f"horizon {horizon_s} s is not one of the predicted leads {self.lead_s.tolist()}")
        return self.positions_m[:, int(k[0])]


class IntentPredictor:
    """A trained :class:`IntentLSTM` with its layout; stateless between calls."""

    def __init__(self, model: IntentLSTM, layout: IntentLayout, meta: CheckpointMeta | None = None) -> None:
        if model.config.horizon_steps != layout.horizon_steps or model.config.input_size != layout.n_features:
            raise ConfigError("IntentPredictor: model and layout disagree on horizon or feature count")
        self.model = model.eval()
        self.layout = layout
        self.meta = meta
        # The inference path (:meth:`positions`): the module's weights in an ONNX Runtime session.
        self._network = OnnxIntentNetwork(self.model)
        self.warm_up([1])  # a session's first run costs about 0.4 ms more: pay it when loading
        self._lead_s = layout.lead_s

    @classmethod
    def load(cls, directory: str | Path, layout: IntentLayout | None = None) -> IntentPredictor:
        """Load from a checkpoint directory. With ``layout`` given, a different stored layout is an error."""
        meta = read_meta(directory)
        stored = meta.observation_layout
        try:
            own_layout = layout or IntentLayout(
                window_steps=int(stored["window_steps"]),
                horizon_steps=int(stored["horizon_steps"]),
                dt_s=float(stored["dt_s"]),
            )
            model_config = IntentModelConfig(**{k: int(v) for k, v in meta.model_config.items()})
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{directory}: unusable intent metadata ({exc})") from None
        ckpt = load_checkpoint(
            directory,
            model_class=MODEL_CLASS,
            model_config=model_config.to_dict(),
            observation_layout=own_layout.to_dict(),
        )
        model = IntentLSTM(model_config)
        ckpt.load_into(model, "model")
        return cls(model, own_layout, ckpt.meta)

    def save(
        self,
        directory: str | Path,
        *,
        scenario_digest: str,
        command: str,
        seed: int,
        metrics: Mapping[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write the model as a checkpoint (see :mod:`icsrl_mav.checkpoint`)."""
        meta = CheckpointMeta(
            model_class=MODEL_CLASS,
            model_config=self.model.config.to_dict(),
            observation_layout=self.layout.to_dict(),
            scenario_digest=scenario_digest,
            command=command,
            seed=seed,
            metrics=dict(metrics or {}),
            extra=dict(extra or {}),
        )
        self.meta = meta
        return save_checkpoint(directory, {"model": self.model}, meta)

    def predict(self, track: np.ndarray, own: np.ndarray) -> IntentForecast:
        """Forecast from histories ``(B, L, 4)`` (tracker posterior and friendly state, oldest first).

        ``L`` must equal the layout's window; every value must be finite (else :class:`InputError`).
        """
        track = np.asarray(track, dtype=float)
        own = np.asarray(own, dtype=float)
        if track.ndim == 2:
            track, own = track[None], own[None]
        want = (track.shape[0], self.layout.window_steps, 4)
        if track.shape != want or own.shape != want:
            raise InputError(f"predict: need track and own shaped {want}, got {track.shape} and {own.shape}")
        if not (np.isfinite(track).all() and np.isfinite(own).all()):
            raise InputError("predict: histories contain non-finite values")
        return IntentForecast(positions_m=self.positions(track, own), lead_s=self.layout.lead_s.copy())

    def warm_up(self, batch_sizes: Iterable[int]) -> None:
        """Have the network run each of ``batch_sizes`` windows once (:meth:`OnnxIntentNetwork.warm_up`;
        sizes it has run already are skipped, so every stage built on this predictor may ask)."""
        self._network.warm_up(self.layout.window_steps, batch_sizes)

    def positions(self, track: np.ndarray, own: np.ndarray) -> np.ndarray:
        """Predicted positions ``(B, K, 2)`` from float64 histories ``(B, L, 4)`` the caller has checked
        (finite, window-long): :meth:`predict` without the checks, for the intent stage.

        The network runs in ONNX Runtime (:class:`~icsrl_mav.intent.onnx_graph.OnnxIntentNetwork`,
        built from the module's weights when the predictor was made), which agrees with the
        module's ``forward`` to float32 rounding (tests/test_agents_inference.py: 1e-5) and gives a
        window the same result whatever else is in its batch.
        """
        buffer = self._network.input_buffer(track.shape[1], track.shape[0])  # (L, B, F), bound to the session
        _, c, s = anchor_features(track, own, out=buffer)
        out = self._network(buffer)
        return decode_anchor(out, track[:, -1], c, s, self._lead_s)
