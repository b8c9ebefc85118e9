"""The intent network: an LSTM over the feature window, decoded by one linear layer.

Paper, Sec. "Intent Analysis": ``h_t, c_t = LSTM(H_t)``, ``s^_{t+1} = W_out h_t + b_out``. We drop
the output sigmoid (outputs are metric corrections, not bounded) and decode K leads at once, the
first of which is the paper's next-step prediction ``s^_{t+1}``.
"""

from __future__ import annotations

import torch
from torch import nn

from icsrl_mav.intent.config import IntentModelConfig

__all__ = ["IntentLSTM", "IntentModelConfig"]


class IntentLSTM(nn.Module):
    """``(B, L, input_size)`` features -> ``(B, K, 2)`` corrections to the constant-velocity forecast."""

    def __init__(self, config: IntentModelConfig) -> None:
        super().__init__()
        self.config = config
        self.lstm = nn.LSTM(config.input_size, config.hidden_size, num_layers=config.num_layers, batch_first=True)
        self.head = nn.Linear(config.hidden_size, 2 * config.horizon_steps)
        # Start from the filter's own forecast: a zero correction.
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(features)
        h_t = out[:, -1]  # hidden state after the latest observation
        return self.head(h_t).view(-1, self.config.horizon_steps, 2)

    def lstm_weights(self) -> list[torch.Tensor]:
        """The LSTM's tensors in ``torch.lstm``'s order (that of ``nn.LSTM._flat_weights``)."""
        lstm = self.lstm
        return [getattr(lstm, f"{kind}_l{layer}") for layer in range(lstm.num_layers) for kind in _LSTM_WEIGHTS]

    def infer(
        self,
        features_time_major: torch.Tensor,
        weights: list[torch.Tensor] | None = None,
        zeros: torch.Tensor | None = None,
        head: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """:meth:`forward` for inference, on time-major features ``(L, B, input_size)``.

        Calls the ATen kernel ``nn.LSTM.forward`` calls (``torch.lstm``) with the same weights,
        without the module's per-call Python checks and on time-major input (what the kernel
        runs on; batch-first input is transposed there). The result equals :meth:`forward`.
        ``weights`` (:meth:`lstm_weights`), ``zeros`` (the initial state, ``(layers, B, hidden)``) and
        ``head`` (the head's bias and transposed weight, detached) may be passed in to save building
        them per call. Use under ``torch.inference_mode()``.
        """
        lstm, batch = self.lstm, features_time_major.shape[1]
        if zeros is None:
            zeros = features_time_major.new_zeros((lstm.num_layers, batch, lstm.hidden_size))
        flat = self.lstm_weights() if weights is None else weights
        _, h_n, _ = torch.lstm(
            features_time_major, (zeros, zeros), flat, True, lstm.num_layers, 0.0, False, False, False
        )
        bias, weight_t = (self.head.bias, self.head.weight.t()) if head is None else head
        return torch.addmm(bias, h_n[-1], weight_t).view(-1, self.config.horizon_steps, 2)


_LSTM_WEIGHTS = ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
"""Per-layer weight order of ``torch.lstm`` (that of ``nn.LSTM._flat_weights``)."""
