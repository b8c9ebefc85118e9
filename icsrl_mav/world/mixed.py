"""Several scenarios' worlds side by side, as one batch of rows (training one policy across them).

:class:`MixedWorld` holds one :class:`~icsrl_mav.world.World` per member of a
:class:`~icsrl_mav.scenario.ScenarioMix` and answers the part of the World interface a trainer
drives (``step``, ``outcome``, ``decision_input``, ``reset``): rows ``[0, n_0)`` are the first
member's worlds, the next ``n_1`` the second's, and so on (the counts differ by at most one).
:class:`RowSplit` is the bookkeeping both it and per-member helpers (an intent stage per member)
share.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import DecisionInput
from icsrl_mav.scenario import ScenarioMix
from icsrl_mav.world.core import World
from icsrl_mav.world.scoring import RewardTerms


class RowSplit:
    """``n`` rows split evenly, in order, among ``parts`` members."""

    def __init__(self, n: int, parts: int) -> None:
        if n < parts:
            raise ConfigError(f"{n} rows cannot cover {parts} scenarios")
        self.counts = [len(r) for r in np.array_split(np.arange(n), parts)]
        self.bounds = np.cumsum([0, *self.counts])
        self.member = np.repeat(np.arange(parts), self.counts)
        """``(n,)``: the member of each row."""

    def slices(self) -> list[slice]:
        return [slice(int(a), int(b)) for a, b in zip(self.bounds[:-1], self.bounds[1:], strict=True)]

    def local(self, rows: np.ndarray, i: int) -> np.ndarray:
        """Member ``i``'s local indices of the global row indices ``rows`` that fall in it."""
        mine = rows[(rows >= self.bounds[i]) & (rows < self.bounds[i + 1])]
        return mine - self.bounds[i]


class MixedWorld:
    """One World per member of ``mix``, ``n`` rows in all (see the module docstring)."""

    def __init__(self, mix: ScenarioMix, n: int, seed: Any = None, **world: Any) -> None:
        self.mix = mix
        self.split = RowSplit(n, len(mix.members))
        k = len(mix.members)
        root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        seeds = root.spawn(k) if seed is not None else [None] * k
        self.worlds = [
            World(config, count, seed=s, **world)
            for config, count, s in zip(mix.members, self.split.counts, seeds, strict=True)
        ]
        self.n = n

    def step(self, commands: np.ndarray) -> RewardTerms:
        return RewardTerms.concat(
            [w.step(commands[sl]) for w, sl in zip(self.worlds, self.split.slices(), strict=True)]
        )

    @property
    def outcome(self) -> np.ndarray:
        return np.concatenate([w.outcome for w in self.worlds])

    def decision_input(self, rows: np.ndarray | None = None) -> DecisionInput:
        if rows is None:
            return DecisionInput.concat([w.decision_input() for w in self.worlds])
        rows = np.asarray(rows)
        parts = [w.decision_input(self.split.local(rows, i)) for i, w in enumerate(self.worlds)]
        return DecisionInput.concat(parts)  # rows in increasing order come out in the same order

    def reset(self, mask: np.ndarray | None = None) -> None:
        for w, sl in zip(self.worlds, self.split.slices(), strict=True):
            w.reset(None if mask is None else mask[sl])


class MixedStage:
    """One intent stage per member (each with its member's tracker settings) over the same rows
    as a :class:`MixedWorld`: ``stage(x)`` runs each member's rows through its own stage."""

    def __init__(self, split: RowSplit, factories: Sequence[Callable[[int], Any]]) -> None:
        self.split = split
        self.stages = [f(count) for f, count in zip(factories, split.counts, strict=True)]
        self.lead_s = self.stages[0].lead_s

    def __call__(self, x: DecisionInput) -> DecisionInput:
        return DecisionInput.concat([st(x.take(sl)) for st, sl in zip(self.stages, self.split.slices(), strict=True)])

    def reset(self, mask: np.ndarray | None = None) -> None:
        for st, sl in zip(self.stages, self.split.slices(), strict=True):
            st.reset(None if mask is None else mask[sl])
