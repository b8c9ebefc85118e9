"""``icsrl evaluate --via-mavlink``: the in-process evaluation, every episode flown through MAVLink.

Each episode is one :func:`~icsrl_mav.runtime.fly_mission` on an in-process lockstep
``sim_vehicle``, so "same seeds, same outcome, in-process and over MAVLink" is testable
(``--compare``; tests/test_fly_evaluate.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from icsrl_mav.evaluate import EvaluationResult
from icsrl_mav.link.opening import open_session
from icsrl_mav.methods import Method
from icsrl_mav.metrics import concat_stats
from icsrl_mav.pipeline import summarise_experts
from icsrl_mav.runtime.mission import fly_mission
from icsrl_mav.runtime.options import MissionOptions, MissionResult
from icsrl_mav.scenario import ScenarioConfig
from sim_vehicle.config import VehicleConfig
from sim_vehicle.testing import SimThread

EVAL_RATE_HZ = 5.0
"""Setpoint rate of a lockstep evaluation: the command is constant over a decision step (the
scenario has one sub-step), so 5 Hz flies the same path as 20 Hz with 4x fewer round trips."""
EVAL_ALT_M = 50.0


def run_episodes_via_mavlink(
    make_method: Callable[[ScenarioConfig, int], Method],
    config: ScenarioConfig,
    episodes: int,
    seed: int,
    *,
    rate_hz: float = EVAL_RATE_HZ,
    progress: bool = False,
) -> tuple[EvaluationResult, list[MissionResult]]:
    """``run_episodes(make_method, config, episodes, seed, batch=1)``, every episode through MAVLink.

    Episode ``i`` is flown on a lockstep ``sim_vehicle`` whose world is seeded like batch ``i`` of
    that in-process run (``seed_key = i``), starting airborne at the world's start velocity with a
    point-mass velocity loop (``SIM_VEL_TC_S = 0``), so both paths fly the same kinematics; the
    method (seed ``seed + i``) sees only what the pipeline decodes from telemetry. Returns an
    :class:`~icsrl_mav.evaluate.EvaluationResult` (statistics from the vehicle's referee; no
    returns; decision time per step includes the MAVLink round trips) and the missions.
    """
    parts, missions = [], []
    decide_s = 0.0
    options = MissionOptions(config, on_exit=None, rate_hz=rate_hz, progress=False)
    bar = tqdm(total=episodes, desc="episodes (MAVLink)", unit="ep", disable=not progress, leave=False)
    for i in range(episodes):
        vc = VehicleConfig(
            scenario=config, seed=seed, seed_key=i, airborne_alt_m=EVAL_ALT_M, velocity_tc_s=0.0, ready_after_s=0.0
        )
        method = make_method(config, seed + i)
        with SimThread(vc, lockstep=True) as sim:
            session = open_session(sim.address)
            try:
                t0 = time.perf_counter()
                missions.append(fly_mission(session, method, options, say=lambda text: None))
                decide_s += time.perf_counter() - t0
            finally:
                session.close()
            parts.append(sim.vehicle.referee.stats())
        bar.update(1)
    bar.close()
    stats = concat_stats(parts)
    decisions = sum(m.decisions for m in missions)
    result = EvaluationResult(stats=stats, returns=np.empty(0), decision_s_per_step=decide_s / max(decisions, 1))
    records = [r for m in missions for r in m.records]
    if any(r.expert is not None for r in records):  # an ensemble: its usage, by name, as in-process
        usage = summarise_experts(records)
        result.expert_steps = np.array(list(usage.values()), dtype=np.int64)
        result.expert_names = tuple(usage)
    return result, missions
