"""``DQNPolicy``: a trained Q-network acting greedily, as a method (``reset``, ``decide``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.store import layout_for, load_q_network
from icsrl_mav.env import OBS_BOUND
from icsrl_mav.errors import CheckpointError, ConfigError
from icsrl_mav.observation import Decision, DecisionInput, ObservationLayout, action_grid
from icsrl_mav.scenario import ScenarioConfig


def check_q_checkpoint(directory: str | Path, config: ScenarioConfig | None = None) -> None:
    """Refuse a Q-network checkpoint before any network is built: its ``model_config`` must be a
    sane architecture whose tensor shapes are the ones its safetensors header declares (so a
    declared ``hidden_sizes [1e9]`` allocates nothing), and its ``scenario_digest`` must be the
    digest of the scenario it names (``extra.scenario``), unless it is that of ``config``.
    :class:`CheckpointError` names the file and the field."""
    from icsrl_mav.checkpoint import META_FILE, check_shapes, read_meta
    from icsrl_mav.scenario import get_training_scenario

    meta_path = Path(directory) / META_FILE
    meta = read_meta(directory)
    try:
        shapes = DuelingQNetwork.state_shapes(dict(meta.model_config))
    except ConfigError as exc:
        raise CheckpointError(f"{meta_path}: {exc}") from None
    check_shapes(directory, "model", shapes, "model_config")
    named = meta.extra.get("scenario")
    if not isinstance(named, str) or (config is not None and meta.scenario_digest == config.digest()):
        return
    try:
        recorded = get_training_scenario(named).digest()
    except ConfigError:
        return  # a scenario this version does not know: nothing to compare with
    if meta.scenario_digest != recorded:
        raise CheckpointError(
            f"{meta_path}: field scenario_digest is {meta.scenario_digest!r}, but scenario {named!r} "
            f"(extra.scenario) has digest {recorded!r}"
        )


def clip_observations(obs: np.ndarray) -> np.ndarray:
    """``obs`` as float32 clipped to +-``OBS_BOUND`` as the env does: np.clip's values (NaN stays
    NaN), without its wrapper. The one clip of every network input, in training and acting."""
    return np.minimum(np.maximum(np.asarray(obs, dtype=np.float32), -OBS_BOUND), OBS_BOUND)


def greedy_actions(network: DuelingQNetwork, obs: np.ndarray) -> np.ndarray:
    """``(N,)`` int64 argmax-Q actions for flat observations ``(N, obs_size)`` (already clipped)."""
    device = next(network.parameters()).device
    with torch.no_grad():
        q = network(torch.as_tensor(obs, dtype=torch.float32, device=device)).q
    return q.argmax(dim=1).cpu().numpy()


def epsilon_greedy(
    rng: np.random.Generator, epsilon: float, greedy: np.ndarray, n_actions: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(actions, explore)``: each row explores with probability ``epsilon`` (a uniform random
    action of ``n_actions``), else takes its ``greedy`` action. Draws ``rng.random`` then ``rng.integers``."""
    n = len(greedy)
    explore = rng.random(n) < epsilon
    random_actions = rng.integers(0, n_actions, size=n)
    return np.where(explore, random_actions, greedy), explore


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

        check_q_checkpoint(directory, config)
        meta = read_meta(directory)
        leads = _intent_leads(meta.observation_layout, Path(directory))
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
        x = torch.from_numpy(clip_observations(obs))
        with torch.no_grad():
            return self.network(x.to(self._device)).q.cpu().numpy()

    def decide(self, x: DecisionInput) -> Decision:
        q = self.q_values(self.layout.encode(x))
        action = q.argmax(axis=1)
        return Decision(command=self.grid[action], action=action, info={"q": q})


def _intent_leads(layout: dict, directory: Path) -> tuple[int, ...]:
    """The stored ``observation_layout.intent_leads`` (integers), or :class:`CheckpointError` naming the field."""
    leads = layout.get("intent_leads", ())
    if not isinstance(leads, list | tuple) or not all(isinstance(v, int) and not isinstance(v, bool) for v in leads):
        raise CheckpointError(f"{directory / 'checkpoint.json'}: field observation_layout.intent_leads is {leads!r}")
    return tuple(leads)
