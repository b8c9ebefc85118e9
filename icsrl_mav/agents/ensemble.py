"""The expert ensemble: the max-advantage switch, its ablation rules, and the ensemble as a method.

The paper's switch (Sec. "Context Synergy"): every expert ``k`` gives ``V_k(s)`` and
``A_k(s, .)``; the action is

    a* = argmax_a max_k A_k(s, a),      k* = the expert that attains it.

``A_k`` is the *centred* advantage ``Q_k - V_k`` (zero mean over actions), the only part of a
dueling head that is identifiable and hence comparable across networks.

Rules (:data:`SWITCH_RULES`): ``max_advantage`` (the paper's), ``max_q`` (argmax over experts
and actions of Q), ``mean_q`` (argmax of the experts' mean Q; the reported expert is the one with
the largest advantage on that action), ``scaled_advantage`` (the max over each expert's
advantages divided by their spread over actions at that state), and each expert alone (its own
argmax Q).

:class:`EnsemblePolicy` is a :class:`~icsrl_mav.methods.Method`: it receives the *measured*
hostiles of each decision step (``World.decision_input()`` or the live pipeline's equivalent)
and, where an expert reads S_aug, keeps its own :class:`~icsrl_mav.intent.stage.IntentStage`
(tracks that coast out of sensor range, LSTM predictions), reset with ``reset(mask)``. One
network alone is the degenerate ensemble (``ddqn``).

A policy folder holds one Q-network checkpoint per expert (``<folder>/<expert>/``, written by
:func:`~icsrl_mav.agents.store.save_q_network`) and ``ensemble.json`` naming the experts in
order; a folder that is itself one Q-network checkpoint is a one-expert ensemble. A method's
shipped folder may hold one such policy per observation layout (``policies/ics/static/``,
``policies/ics/contested/``); :func:`resolve_policy` picks the one whose layout the scenario
gives.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from icsrl_mav.agents.network import DuelingQNetwork, StackedDuelingForward, acting_forward
from icsrl_mav.agents.policy import check_q_checkpoint, clip_observations
from icsrl_mav.agents.store import layout_for, load_q_network
from icsrl_mav.checkpoint import MANIFEST, is_policy_folder
from icsrl_mav.errors import CheckpointError, ConfigError
from icsrl_mav.observation import Decision, DecisionInput, ObservationLayout, action_grid
from icsrl_mav.one_world import scalar_path
from icsrl_mav.paths import POLICIES
from icsrl_mav.scenario import ScenarioConfig, ScenarioMix

if TYPE_CHECKING:  # for the factories' type; the stage is imported where one is built
    from icsrl_mav.intent.stage import IntentStage

SWITCH_RULES = ("max_advantage", "max_q", "mean_q", "scaled_advantage")
"""Combination rules over all experts; an expert's name is also a rule (that expert alone)."""
SCALED_EPS = 1e-6
"""``scaled_advantage``: A_k / (std over actions of A_k + eps), so an expert whose rewards are
larger does not win every state by its scale alone (issue 25's lever, measured beside the paper's
plain max in docs/training.md)."""
PA_LEAD_STEPS = 5
"""Decision steps of the lead scored by :meth:`EnsemblePolicy.intent_metrics` (``PA_HORIZON_S`` at 1 s steps)."""
INTENT_LEADS = (5, 10)
"""Decision-step leads of the predicted hostile positions in S_aug (5 s = the PA horizon, 10 s =
the model's last lead)."""


@dataclass(frozen=True)
class SwitchResult:
    action: np.ndarray
    """``(N,)`` int64 chosen action."""
    expert: np.ndarray
    """``(N,)`` int64 winning (reported) expert index."""


