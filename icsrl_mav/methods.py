"""The one ``Method`` protocol, and the registry every command uses to find methods by name.

A method is one object behind three uses: batched in-process evaluation (``run_episodes``,
N worlds), gymnasium training (the flat encoding of the same input) and live flight (N = 1,
the pipeline builds the input from tracks). It implements

- ``reset(mask)``: forget per-row state (plans, histories) of the rows whose episode restarts
  (all rows when ``mask`` is None);
- ``decide(x: DecisionInput) -> Decision``: one decision per row.

A method is registered by a :class:`MethodSpec`: its name, table label, one-line description,
factory (``"module:callable"``, called as ``factory(config, seed=seed)``; imported only when
the method is built, so ``icsrl --help`` stays fast), the paper's row where the paper has one,
and the files it needs (checkpoints), so that a caller can ask whether it can be built without
building it.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from icsrl_mav.checkpoint import MANIFEST, META_FILE, is_policy_folder, read_json
from icsrl_mav.errors import CheckpointError, ConfigError
from icsrl_mav.observation import Decision, DecisionInput
from icsrl_mav.paths import REPO_ROOT as REPO_ROOT  # re-exported: where policies/ lives
from icsrl_mav.scenario import ScenarioConfig


@runtime_checkable
class Method(Protocol):
    """Batched decision method: ``reset(mask)`` and ``decide(x) -> Decision``."""

    def reset(self, mask: np.ndarray | None = None) -> None: ...

    def decide(self, x: DecisionInput) -> Decision: ...


@dataclass(frozen=True)
class PaperRow:
    """The paper's reported numbers for a method (50 Monte Carlo runs, one scenario)."""

    success_rate: float
    aec: float
    pa: float | None = None


@dataclass(frozen=True)
class MethodSpec:
    """One registry entry."""

    name: str
    """Short name used on the command line (``--method``)."""
    label: str
    """Name in tables and figures."""
    description: str
    """One line for ``--help``."""
    factory: str
    """``"module:callable"``; ``callable(config, seed=seed)`` returns a :class:`Method`."""
    paper: PaperRow | None = None
    """The paper's row, or None where the paper has no such method."""
    requires: tuple[str, ...] = ()
    """Files or folders (relative to the repository root) the method needs by default, e.g. its
    shipped checkpoint; not needed when a ``policy_dir`` is given to :meth:`build`."""
    learned: bool = False
    """The factory takes ``policy_dir`` (a checkpoint folder; None: the shipped one)."""

    def unavailable(self, policy_dir: str | Path | None = None) -> str | None:
        """Why this method cannot be built here (None if it can), without building or importing it."""
        module_name = self.factory.split(":")[0]
        if not module_exists(module_name):
            return f"module {module_name} is not available in this build"
        if policy_dir is not None:
            if not self.learned:
                return f"{self.name} is not a learned method: it takes no policy folder"
            if not Path(policy_dir).is_dir():
                return f"policy folder {policy_dir} not found"
            made_for = policy_method(policy_dir)
            if made_for is not None and made_for != self.name:
                return (
                    f"policy folder {policy_dir} was made for method {made_for!r}, not {self.name!r} "
                    f"(run it with --method {made_for}, or give a policy folder made for {self.name})"
                )
            return None
        missing = [p for p in self.requires if not (REPO_ROOT / p).exists()]
        if missing:
            return f"needs {', '.join(missing)} (not found under {REPO_ROOT})"
        if self.learned and self.requires:  # the shipped policy too must be this method's (icsrl report)
            made_for = policy_method(REPO_ROOT / self.requires[0])
            if made_for is not None and made_for != self.name:
                return f"its shipped policy {self.requires[0]} was made for method {made_for!r}, not {self.name!r}"
        return None

    def build(self, config: ScenarioConfig, seed: int | None = None, policy_dir: str | Path | None = None) -> Method:
        """Import the factory and build the method for ``config`` (a learned one from ``policy_dir``)."""
        reason = self.unavailable(policy_dir)
        if reason is not None:
            raise ConfigError(f"method {self.name!r} cannot be built: {reason}")
        module_name, attr = self.factory.split(":")
        factory = getattr(importlib.import_module(module_name), attr)
        if self.learned:
            return factory(config, seed=seed, policy_dir=policy_dir)
        return factory(config, seed=seed)

    def builder(self, policy_dir: str | Path | None = None) -> Callable[[ScenarioConfig, int], Method]:
        """``(config, seed) -> Method`` as ``run_episodes`` takes it; checked once, here."""
        reason = self.unavailable(policy_dir)
        if reason is not None:
            raise ConfigError(f"method {self.name!r} cannot be built: {reason}")
        return lambda config, seed: self.build(config, seed, policy_dir)


