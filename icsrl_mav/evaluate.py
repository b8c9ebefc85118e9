"""Seeded Monte Carlo evaluation of a method on a scenario.

Episodes are run in batches of ``EVAL_BATCH`` worlds; batch ``b`` of seed ``s`` is spawned
from ``SeedSequence([s, b])`` before any policy acts, so every method meets exactly the same
start, target and patrol layouts for the same ``(seed, episodes)``. Episode ``i`` of such a run
is world ``i % EVAL_BATCH`` of batch ``i // EVAL_BATCH``; ``batches=`` re-runs chosen batches
alone with identical results (how ``icsrl plot-episode`` redraws one episode of an evaluation).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from icsrl_mav.errors import ConfigError
from icsrl_mav.methods import Method
from icsrl_mav.metrics import concat_stats, summarize
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import EpisodeStats, RewardWeights, World

EVAL_BATCH = 100
"""Worlds per evaluation batch; batch ``b`` is seeded by ``SeedSequence([seed, b])``."""


@dataclass(frozen=True)
class EvaluationConfig:
    """One Monte Carlo evaluation (``icsrl evaluate`` maps its flags onto these fields)."""

    method: str = "straight"
    """Registered method name (``icsrl_mav.methods.METHODS``)."""
    scenario: str = "static"
    """Scenario name (``icsrl_mav.scenario.SCENARIOS``)."""
    episodes: int = 1000
    """Number of episodes; every method meets the same layouts for the same (seed, episodes)."""
    seed: int = 0
    """Seed of the episode layouts and of the method (``seed + batch`` per batch)."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"EvaluationConfig: episodes must be >= 1, got {self.episodes}")
        if not 0 <= self.seed < 2**63:
            raise ConfigError(f"EvaluationConfig: seed must lie in [0, 2**63), got {self.seed}")


@dataclass
class Trajectory:
    """One recorded episode: positions per step (``[north_m, east_m]``)."""

    friendly: np.ndarray  # (T, 2)
    hostiles: np.ndarray  # (T, K, 2)
    target: np.ndarray  # (T, 2)
    waypoints: np.ndarray  # (K, 4, 2)
    outcome: int


@dataclass
class EvaluationResult:
    stats: EpisodeStats
    returns: np.ndarray
    decision_s_per_step: float
    trajectories: list[Trajectory] = field(default_factory=list)
    expert_steps: np.ndarray | None = None
    """For ensembles: decisions won by each expert (running worlds only), ``(E,)``."""
    decisions: int = 0
    """Decisions of running worlds that ``decision_s_per_step`` averages over."""
    expert_names: tuple[str, ...] | None = None
    """The ensemble's expert names in index order (``Decision.info["experts"]``), None if it names none."""

    def summary(self) -> dict[str, Any]:
        """The metrics; for an ensemble also ``expert_usage`` (each expert's share of the decisions, in
        expert order), ``expert_names`` and ``expert_usage_by_name`` (``{name: share}``)."""
        out = summarize(self.stats)
        out["return_mean"] = float(self.returns.mean()) if self.returns.size else None
        out["decision_time_ms_per_step"] = 1e3 * self.decision_s_per_step
        if self.expert_steps is not None:
            shares = (self.expert_steps / max(self.expert_steps.sum(), 1)).round(4).tolist()
            names = list(self.expert_names or ())
            names += [f"expert {e}" for e in range(len(names), len(shares))]
            shares += [0.0] * (len(names) - len(shares))  # experts that never won
            out["expert_usage"] = shares
            out["expert_names"] = names
            out["expert_usage_by_name"] = dict(zip(names, shares, strict=True))
        return out


def world_seed(seed: int, batch: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, batch])


