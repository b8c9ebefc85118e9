"""The project's metrics, defined once (docs/architecture.md, "Metrics").

- SR: share of episodes that end in success, with a Wilson 95% interval.
- AEC: mean exposure events per episode. An event starts on a step where the UAV is inside
  some hostile's detection radius after a step inside none (counted in ``world.py``).
- mean exposure time (s), mean time to target (s, successful episodes only), mean path
  length (m), and a count of failure reasons.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from icsrl_mav.world import OUTCOMES, SUCCESS, EpisodeStats


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95% by default)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _mean_or_none(values: np.ndarray) -> float | None:
    return float(np.mean(values)) if values.size else None


def summarize(stats: EpisodeStats) -> dict[str, Any]:
    """The standard metric dictionary for a set of finished episodes."""
    n = int(stats.outcome.size)
    success = stats.outcome == SUCCESS
    k = int(success.sum())
    lo, hi = wilson_interval(k, n)
    reasons = Counter(OUTCOMES[int(o)] for o in stats.outcome[~success])
    return {
        "episodes": n,
        "success_rate": k / n if n else 0.0,
        "success_rate_ci95": [lo, hi],
        "aec": _mean_or_none(stats.exposure_events.astype(float)),
        "exposure_time_s_mean": _mean_or_none(stats.exposure_time_s),
        "time_to_target_s_mean": _mean_or_none(stats.time_s[success]),
        "path_length_m_mean": _mean_or_none(stats.path_length_m),
        "failures": dict(sorted(reasons.items())),
    }


def concat_stats(parts: list[EpisodeStats]) -> EpisodeStats:
    """Join statistics of several batches, in order."""
    return EpisodeStats(
        **{f: np.concatenate([getattr(p, f) for p in parts]) for f in EpisodeStats.__dataclass_fields__}
    )
