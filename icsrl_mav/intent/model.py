"""The intent network: an LSTM over the feature window, decoded by one linear layer.

Paper, Sec. "Intent Analysis": ``h_t, c_t = LSTM(H_t)``, ``s^_{t+1} = W_out h_t + b_out``. We drop
the output sigmoid (outputs are metric corrections, not bounded) and decode K leads at once, the
first of which is the paper's next-step prediction ``s^_{t+1}``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from icsrl_mav.errors import ConfigError


@dataclass(frozen=True)
class IntentModelConfig:
    """Architecture of :class:`IntentLSTM` (stored in checkpoints and compared on load)."""

    input_size: int = 9
    """Features per time step (``len(FEATURE_NAMES)``)."""
    hidden_size: int = 64
    """LSTM hidden units."""
    num_layers: int = 1
    """Stacked LSTM layers."""
    horizon_steps: int = 10
    """Predicted leads K; the output has ``2 K`` values (x, y per lead, anchor frame)."""

    def __post_init__(self) -> None:
        for name in ("input_size", "hidden_size", "num_layers", "horizon_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"IntentModelConfig: {name} must be >= 1, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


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