def policy_method(folder: str | Path) -> str | None:
    """The method the policy folder ``folder`` was made for, as its training recorded it: the
    ``method`` of its ``ensemble.json``, else of its (first) expert's checkpoint (``extra.method``),
    or, for a folder holding one policy per layout (``policies/ics/`` with ``static/`` and
    ``contested/``), the one method its sub-folders name. None where nothing is recorded or the files
    cannot be read (the loader then says what is wrong with them); :class:`ConfigError` if the
    sub-folders were made for different methods. Reads JSON only (no torch)."""
    folder = Path(folder)
    if is_policy_folder(folder):
        return _recorded_method(folder)
    if not folder.is_dir():
        return None
    made = {}
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if is_policy_folder(sub):
            method = _recorded_method(sub)
            if method is not None:
                made[sub.name] = method
    if len(set(made.values())) > 1:
        raise ConfigError(f"policy folder {folder} mixes policies of several methods: {made}")
    return next(iter(made.values()), None)


def _recorded_method(policy: Path) -> str | None:
    """``method`` recorded in one policy folder's ``ensemble.json`` or checkpoint (None if none)."""
    try:
        if (policy / MANIFEST).is_file():
            manifest = read_json(policy / MANIFEST)
            if "method" in manifest:
                return str(manifest["method"])
            experts = list(manifest.get("experts", []))
            if not experts:
                return None
            policy = policy / str(experts[0])
        document = read_json(policy / META_FILE)
        method = dict(document.get("extra", {})).get("method")
    except (CheckpointError, TypeError, ValueError, AttributeError):  # the loader names what is wrong
        return None
    return None if method is None else str(method)


def module_exists(name: str) -> bool:
    """Whether module ``name`` can be imported, found without importing it or its parent packages
    (``importlib.util.find_spec`` imports the parents: ``icsrl_mav.agents`` imports torch, seconds
    that a command refusing its arguments should not spend)."""
    parent, _, last = name.rpartition(".")
    if not parent or parent in sys.modules:
        try:
            return importlib.util.find_spec(name) is not None
        except (ModuleNotFoundError, ValueError):
            return False
    top, *inner = parent.split(".")
    try:
        spec = importlib.util.find_spec(top)
    except (ModuleNotFoundError, ValueError):
        return False
    folders = [Path(p) for p in (spec.submodule_search_locations or [])] if spec is not None else []
    for part in inner:
        folders = [f / part for f in folders if (f / part / "__init__.py").is_file()]
    return any((f / f"{last}.py").is_file() or (f / last / "__init__.py").is_file() for f in folders)


METHODS: dict[str, MethodSpec] = {}
"""Every registered method by name, in table order."""


def register(spec: MethodSpec) -> MethodSpec:
    """Add ``spec`` to the registry (a name may be registered once)."""
    if spec.name in METHODS:
        raise ConfigError(f"method {spec.name!r} is already registered")
    METHODS[spec.name] = spec
    return spec


def get_method(name: str) -> MethodSpec:
    try:
        return METHODS[name]
    except KeyError:
        raise ConfigError(f"unknown method {name!r}; choose one of {list(METHODS)}") from None


def make_method(
    name: str, config: ScenarioConfig, seed: int | None = None, policy_dir: str | Path | None = None
) -> Method:
    """Build the named method for ``config`` (a learned one from ``policy_dir``, default: shipped)."""
    return get_method(name).build(config, seed, policy_dir)


def available_methods() -> list[str]:
    """Names that can be built here, in table order."""
    return [name for name, spec in METHODS.items() if spec.unavailable() is None]


register(
    MethodSpec(
        "straight",
        "Straight line",
        "fly straight at the target, ignore hostiles",
        "icsrl_mav.baselines.simple:StraightLinePolicy",
    )
)
register(
    MethodSpec(
        "random", "Random", "uniformly random (a, w) inside the limits", "icsrl_mav.baselines.simple:RandomPolicy"
    )
)
register(
    MethodSpec(
        "pso",
        "PSO",
        "receding-horizon particle-swarm planner",
        "icsrl_mav.baselines.pso:PSOPolicy",
        paper=PaperRow(0.69, 1.87),
    )
)
register(
    MethodSpec(
        "gt",
        "Game theory",
        "zero-sum matrix game, mixed Nash equilibrium",
        "icsrl_mav.baselines.game:GameTheoryPolicy",
        paper=PaperRow(0.77, 1.41),
    )
)
register(
    MethodSpec(
        "ddqn",
        "Standard DDQN",
        "one Dueling Double DQN on the total reward, no intent (policies/ddqn)",
        "icsrl_mav.agents.ensemble:make_ddqn",
        paper=PaperRow(0.64, 1.56),
        requires=("policies/ddqn",),
        learned=True,
    )
)
register(
    MethodSpec(
        "ca",
        "CA-DDQN (no intent)",
        "nav/main/eva experts, max-advantage switch, no intent (policies/ca)",
        "icsrl_mav.agents.ensemble:make_ca",
        paper=PaperRow(0.80, 1.15),
        requires=("policies/ca",),
        learned=True,
    )
)
register(
    MethodSpec(
        "ics",
        "ICS-RL",
        "nav/main/eva experts, max-advantage switch, main reads S_aug from the intent LSTM (policies/ics)",
        "icsrl_mav.agents.ensemble:make_ics",
        paper=PaperRow(0.88, 0.24, pa=0.802),
        requires=("policies/ics",),
        learned=True,
    )
)
