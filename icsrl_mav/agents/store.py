"""Q-network checkpoints through :mod:`icsrl_mav.checkpoint` (safetensors + JSON, no pickle).

One directory per trained network: tensor group ``model`` holds the online network; the
metadata holds its architecture, the observation layout it reads, the scenario digest, the
command and seed, the measured metrics, and in ``extra`` the :class:`DQNConfig` and the reward
weights it was trained on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from icsrl_mav.agents.config import DQNConfig
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.checkpoint import CheckpointMeta, load_checkpoint, read_meta, save_checkpoint
from icsrl_mav.errors import CheckpointError
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import ScenarioConfig, ScenarioMix
from icsrl_mav.world import RewardWeights

MODEL_CLASS = f"{DuelingQNetwork.__module__}.{DuelingQNetwork.__qualname__}"


def save_q_network(
    directory: str | Path,
    network: DuelingQNetwork,
    *,
    scenario: ScenarioConfig | ScenarioMix,
    layout: ObservationLayout,
    config: DQNConfig,
    weights: RewardWeights,
    command: str,
    metrics: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``network`` and its training record into ``directory``; returns the metadata path."""
    meta = CheckpointMeta(
        model_class=MODEL_CLASS,
        model_config=network.config_dict(),
        observation_layout=layout.to_dict(),
        scenario_digest=scenario.digest(),
        command=command,
        seed=config.seed,
        metrics=dict(metrics or {}),
        extra={
            "scenario": scenario.name,
            # A policy trained across scenarios serves each of them (ensemble.resolve_policy).
            **({"scenarios": scenario.member_names} if isinstance(scenario, ScenarioMix) else {}),
            "dqn_config": config.to_dict(),
            "reward_weights": dataclasses.asdict(weights),
            **dict(extra or {}),
        },
    )
    return save_checkpoint(directory, {"model": network}, meta)


def load_q_network(
    directory: str | Path,
    *,
    layout: ObservationLayout | None = None,
    scenario: ScenarioConfig | None = None,
) -> tuple[DuelingQNetwork, CheckpointMeta]:
    """Load a network (eval mode). ``layout`` / ``scenario`` given: a stored value that differs
    raises :class:`CheckpointError` naming each differing field."""
    stored = read_meta(directory)
    try:
        network = DuelingQNetwork.from_config(dict(stored.model_config))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{directory}: unusable Q-network metadata ({exc})") from None
    ckpt = load_checkpoint(
        directory,
        model_class=MODEL_CLASS,
        model_config=network.config_dict(),
        observation_layout=layout.to_dict() if layout is not None else None,
        scenario_digest=scenario.digest() if scenario is not None else None,
    )
    ckpt.load_into(network, "model")
    return network.eval(), ckpt.meta


def layout_for(
    stored: Mapping[str, Any], config: ScenarioConfig, served: Sequence[str] = ()
) -> ObservationLayout | None:
    """The layout a network stored with layout ``stored`` reads in ``config``: the scenario's own, or,
    for a network trained across the scenarios ``served`` (its checkpoint's ``scenarios``) that
    include ``config``, their shared one (a fixed range scale); None if neither equals ``stored``."""
    leads = tuple(int(v) for v in stored.get("intent_leads", ()))
    own = ObservationLayout.for_scenario(config, intent_leads=leads)
    if own.to_dict() == dict(stored):
        return own
    if config.name in served:
        shared = ObservationLayout.for_scenario(config, leads, range_scale_m=float(stored.get("sensor_range_m", 0.0)))
        if shared.to_dict() == dict(stored):
            return shared
    return None
