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
