"""``DQNPolicy``: a trained Q-network acting greedily, as a method (``reset``, ``decide``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.store import layout_for, load_q_network
from icsrl_mav.env import OBS_BOUND
from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import Decision, DecisionInput, ObservationLayout, action_grid
from icsrl_mav.scenario import ScenarioConfig


def greedy_actions(network: DuelingQNetwork, obs: np.ndarray) -> np.ndarray:
    """``(N,)`` int64 argmax-Q actions for flat observations ``(N, obs_size)`` (already clipped)."""
    device = next(network.parameters()).device
    with torch.no_grad():
        q = network(torch.as_tensor(obs, dtype=torch.float32, device=device)).q
    return q.argmax(dim=1).cpu().numpy()


class DQNPolicy:
    """Greedy policy of one Dueling Q-network, batched over ``N`` rows; stateless.

    ``decide`` encodes the DecisionInput with ``layout`` (the scenario's, unless given),
    clips it to +-``OBS_BOUND`` as the env does, and takes the argmax-Q action of the grid.
    """

    def __init__(
        self, network: DuelingQNetwork, config: ScenarioConfig, layout: ObservationLayout | None = None
    ) -> None:
        self.network = network.eval()
        self.config = config
        self.layout = layout or ObservationLayout.for_scenario(config)
        self.grid = action_grid(config)
        if self.layout.size != network.obs_size:
            raise ConfigError(f"DQNPolicy: layout has {self.layout.size} features, network reads {network.obs_size}")
        if len(self.grid) != network.n_actions:
            raise ConfigError(f"DQNPolicy: action grid has {len(self.grid)} actions, network {network.n_actions}")
        self._device = next(network.parameters()).device

    @classmethod
    def from_checkpoint(
        cls, directory: str | Path, config: ScenarioConfig, *, same_scenario: bool = False
    ) -> DQNPolicy:
        """Load a checkpoint for ``config``. The stored observation layout must equal the one this
        scenario gives (with the stored intent leads), or be the shared layout of the scenarios it
        was trained across, ``config`` among them (:func:`~icsrl_mav.agents.store.layout_for`);
        ``same_scenario`` also requires the digest."""
        from icsrl_mav.checkpoint import read_meta

        meta = read_meta(directory)
        leads = tuple(int(v) for v in meta.observation_layout.get("intent_leads", ()))
        # No fit: the scenario's own layout, so that loading names every field that differs.
        layout = layout_for(meta.observation_layout, config, meta.extra.get("scenarios", ())) or (
            ObservationLayout.for_scenario(config, intent_leads=leads)
        )
        network, _ = load_q_network(directory, layout=layout, scenario=config if same_scenario else None)
        return cls(network, config, layout)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """``(N, A)`` Q-values of flat observations (clipped here as the env clips them)."""
        x = torch.from_numpy(np.clip(obs, -OBS_BOUND, OBS_BOUND).astype(np.float32, copy=False))
        with torch.no_grad():
            return self.network(x.to(self._device)).q.cpu().numpy()

    def decide(self, x: DecisionInput) -> Decision:
        q = self.q_values(self.layout.encode(x))
        action = q.argmax(axis=1)
        return Decision(command=self.grid[action], action=action, info={"q": q})
