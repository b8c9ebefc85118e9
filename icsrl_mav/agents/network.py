"""The dueling Q-network (Wang et al. 2016): one MLP trunk, a value head and an advantage head.

``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')`` (paper Eq. for Q_{k*}). The forward pass returns
all three, because the ensemble switch compares advantages across experts.

:class:`DuelingForward` is the acting path (every decision of a learned method, in evaluation
and in flight): the same network in NumPy, its weights exported once. Training keeps the torch
module (gradients); acting needs none, and at batch 1 torch's per-operation cost is most of the
time a forward pass takes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from icsrl_mav.errors import ConfigError, InputError


class DuelingOutput(NamedTuple):
    """Network outputs for a batch of ``B`` observations and ``A`` actions."""

    q: torch.Tensor
    """``(B, A)`` action values."""
    value: torch.Tensor
    """``(B, 1)`` state value V(s)."""
    advantage: torch.Tensor
    """``(B, A)`` raw advantage head A(s, .). Only ``A - mean A`` is identifiable (a constant moves
    freely between the heads); :attr:`centered_advantage` is that quantity."""

    @property
    def centered_advantage(self) -> torch.Tensor:
        """``(B, A)`` advantage with zero mean over actions, ``q - value``: comparable across networks."""
        return self.q - self.value


class DuelingQNetwork(nn.Module):
    """MLP trunk (ReLU) over the flat observation, then value and advantage heads."""

    def __init__(self, obs_size: int, n_actions: int, hidden_sizes: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        if obs_size < 1 or n_actions < 1 or not hidden_sizes or min(hidden_sizes) < 1:
            raise ConfigError(
                f"DuelingQNetwork: need obs_size, n_actions and hidden sizes >= 1, got "
                f"{obs_size}, {n_actions}, {tuple(hidden_sizes)}"
            )
        self.obs_size = int(obs_size)
        self.n_actions = int(n_actions)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        layers: list[nn.Module] = []
        width = self.obs_size
        for h in self.hidden_sizes:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.trunk = nn.Sequential(*layers)
        self.value_head = nn.Linear(width, 1)
        self.advantage_head = nn.Linear(width, self.n_actions)

    def forward(self, obs: torch.Tensor) -> DuelingOutput:
        features = self.trunk(obs)
        value = self.value_head(features)
        advantage = self.advantage_head(features)
        q = value + advantage - advantage.mean(dim=1, keepdim=True)
        return DuelingOutput(q=q, value=value, advantage=advantage)

    def config_dict(self) -> dict[str, Any]:
        """Constructor arguments (the architecture), as stored in a checkpoint's ``model_config``."""
        return {"obs_size": self.obs_size, "n_actions": self.n_actions, "hidden_sizes": list(self.hidden_sizes)}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> DuelingQNetwork:
        obs_size, n_actions, hidden_sizes = checked_config(config)
        return cls(obs_size, n_actions, hidden_sizes)

    @staticmethod
    def state_shapes(config: dict[str, Any]) -> dict[str, tuple[int, ...]]:
        """Name -> shape of every tensor of the network ``config`` describes, computed without
        building it (a loader compares them with a checkpoint's tensor headers first)."""
        obs_size, n_actions, hidden_sizes = checked_config(config)
        shapes: dict[str, tuple[int, ...]] = {}
        width = obs_size
        for i, h in enumerate(hidden_sizes):
            shapes[f"trunk.{2 * i}.weight"], shapes[f"trunk.{2 * i}.bias"] = (h, width), (h,)
            width = h
        shapes["value_head.weight"], shapes["value_head.bias"] = (1, width), (1,)
        shapes["advantage_head.weight"], shapes["advantage_head.bias"] = (n_actions, width), (n_actions,)
        return shapes


MAX_WIDTH = 65536
"""Largest obs_size, n_actions or hidden size a stored configuration may declare (the shipped
networks are 256 wide): a larger one is a corrupt or hostile file, refused before allocating."""
MAX_LAYERS = 64


