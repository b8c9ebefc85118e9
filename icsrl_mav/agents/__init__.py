"""Value-based agents: the dueling Q-network, the Double-DQN trainer, replay, expert profiles.

- :mod:`.network`: :class:`DuelingQNetwork` (Q = V + A - mean A).
- :mod:`.replay`: :class:`ReplayBuffer`, preallocated, filled from the vector env.
- :mod:`.config`: :class:`DQNConfig` and the presets ``fast`` (default), ``paper``, ``ci``.
- :mod:`.experts`: the reward profiles of ``nav``, ``main`` and ``eva``.
- :mod:`.dqn`: :func:`train_dqn`, the trainer.
- :mod:`.policy`: :class:`DQNPolicy`, greedy, as a method (``reset``, ``decide``).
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
