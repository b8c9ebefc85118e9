"""Value-based agents: the dueling Q-network, the Double-DQN trainer, replay, expert profiles.

- :mod:`.network`: :class:`DuelingQNetwork` (Q = V + A - mean A).
- :mod:`.replay`: :class:`ReplayBuffer`, preallocated, the one replay of both trainers (named
  observation views, reward columns, labels), and its samplers.
- :mod:`.config`: :class:`DQNConfig` and the presets ``fast`` (default), ``paper``, ``ci``.
- :mod:`.experts`: the reward profiles of ``nav``, ``main`` and ``eva``.
- :mod:`.dqn`: :class:`DQNTrainer` (:func:`train_dqn` runs it) and :class:`QLearner`, the
  update of one network that the ensemble trainer uses per expert.
- :mod:`.ensemble_train`: :class:`EnsembleTrainer` (:func:`train_ensemble` runs it).
- :mod:`.trainlog`: the episode window, the training log and the best snapshot.
- :mod:`.policy`: :class:`DQNPolicy`, greedy, as a method (``reset``, ``decide``); epsilon-greedy
  and the one observation clip.
- :mod:`.store`: checkpoint save/load.
"""

from __future__ import annotations

from icsrl_mav.agents.config import PRESETS, DQNConfig, get_preset
from icsrl_mav.agents.experts import EXPERTS, ExpertProfile, get_expert
from icsrl_mav.agents.network import DuelingOutput, DuelingQNetwork

__all__ = [
    "EXPERTS",
    "PRESETS",
    "DQNConfig",
    "DuelingOutput",
    "DuelingQNetwork",
    "ExpertProfile",
    "get_expert",
    "get_preset",
]