def run_episodes(
    make_method: Callable[[ScenarioConfig, int], Method],
    config: ScenarioConfig,
    episodes: int,
    seed: int,
    *,
    weights: RewardWeights | None = None,
    record: int = 0,
    progress: bool = False,
    batch: int = EVAL_BATCH,
    batches: Collection[int] | None = None,
) -> EvaluationResult:
    """Run ``episodes`` episodes; record the trajectories of the first ``record`` of them.

    ``make_method(config, seed)`` builds the method for each batch (seed ``seed + batch``); it
    sees ``World.decision_input()`` every step and its ``Decision.command`` is flown.

    With ``batches``, only those batch indices run (statistics cover their episodes only, and
    ``record`` then counts episodes from the start of each of them).
    """
    from tqdm import tqdm

    weights = weights or RewardWeights()
    parts, returns, trajectories = [], [], []
    policy_s, decisions = 0.0, 0
    expert_steps: np.ndarray | None = None
    expert_names: tuple[str, ...] | None = None
    starts = [(b, start) for b, start in enumerate(range(0, episodes, batch)) if batches is None or b in batches]
    total = sum(min(batch, episodes - start) for _, start in starts)
    bar = tqdm(total=total, desc="episodes", unit="ep", disable=not progress, leave=False)
    for b, start in starts:
        n = min(batch, episodes - start)
        world = World(config, n, seed=world_seed(seed, b))
        method = make_method(config, seed + b)
        method.reset(None)
        n_rec = max(0, min(record - (0 if batches is not None else start), n))
        rec_f, rec_h, rec_t = [world.pos[:n_rec].copy()], [world.h_pos[:n_rec].copy()], [world.target[:n_rec].copy()]
        waypoints = world.h_waypoints[:n_rec].copy()
        finished = np.zeros(n, dtype=bool)
        ret = np.zeros(n)
        captured: dict[str, np.ndarray] = {f: np.zeros(n) for f in EpisodeStats.__dataclass_fields__}
        end_step = np.full(n, -1)
        while not finished.all():
            x = world.decision_input()
            t0 = time.perf_counter()
            decision = method.decide(x)
            policy_s += time.perf_counter() - t0
            decisions += int((~finished).sum())
            if decision.expert is not None:
                expert_names = expert_names or _names(decision.info.get("experts"))
                won = np.bincount(decision.expert[~finished], minlength=1)
                expert_steps = won if expert_steps is None else _add_counts(expert_steps, won)
            terms = world.step(decision.command)
            ret += np.where(finished, 0.0, weights.total(terms))
            if n_rec:
                rec_f.append(world.pos[:n_rec].copy())
                rec_h.append(world.h_pos[:n_rec].copy())
                rec_t.append(world.target[:n_rec].copy())
            new = world.done & ~finished
            if new.any():
                s = world.episode_stats()
                for f in captured:
                    captured[f][new] = getattr(s, f)[new]
                end_step[new] = len(rec_f) - 1
                finished |= new
                bar.update(int(new.sum()))
        parts.append(
            EpisodeStats(
                outcome=captured["outcome"].astype(np.int8),
                time_s=captured["time_s"],
                exposure_events=captured["exposure_events"].astype(np.int64),
                exposure_time_s=captured["exposure_time_s"],
                attack_time_s=captured["attack_time_s"],
                path_length_m=captured["path_length_m"],
            )
        )
        returns.append(ret)
        for i in range(n_rec):
            end = end_step[i] + 1
            trajectories.append(
                Trajectory(
                    friendly=np.array([p[i] for p in rec_f[:end]]),
                    hostiles=np.array([p[i] for p in rec_h[:end]]),
                    target=np.array([p[i] for p in rec_t[:end]]),
                    waypoints=waypoints[i],
                    outcome=int(captured["outcome"][i]),
                )
            )
    bar.close()
    return EvaluationResult(
        stats=concat_stats(parts),
        returns=np.concatenate(returns),
        decision_s_per_step=policy_s / max(decisions, 1),
        trajectories=trajectories,
        expert_steps=expert_steps,
        decisions=decisions,
        expert_names=expert_names,
    )


def _names(experts: Any) -> tuple[str, ...] | None:
    return None if experts is None else tuple(str(n) for n in experts)


def merge_results(parts: Sequence[EvaluationResult]) -> EvaluationResult:
    """One result from the results of consecutive batches run alone (``batches={b}``), in batch order.

    Statistics, returns, trajectories and expert counts equal those of one run over all the
    batches; ``decision_s_per_step`` is the decision-weighted mean of the parts' (a timing).
    """
    if not parts:
        raise ValueError("merge_results: no results to merge")
    decisions = sum(p.decisions for p in parts)
    expert_steps: np.ndarray | None = None
    for p in parts:
        if p.expert_steps is not None:
            expert_steps = p.expert_steps if expert_steps is None else _add_counts(expert_steps, p.expert_steps)
    return EvaluationResult(
        stats=concat_stats([p.stats for p in parts]),
        returns=np.concatenate([p.returns for p in parts]),
        decision_s_per_step=sum(p.decision_s_per_step * p.decisions for p in parts) / max(decisions, 1),
        trajectories=[t for p in parts for t in p.trajectories],
        expert_steps=expert_steps,
        decisions=decisions,
        expert_names=next((p.expert_names for p in parts if p.expert_names is not None), None),
    )


def _add_counts(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sum two bincounts of possibly different lengths."""
    out = np.zeros(max(a.size, b.size), dtype=np.int64)
    out[: a.size] += a
    out[: b.size] += b
    return out