def checked_config(config: Any) -> tuple[int, int, tuple[int, ...]]:
    """``(obs_size, n_actions, hidden_sizes)`` of a stored configuration; :class:`ConfigError` naming
    the field that is missing, not an integer, or outside ``1 .. MAX_WIDTH``."""
    if not isinstance(config, dict):
        raise ConfigError(f"model_config must be an object, got {type(config).__name__}")

    def width(value: Any, name: str) -> int:
        if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_WIDTH:
            raise ConfigError(f"{name} must be an integer in 1..{MAX_WIDTH}, got {value!r}")
        return value

    missing = [k for k in ("obs_size", "n_actions", "hidden_sizes") if k not in config]
    if missing:
        raise ConfigError(f"model_config lacks field(s) {missing}")
    hidden = config["hidden_sizes"]
    if not isinstance(hidden, list | tuple) or not 1 <= len(hidden) <= MAX_LAYERS:
        raise ConfigError(f"model_config.hidden_sizes must be a list of 1..{MAX_LAYERS} sizes, got {hidden!r}")
    return (
        width(config["obs_size"], "model_config.obs_size"),
        width(config["n_actions"], "model_config.n_actions"),
        tuple(width(h, f"model_config.hidden_sizes[{i}]") for i, h in enumerate(hidden)),
    )


