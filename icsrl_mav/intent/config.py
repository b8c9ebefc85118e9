"""Configuration of the intent network and of its training: plain dataclasses, no torch import
(so command lines can take their defaults from the fields without loading torch)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from icsrl_mav.errors import ConfigError
from icsrl_mav.intent.features import FEATURE_NAMES, IntentLayout


@dataclass(frozen=True)
class IntentModelConfig:
    """Architecture of :class:`IntentLSTM` (stored in checkpoints and compared on load)."""

    input_size: int = len(FEATURE_NAMES)
    """Features per time step."""
    hidden_size: int = 64
    """LSTM hidden units."""
    num_layers: int = 1
    """Stacked LSTM layers."""
    horizon_steps: int = IntentLayout.horizon_steps
    """Predicted leads K; the output has ``2 K`` values (x, y per lead, anchor frame)."""

    def __post_init__(self) -> None:
        for name in ("input_size", "hidden_size", "num_layers", "horizon_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"IntentModelConfig: {name} must be >= 1, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser settings of one training run."""

    steps: int = 6000
    """Gradient steps."""
    batch_size: int = 512
    """Samples per step."""
    lr: float = 2e-3
    """Adam learning rate at the start; cosine-decayed to 5% of it."""
    val_fraction: float = 0.1
    """Share of episodes held out for validation (model selection)."""
    val_every: int = 250
    """Validate every this many steps."""
    val_samples: int = 20_000
    """Validation samples (a fixed random subset of the held-out episodes)."""
    seed: int = 0
    """Seed of initialisation, batch order and the split."""
    threads: int = 1
    """``torch.set_num_threads`` (the build machine is shared)."""

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.val_every < 1:
            raise ConfigError("TrainConfig: steps, batch_size and val_every must be >= 1")
        if not 0 <= self.val_fraction < 1:
            raise ConfigError(f"TrainConfig: val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.lr <= 0 or self.threads < 1:
            raise ConfigError("TrainConfig: lr must be > 0 and threads >= 1")
