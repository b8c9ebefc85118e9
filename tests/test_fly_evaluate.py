"""Same policy, same outcome: episodes flown through MAVLink end as the same worlds in-process.

``run_episodes_via_mavlink`` flies episode i on a lockstep sim_vehicle seeded like batch i of
``run_episodes(..., batch=1)``; the method sees only decoded telemetry (float32 positions,
ADSB's 1e-7 degree and cm/s quantisation), so decisions differ in the last digits and an
episode on a knife's edge may end otherwise (docs/fly.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from icsrl_mav.commands._via_mavlink import run_episodes_via_mavlink
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.methods import get_method
from icsrl_mav.metrics import summarize
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import OUTCOMES

AGREEMENT = 0.95


def _agreement(method: str, episodes: int, seed: int) -> tuple[float, dict, dict]:
    config = get_scenario("static")
    build = get_method(method).builder()
    via, missions = run_episodes_via_mavlink(build, config, episodes, seed)
    ref = run_episodes(build, config, episodes, seed, batch=1)
    same = via.stats.outcome == ref.stats.outcome
    assert [m.outcome for m in missions] == [OUTCOMES[o] for o in via.stats.outcome]
    return float(same.mean()), summarize(via.stats), summarize(ref.stats)


def test_straight_line_episodes_through_mavlink_end_as_in_process() -> None:
    agreement, via, ref = _agreement("straight", 6, seed=0)
    assert agreement >= AGREEMENT, f"same outcome on {agreement:.0%} of episodes (< {AGREEMENT:.0%})"
    assert via["success_rate"] == ref["success_rate"]


@pytest.mark.slow
def test_pso_over_fifty_episodes_through_mavlink_agrees_with_in_process() -> None:
    agreement, via, ref = _agreement("pso", 50, seed=0)
    assert agreement >= AGREEMENT, f"same outcome on {agreement:.0%} of 50 episodes (< {AGREEMENT:.0%})"
    lo_v, hi_v = via["success_rate_ci95"]
    lo_r, hi_r = ref["success_rate_ci95"]
    assert lo_v <= ref["success_rate"] <= hi_v and lo_r <= via["success_rate"] <= hi_r, (via, ref)
    assert np.isfinite(via["success_rate"])