def switch(q: np.ndarray, value: np.ndarray, rule: str = "max_advantage", names: Sequence[str] = ()) -> SwitchResult:
    """Combine ``E`` experts' ``q`` ``(N, E, A)`` and ``value`` ``(N, E)`` by ``rule``.

    Ties go to the lower expert index, then the lower action index (``argmax`` order).
    """
    n, e, a = q.shape
    advantage = q - value[:, :, None]
    if rule in ("max_advantage", "max_q", "scaled_advantage"):
        score = q if rule == "max_q" else advantage
        if rule == "scaled_advantage":  # each expert's advantages in units of their spread over actions
            score = advantage / (advantage.std(axis=2, keepdims=True) + SCALED_EPS)
        flat = score.reshape(n, e * a).argmax(axis=1)
        return SwitchResult(action=flat % a, expert=flat // a)
    if rule == "mean_q":
        action = q.mean(axis=1).argmax(axis=1)
        expert = advantage[np.arange(n), :, action].argmax(axis=1)
        return SwitchResult(action=action, expert=expert)
    if rule in names:
        k = list(names).index(rule)
        return SwitchResult(action=q[:, k].argmax(axis=1), expert=np.full(n, k, dtype=np.int64))
    raise ConfigError(f"unknown switch rule {rule!r}; choose one of {[*SWITCH_RULES, *names]}")


@dataclass
class Expert:
    """One expert of an ensemble: its name, network and the observation layout it reads."""

    name: str
    network: DuelingQNetwork
    layout: ObservationLayout

    @property
    def uses_intent(self) -> bool:
        return bool(self.layout.intent_leads)


def expert_outputs(experts: Sequence[Expert], obs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(q (N, E, A), value (N, E))`` of each expert on its own flat observations (clipped here)."""
    qs, vs = [], []
    with torch.no_grad():
        for expert, o in zip(experts, obs, strict=True):
            x = torch.from_numpy(clip_observations(o))
            out = expert.network(x)
            qs.append(out.q.numpy())
            vs.append(out.value[:, 0].numpy())
    return np.stack(qs, axis=1), np.stack(vs, axis=1)


def acting_outputs(
    forwards: Sequence[Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]], obs: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`expert_outputs` through each expert's :func:`~icsrl_mav.agents.network.acting_forward`
    (NumPy, float32: equal to the torch modules to about 1e-6); an observation array given to
    several experts is clipped once."""
    clipped: dict[int, np.ndarray] = {}
    q = value = None
    for e, (forward, o) in enumerate(zip(forwards, obs, strict=True)):
        if id(o) not in clipped:
            clipped[id(o)] = clip_observations(o)
        q_e, value_e = forward(clipped[id(o)])
        if q is None or value is None:
            q = np.empty((q_e.shape[0], len(forwards), q_e.shape[1]), dtype=q_e.dtype)
            value = np.empty((q_e.shape[0], len(forwards)), dtype=value_e.dtype)
        q[:, e] = q_e
        value[:, e] = value_e
    assert q is not None and value is not None, "acting_outputs: no experts"
    return q, value


def load_intent_stage_factory(
    config: ScenarioConfig, model_dir: str | Path | None = None
) -> Callable[[int], IntentStage]:
    """``n -> IntentStage`` for ``config`` with the shipped intent model (or ``model_dir``)."""
    from icsrl_mav.intent.predictor import IntentPredictor
    from icsrl_mav.intent.stage import IntentStage

    predictor = IntentPredictor.load(model_dir or POLICIES / "intent")
    return lambda n: IntentStage.for_scenario(config, predictor, n)


class EnsemblePolicy:
    """Greedy ensemble of dueling experts, batched over ``N`` rows (a Method).

    ``decide`` encodes the measured input for the experts without intent, and S_aug (the
    :class:`IntentStage`'s tracked hostiles with predictions) for those with; combines them by
    ``rule``; reports ``Decision.expert`` and ``info["advantages"]`` ``(N, E, A)`` (centred),
    ``info["q"]`` ``(N, E, A)``.

    The experts act through :func:`~icsrl_mav.agents.network.acting_forward` (NumPy, float32, each
    row on its own: a row's Q-values do not depend on the batch), with the networks' weights as
    they were when the policy was built: build a new policy after training them further.
    """

    def __init__(
        self,
        experts: Sequence[Expert],
        config: ScenarioConfig,
        rule: str = "max_advantage",
        intent_stage_factory: Callable[[int], IntentStage] | None = None,
    ) -> None:
        if not experts:
            raise ConfigError("EnsemblePolicy: need at least one expert")
        self.experts = list(experts)
        self.names = tuple(e.name for e in self.experts)
        self.config = config
        self.grid = action_grid(config)
        switch(np.zeros((1, len(self.experts), len(self.grid))), np.zeros((1, len(self.experts))), rule, self.names)
        self.rule = rule
        for e in self.experts:
            if e.layout.size != e.network.obs_size or e.network.n_actions != len(self.grid):
                raise ConfigError(f"EnsemblePolicy: expert {e.name} does not fit the layout or the action grid")
        self.uses_intent = any(e.uses_intent for e in self.experts)
        # Experts that read the same layout of the same input share one encoding (nav and eva) and,
        # where their networks stack, one first-layer product (StackedDuelingForward); others act
        # one by one (acting_forward).
        self._input_of = [(e.layout, e.uses_intent) for e in self.experts]
        self._inputs = list(dict.fromkeys(self._input_of))
        groups = [[i for i, key in enumerate(self._input_of) if key == k] for k in self._inputs]
        networks = [e.network for e in self.experts]
        self._stack = StackedDuelingForward(networks, groups) if StackedDuelingForward.fits(networks) else None
        self._forwards = [] if self._stack is not None else [acting_forward(n) for n in networks]
        if self.uses_intent and intent_stage_factory is None:
            intent_stage_factory = load_intent_stage_factory(config)
        self._stage_factory = intent_stage_factory
        self.stage: IntentStage | None = None
        self.last_input: DecisionInput | None = None
        """S_aug of the last decision (for intent metrics), None without intent."""
        self._past: _PastPredictions | _OneWorldPredictions | None = None
        self._age: np.ndarray | None = None
        self._errors: list[np.ndarray] = []
        self._final_errors: list[np.ndarray] = []

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the tracks and histories of the rows in ``mask`` (all rows if None)."""
        if self.stage is None:
            return
        if mask is None:
            self.stage.reset()  # a new batch of episodes (a batch of another size builds a new stage)
            self._past = None
        else:
            self.stage.reset(mask)
            if self._age is not None:
                self._age[np.asarray(mask, dtype=bool)] = 0

    def prepare(self, n: int) -> None:
        """Build the intent stage for batches of ``n`` rows now (the live pipeline: ``n = 1``), so that
        the first decision does not wait for it (its tracker, ring and the network's warm-up)."""
        if self.uses_intent and (self.stage is None or self.stage.n != n):
            self.stage = self._stage_factory(n)

    def observations(self, x: DecisionInput) -> list[np.ndarray]:
        """Each expert's flat observation of ``x`` (S_aug for the intent experts)."""
        encoded = self._encode(x)
        return [encoded[key] for key in self._input_of]

    def _encode(self, x: DecisionInput) -> dict[tuple[ObservationLayout, bool], np.ndarray]:
        """Each distinct expert input of ``x``, encoded once (runs the intent stage and scores its past predictions)."""
        aug = None
        if self.uses_intent:
            self.prepare(x.n)
            aug = self.stage(x)
            self.last_input = aug
            self._score_past_predictions(x, aug)
        return {(layout, intent): layout.encode(aug if intent else x) for layout, intent in self._inputs}

    def _score_past_predictions(self, x: DecisionInput, aug: DecisionInput) -> None:
        """Compare the predictions made L = 1..PA_LEAD_STEPS decisions ago (lead L) with the hostiles
        measured now (same id, row not reset since, time advanced by exactly L steps)."""
        if self._age is None or self._age.shape[0] != x.n or self._past is None:
            self._age = np.zeros(x.n, dtype=np.int64)
            one_world = scalar_path(x.n)
            self._past = _OneWorldPredictions(PA_LEAD_STEPS) if one_world else _PastPredictions(PA_LEAD_STEPS, aug)
        past = self._past
        if isinstance(past, _OneWorldPredictions):  # live flight: the same comparisons on Python floats
            scored = past.score(x, int(self._age[0]), self.config.dt_s)
            if scored:
                self._errors.append(np.array([e for _, e in scored]))
                final = [e for b, e in scored if b == PA_LEAD_STEPS]
                if final:
                    self._final_errors.append(np.array(final))
            past.push(x.t_s, aug)
            self._age += 1
            return
        backs = min(past.count, past.predicted.shape[3])  # lead L = back L must be predicted
        if backs and past.live[:backs].any():  # some hostile was tracked in the last decisions
            # All leads at once, back-major (the order in which they used to be scored one by one).
            b = past.back[:backs]
            ok = (
                past.live[:backs]
                & x.hostile_valid
                & (past.ids[:backs] == x.hostile_id)
                & (self._age >= b[:, None])[:, :, None]
                & (np.abs(x.t_s - past.t_s[:backs] - b[:, None] * self.config.dt_s) < 1e-6)[:, :, None]
            )
            if ok.any():
                bi, wi, ki = np.nonzero(ok)
                miss = past.predicted[bi, wi, ki, bi] - x.hostile_pos_m[wi, ki]
                err = np.sqrt(np.add.reduce(miss * miss, axis=1))  # np.linalg.norm(miss, axis=1), as it computes it
                self._errors.append(err)
                final = bi == PA_LEAD_STEPS - 1
                if final.any():
                    self._final_errors.append(err[final])
        past.push(x.t_s, aug)
        self._age += 1

    def intent_metrics(self) -> dict[str, Any]:
        """PA / ADE / FDE of the intent predictions this method made, scored against the hostiles it
        measured later (so only predictions of hostiles inside sensor range at the lead, and with
        the sensor's noise in the reference): PA at ``PA_HORIZON_S`` within ``PA_RADIUS_M``."""
        from icsrl_mav.intent.metrics import PA_RADIUS_M

        if not self._final_errors:
            return {}
        final = np.concatenate(self._final_errors)
        every = np.concatenate(self._errors)
        return {
            "pa": float(np.mean(final <= PA_RADIUS_M)),
            "fde_m": float(final.mean()),
            "ade_m": float(every.mean()),
            "predictions": int(final.size),
            "reference": "later measurement (noisy, inside sensor range)",
        }

    def decide(self, x: DecisionInput) -> Decision:
        encoded = self._encode(x)
        if self._stack is not None:
            q, value = self._stack([clip_observations(encoded[key]) for key in self._inputs])
        else:
            q, value = acting_outputs(self._forwards, [encoded[key] for key in self._input_of])
        chosen = switch(q, value, self.rule, self.names)
        return Decision(
            command=self.grid[chosen.action],
            action=chosen.action,
            expert=chosen.expert,
            info={"advantages": q - value[:, :, None], "q": q, "experts": self.names},
        )


class _PastPredictions:
    """The last ``depth`` decisions' S_aug (time, slot ids, live slots, predictions), newest first:
    entry ``j`` was made ``j + 1`` decisions ago; ``count`` entries are filled."""

    def __init__(self, depth: int, like: DecisionInput) -> None:
        self.count = 0
        self.back = np.arange(1, depth + 1)
        self.t_s = np.zeros((depth, *like.t_s.shape))
        self.ids = np.zeros((depth, *like.hostile_id.shape), dtype=like.hostile_id.dtype)
        self.live = np.zeros((depth, *like.hostile_valid.shape), dtype=bool)
        self.predicted = np.zeros((depth, *np.shape(like.predicted_m)))

    def push(self, t_s: np.ndarray, aug: DecisionInput) -> None:
        """Make the decision at ``t_s`` with S_aug ``aug`` the newest entry (the oldest drops out)."""
        for ring, value in ((self.t_s, t_s), (self.ids, aug.hostile_id), (self.live, aug.hostile_valid)):
            ring[1:] = ring[:-1]
            ring[0] = value
        self.predicted[1:] = self.predicted[:-1]
        self.predicted[0] = aug.predicted_m
        self.count = min(self.count + 1, self.back.size)


class _OneWorldPredictions:
    """:class:`_PastPredictions` of a single world as Python values (live flight, ``N = 1``), with the
    comparison of :meth:`EnsemblePolicy._score_past_predictions` on floats: the same errors in the
    same order (back by back, slot by slot), bit for bit (tests/test_one_world.py). Used where
    :func:`icsrl_mav.one_world.scalar_path` says so."""

    def __init__(self, depth: int) -> None:
        self.depth = depth
        self.entries: deque[tuple[float, list[int], list[bool], list[list[list[float]]]]] = deque(maxlen=depth)

    def score(self, x: DecisionInput, age: int, dt_s: float) -> list[tuple[int, float]]:
        """``(b, distance)`` between each prediction made ``b`` decisions ago at lead ``b`` and the
        hostile measured in ``x`` (same id, ``b <= age``, time advanced by exactly ``b`` steps)."""
        scored: list[tuple[int, float]] = []
        if not self.entries:
            return scored
        t = x.t_s.tolist()[0]
        valid, ids, pos = x.hostile_valid[0].tolist(), x.hostile_id[0].tolist(), x.hostile_pos_m[0].tolist()
        for b, (t_b, ids_b, live_b, predicted_b) in enumerate(self.entries, start=1):
            if b > age or b > len(predicted_b[0]) or not abs(t - t_b - b * dt_s) < 1e-6:
                continue
            for k in range(len(valid)):
                if live_b[k] and valid[k] and ids_b[k] == ids[k]:
                    miss_n, miss_e = predicted_b[k][b - 1][0] - pos[k][0], predicted_b[k][b - 1][1] - pos[k][1]
                    scored.append((b, math.sqrt(miss_n * miss_n + miss_e * miss_e)))
        return scored

    def push(self, t_s: np.ndarray, aug: DecisionInput) -> None:
        """Make the decision at ``t_s`` with S_aug ``aug`` the newest entry (the oldest drops out)."""
        assert aug.predicted_m is not None
        predicted = aug.predicted_m[0, :, : self.depth].tolist()
        self.entries.appendleft((t_s.tolist()[0], aug.hostile_id[0].tolist(), aug.hostile_valid[0].tolist(), predicted))


# --------------------------------------------------------------------------------------------
# policy folders
# --------------------------------------------------------------------------------------------
def read_manifest(directory: str | Path) -> dict[str, Any]:
    """The ensemble manifest of ``directory``; a single Q-network checkpoint reads as one expert.

    :class:`CheckpointError` naming the manifest and the field where it is not a JSON object, its
    ``experts`` is not a non-empty list of distinct folder names inside ``directory``, or its
    ``rule``, ``method`` or ``scenarios`` have the wrong type."""
    from icsrl_mav.checkpoint import inside, read_json

    directory = Path(directory)
    path = directory / MANIFEST
    if not path.is_file():
        if (directory / "checkpoint.json").is_file():
            return {"experts": ["."], "rule": "max_advantage"}
        raise CheckpointError(f"{directory}: neither {MANIFEST} nor checkpoint.json (not a policy folder)")
    inside(directory, MANIFEST, str(path))  # a symlink out is not read
    manifest = read_json(path)
    if not isinstance(manifest, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(manifest).__name__}")
    experts = manifest.get("experts")
    if not isinstance(experts, list) or not experts or not all(isinstance(e, str) for e in experts):
        raise CheckpointError(f"{path}: field 'experts' must be a non-empty list of folder names, got {experts!r}")
    if len(set(experts)) != len(experts):
        raise CheckpointError(f"{path}: field 'experts' names a folder twice: {experts}")
    for i, name in enumerate(experts):
        inside(directory, name, f"{path}: experts[{i}]")
    for key in ("rule", "method", "command"):
        if key in manifest and not isinstance(manifest[key], str):
            raise CheckpointError(f"{path}: field {key!r} must be a string, got {manifest[key]!r}")
    scenarios = manifest.get("scenarios", [])
    if not isinstance(scenarios, list) or not all(isinstance(n, str) for n in scenarios):
        raise CheckpointError(f"{path}: field 'scenarios' must be a list of scenario names, got {scenarios!r}")
    return manifest


def write_manifest(directory: str | Path, experts: Sequence[str], **fields: Any) -> Path:
    path = Path(directory) / MANIFEST
    path.write_text(json.dumps({"experts": list(experts), **fields}, indent=2) + "\n")
    return path


def _stored_layout(directory: Path) -> dict[str, Any]:
    from icsrl_mav.checkpoint import read_meta

    return dict(read_meta(directory).observation_layout)


def _served(directory: Path, manifest: dict[str, Any]) -> list[str]:
    """The scenarios a policy trained across several of them serves (recorded at training), else []."""
    from icsrl_mav.checkpoint import read_meta

    if "scenarios" in manifest:
        return list(manifest["scenarios"])
    first = directory / manifest["experts"][0]
    served = read_meta(first).extra.get("scenarios", [])
    if not isinstance(served, list) or not all(isinstance(n, str) for n in served):
        raise CheckpointError(f"{first / 'checkpoint.json'}: field extra.scenarios is {served!r}, not a list of names")
    return served


def _layouts(directory: Path, config: ScenarioConfig) -> dict[str, ObservationLayout] | None:
    """Each expert's layout in ``config`` (see :func:`~icsrl_mav.agents.store.layout_for`), or None if
    one does not fit."""
    manifest = read_manifest(directory)
    served = _served(directory, manifest)
    layouts = {}
    for name in manifest["experts"]:
        stored = _stored_layout(directory / name)
        try:
            layout = layout_for(stored, config, served)
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{directory / name / 'checkpoint.json'}: field observation_layout: {exc}") from None
        if layout is None:
            return None
        layouts[name] = layout
    return layouts


def resolve_policy(root: str | Path, config: ScenarioConfig) -> Path:
    """The policy folder under ``root`` (``root`` itself or one of its sub-folders) whose observation
    layouts equal the ones ``config`` gives, or that was trained across scenarios including
    ``config`` (a shared layout); :class:`CheckpointError` if none does. Sub-folders are tried in
    name order."""
    return _resolve(root, config)[0]


def _resolve(root: str | Path, config: ScenarioConfig) -> tuple[Path, dict[str, ObservationLayout]]:
    """:func:`resolve_policy`'s folder and each of its experts' layouts in ``config``."""
    root = Path(root)
    candidates = [root] if is_policy_folder(root) else []
    if not candidates:
        candidates = (
            sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")) if root.is_dir() else []
        )
    unreadable: list[str] = []
    for folder in candidates:
        try:
            layouts = _layouts(folder, config)
        except CheckpointError as exc:  # another layout's policy may still fit; if none does, say why
            unreadable.append(str(exc))
            continue
        if layouts is not None:
            return folder, layouts
    if unreadable:
        raise CheckpointError(f"no policy for scenario {config.name!r}: {'; '.join(unreadable)}")
    raise CheckpointError(
        f"{root}: no policy for scenario {config.name!r} (its observation layout, sensor range "
        f"{config.sensor_range_m:.0f} m, matches none of {[p.name for p in candidates]})"
    )


def load_ensemble(
    directory: str | Path,
    config: ScenarioConfig,
    rule: str | None = None,
    intent_stage_factory: Callable[[int], IntentStage] | None = None,
) -> EnsemblePolicy:
    """The ensemble policy in ``directory`` (resolved for ``config``, see :func:`resolve_policy`)."""
    folder, layouts = _resolve(directory, config)
    manifest = read_manifest(folder)
    experts = []
    for name in manifest["experts"]:
        layout = layouts[name]
        check_q_checkpoint(folder / name, config)  # sizes, dtypes and digest before a network is built
        network, meta = load_q_network(folder / name, layout=layout)
        label = name if name != "." else str(meta.extra.get("expert", meta.extra.get("method", "dqn")))
        experts.append(Expert(label, network, layout))
    return EnsemblePolicy(experts, config, rule or manifest.get("rule", "max_advantage"), intent_stage_factory)


def warm_start(
    directory: str | Path,
    config: ScenarioConfig | ScenarioMix,
    networks: dict[str, DuelingQNetwork],
    layouts: dict[str, ObservationLayout],
) -> dict[str, Any]:
    """Copy the weights of the policy in ``directory`` (resolved for ``config``) into ``networks``.

    ``networks`` / ``layouts`` are keyed by expert name (``"."`` for a one-network policy such as
    ``ddqn``). The stored experts, observation layouts and architectures must equal the run's;
    each difference is named. Returns what the training record notes: the folder and the
    command that trained it.
    """
    if isinstance(config, ScenarioMix):  # a policy that serves every member
        folders = {m.name: resolve_policy(directory, m) for m in config.members}
        folder = folders[config.members[0].name]
        if any(f != folder for f in folders.values()):
            raise ConfigError(f"--init {directory}: no one policy there serves {config.member_names} ({folders})")
    else:
        folder = resolve_policy(directory, config)
    manifest = read_manifest(folder)
    stored = list(manifest["experts"])
    if stored != list(networks):
        raise ConfigError(f"--init {folder}: its experts {stored} are not this run's {list(networks)}")
    command = manifest.get("command", "")
    for name, network in networks.items():
        check_q_checkpoint(folder / name)
        source, meta = load_q_network(folder / name, layout=layouts[name], scenario=None)
        theirs, ours = source.config_dict(), network.config_dict()
        differ = [f"{k}: stored {theirs.get(k)!r}, this run {ours.get(k)!r}" for k in ours if theirs.get(k) != ours[k]]
        if differ:
            raise ConfigError(f"--init {folder / name}: architecture differs ({'; '.join(differ)})")
        network.load_state_dict(source.state_dict())
        command = command or meta.command
    return {"folder": str(folder), "command": command}


def _factory(method: str) -> Any:
    def build(config: ScenarioConfig, seed: int | None = None, policy_dir: str | Path | None = None) -> EnsemblePolicy:
        return load_ensemble(policy_dir or POLICIES / method, config)

    build.__name__ = f"make_{method}"
    build.__doc__ = f"The ``{method}`` method: its policy from ``policy_dir`` (default: ``policies/{method}/``)."
    return build


make_ddqn = _factory("ddqn")
make_ca = _factory("ca")
make_ics = _factory("ics")