class DuelingForward:
    """The acting forward pass of a :class:`DuelingQNetwork` in NumPy, float32, weights exported once.

    ``obs (B, obs_size) -> (q (B, A), value (B,))``: ReLU trunk, one matrix for both heads, the
    dueling sum as in :meth:`DuelingQNetwork.forward`. It agrees with ``forward`` to float32
    rounding (about 1e-6; tests/test_agents_inference.py checks 1e-5 on the shipped policies).

    Each row is multiplied on its own (a ``(B, 1, n) @ (n, m)`` stack: one single-threaded BLAS
    vector-matrix product per row), so a row's result does not depend on the batch it came in:
    a decision in live flight (``B = 1``) equals the same decision inside a 100-world evaluation
    bit for bit, and BLAS never starts threads (on a shared machine a threaded BLAS product of
    100 rows cost milliseconds). The weights are copied at construction: a network trained
    further needs a new ``DuelingForward``.
    """

    def __init__(self, network: DuelingQNetwork) -> None:
        if type(network).forward is not DuelingQNetwork.forward:
            raise ConfigError(f"DuelingForward: {type(network).__name__} has a forward of its own; run it instead")
        with torch.no_grad():
            linears = [m for m in network.trunk if isinstance(m, nn.Linear)]
            self.trunk = [(_exported(m.weight.t()), _exported(m.bias)) for m in linears]
            heads = torch.cat([network.value_head.weight, network.advantage_head.weight])  # (1 + A, width)
            self.head_weight = _exported(heads.t())
            self.head_bias = _exported(torch.cat([network.value_head.bias, network.advantage_head.bias]))
        self.obs_size = network.obs_size

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q, value)`` float32 of observations ``(B, obs_size)`` (cast to float32 if they are not)."""
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.obs_size:
            raise InputError(f"DuelingForward: need observations (B, {self.obs_size}), got {x.shape}")
        x = x[:, None, :]  # (B, 1, n): row by row
        for weight, bias in self.trunk:
            x = x @ weight
            x += bias
            np.maximum(x, 0.0, out=x)
        out = (x @ self.head_weight)[:, 0]
        out += self.head_bias
        value, advantage = out[:, :1], out[:, 1:]
        # advantage.mean(axis=1) as np.mean computes it (sum, then divide by the count), without its Python wrapper
        q = value + advantage - np.add.reduce(advantage, axis=1, keepdims=True) / advantage.shape[1]
        return q, value[:, 0]


class StackedDuelingForward:
    """The :class:`DuelingForward` of several networks at once, bit for bit each one's own result.

    ``groups`` lists, per distinct input, the networks that read it (an ensemble's experts that
    share an observation layout, e.g. ``[[0, 2], [1]]``). A group's first layers are one product
    (their weight matrices side by side), and every later layer and the heads are one stacked
    product over all networks (``(B, E, 1, n) @ (E, n, m)``): each row and network still gets its
    own vector-matrix product with the same weights, so the result equals each network's
    :class:`DuelingForward` (tests/test_agents_inference.py), with a fifth of the NumPy calls of
    running them one by one (at batch 1 those calls are most of the time). The networks must
    have the same widths after the first layer (see :meth:`fits`).
    """

    def __init__(self, networks: Sequence[DuelingQNetwork], groups: Sequence[Sequence[int]]) -> None:
        if not self.fits(networks) or sorted(e for g in groups for e in g) != list(range(len(networks))):
            raise ConfigError(
                "StackedDuelingForward: networks differ after the first layer, or groups do not cover them"
            )
        forwards = [DuelingForward(network) for network in networks]
        self.groups = [list(g) for g in groups]
        self.obs_sizes = [forwards[g[0]].obs_size for g in self.groups]
        self.first = [  # per group: its networks' first-layer weights side by side, and biases
            (
                np.concatenate([forwards[e].trunk[0][0] for e in g], axis=1),
                np.concatenate([forwards[e].trunk[0][1] for e in g]),
            )
            for g in self.groups
        ]
        self.order = [e for g in self.groups for e in g]
        """Network index of each row of the stacked layers (groups one after the other)."""
        self.layers = [
            (
                np.stack([forwards[e].trunk[i][0] for e in self.order]),
                np.stack([forwards[e].trunk[i][1] for e in self.order])[:, None],
            )
            for i in range(1, len(forwards[0].trunk))
        ]
        self.head_weight = np.stack([forwards[e].head_weight for e in self.order])  # (E, width, 1 + A)
        self.head_bias = np.stack([forwards[e].head_bias for e in self.order])  # (E, 1 + A)
        self._back = np.argsort(self.order)  # stacked row -> network index

    @staticmethod
    def fits(networks: Sequence[DuelingQNetwork]) -> bool:
        """Whether ``networks`` can be stacked: plain :class:`DuelingQNetwork` (their own forward),
        one hidden width list and one action count."""
        return all(type(n).forward is DuelingQNetwork.forward for n in networks) and (
            len({(tuple(n.hidden_sizes), n.n_actions) for n in networks}) == 1
        )

    def __call__(self, obs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """``(q (B, E, A), value (B, E))`` float32 from one observation array ``(B, obs_size)`` per group."""
        parts = []
        for (weight, bias), o, size, g in zip(self.first, obs, self.obs_sizes, self.groups, strict=True):
            x = np.asarray(o, dtype=np.float32)
            if x.ndim != 2 or x.shape[1] != size:
                raise InputError(f"StackedDuelingForward: need observations (B, {size}), got {x.shape}")
            h = x[:, None, :] @ weight  # (B, 1, width x len(g)): row by row
            h += bias
            np.maximum(h, 0.0, out=h)
            parts.append(h.reshape(h.shape[0], len(g), 1, -1))
        h = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)  # (B, E, 1, width)
        for weight, bias in self.layers:
            h = h @ weight
            h += bias
            np.maximum(h, 0.0, out=h)
        out = (h @ self.head_weight)[:, :, 0]
        out += self.head_bias
        if self.order != sorted(self.order):
            out = out[:, self._back]
        value, advantage = out[..., :1], out[..., 1:]
        q = value + advantage - np.add.reduce(advantage, axis=-1, keepdims=True) / advantage.shape[-1]
        return q, value[..., 0]


def acting_forward(network: DuelingQNetwork) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """``obs -> (q, value)`` for acting with ``network``: its :class:`DuelingForward`, or, for a
    subclass that defines its own ``forward`` (a test double), that ``forward`` under ``torch.no_grad``."""
    if type(network).forward is DuelingQNetwork.forward:
        return DuelingForward(network)

    def run_module(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            out = network(torch.from_numpy(np.asarray(obs, dtype=np.float32)))
        return out.q.numpy(), out.value[:, 0].numpy()

    return run_module


def _exported(tensor: torch.Tensor) -> np.ndarray:
    """A C-contiguous float32 NumPy copy of ``tensor``."""
    return np.array(tensor.detach().cpu().numpy(), dtype=np.float32, order="C")
