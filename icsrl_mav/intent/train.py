"""Supervised training of the intent LSTM (paper Eq. L_pred: MSE between predicted and true states).

The loss is the mean squared correction error over all K leads in the anchor frame (units of
``OUT_SCALE_M``), which is the paper's MSE on positions up to a constant factor. Episodes are
split into training and validation sets; the weights with the lowest validation loss are kept.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from icsrl_mav.errors import ConfigError
from icsrl_mav.intent.config import TrainConfig
from icsrl_mav.intent.dataset import IntentDataset
from icsrl_mav.intent.features import build_features, encode_targets
from icsrl_mav.intent.model import IntentLSTM, IntentModelConfig


@dataclass(frozen=True)
class TrainResult:
    """The trained model (best validation weights) and how the run went."""

    model: IntentLSTM
    history: tuple[dict[str, float], ...]
    """One entry per validation: step, train_loss (mean since last entry), val_loss."""
    wall_s: float
    train_samples: int
    val_samples: int
    config: TrainConfig = field(default_factory=TrainConfig)

    @property
    def first_loss(self) -> float:
        return self.history[0]["train_loss"]

    @property
    def final_loss(self) -> float:
        return self.history[-1]["train_loss"]

    def summary(self) -> dict[str, object]:
        best = min(self.history, key=lambda h: h["val_loss"])
        return {
            "wall_s": round(self.wall_s, 1),
            "train_samples": self.train_samples,
            "val_samples": self.val_samples,
            "first_train_loss": self.first_loss,
            "final_train_loss": self.final_loss,
            "best_val_loss": best["val_loss"],
            "best_val_step": best["step"],
            "train_config": asdict(self.config),
        }


def batch_tensors(dataset: IntentDataset, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """(features ``(B, L, F)``, targets ``(B, K, 2)``) tensors for dataset rows."""
    track, own, future = dataset.windows(rows)
    feats, rot = build_features(track, own)
    targets = encode_targets(future, track[:, -1], rot, dataset.layout.lead_s)
    return torch.from_numpy(feats), torch.from_numpy(targets)


def train(
    dataset: IntentDataset,
    model_config: IntentModelConfig | None = None,
    config: TrainConfig | None = None,
    progress: bool = False,
) -> TrainResult:
    """Train an :class:`IntentLSTM` on ``dataset``; deterministic for ``config.seed`` on one thread."""
    config = config or TrainConfig()
    layout = dataset.layout
    model_config = model_config or IntentModelConfig(horizon_steps=layout.horizon_steps)
    if model_config.horizon_steps != layout.horizon_steps or model_config.input_size != layout.n_features:
        raise ConfigError(
            f"train: model (input {model_config.input_size}, horizon {model_config.horizon_steps}) does not fit the "
            f"dataset (features {layout.n_features}, horizon {layout.horizon_steps})"
        )
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if config.val_fraction > 0:
        train_rows, val_rows = dataset.split_by_episode(config.val_fraction, config.seed)
    else:
        train_rows, val_rows = np.arange(len(dataset)), np.zeros(0, dtype=np.int64)
    if train_rows.size == 0:
        raise ConfigError("train: no training samples (too few episodes?)")
    if val_rows.size == 0:
        val_rows = train_rows  # tiny runs: select on training loss
    val_rows = np.sort(rng.choice(val_rows, size=min(config.val_samples, val_rows.size), replace=False))
    val_x, val_y = batch_tensors(dataset, val_rows)

    model = IntentLSTM(model_config)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=config.steps, eta_min=0.05 * config.lr)
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    best_val = float("inf")
    history: list[dict[str, float]] = []
    running, count = 0.0, 0
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.steps, desc="train-intent", unit="step")
    for step in range(1, config.steps + 1):
        rows = rng.choice(train_rows, size=min(config.batch_size, train_rows.size), replace=False)
        x, y = batch_tensors(dataset, rows)
        model.train()
        loss = torch.mean((model(x) - y) ** 2)
        optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()
        schedule.step()
        running += loss.item()
        count += 1
        if step % config.val_every == 0 or step == config.steps or step == 1:
            model.eval()
            with torch.no_grad():
                val_loss = float(torch.mean((model(val_x) - val_y) ** 2))
            history.append({"step": step, "train_loss": running / count, "val_loss": val_loss})
            running, count = 0.0, 0
            if val_loss < best_val:
                best_val = val_loss
                best_state = {k: v.clone() for k, v in model.state_dict().items()}
            if bar is not None:
                bar.set_postfix(train=f"{history[-1]['train_loss']:.4f}", val=f"{val_loss:.4f}")
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(
        model=model,
        history=tuple(history),
        wall_s=time.perf_counter() - start,
        train_samples=int(train_rows.size),
        val_samples=int(val_rows.size),
        config=config,
    )
