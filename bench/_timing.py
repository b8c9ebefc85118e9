"""The timing loops the benchmarks share: lap timing, best-of-N, percentiles, the machine, the JSON.

Imported by the scripts beside it (``python bench/x.py`` puts ``bench/`` on the path). Every
time is ``time.perf_counter()`` seconds; summaries convert to the unit asked for.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")
UNITS = {"s": 1.0, "ms": 1e3, "us": 1e6}


@contextmanager
def lap(samples: list[float], clock: Callable[[], float] = time.perf_counter) -> Iterator[None]:
    """Append the seconds the ``with`` body took to ``samples`` (on ``clock``: wall time, or e.g.
    ``time.thread_time`` for this thread's CPU time)."""
    t0 = clock()
    yield
    samples.append(clock() - t0)


def best_of(fn: Callable[[], T], repeat: int) -> tuple[T, float, float]:
    """Run ``fn`` ``repeat`` times: (its last result, the fastest run's seconds, the median's)."""
    times: list[float] = []
    result: Any = None
    for _ in range(repeat):
        with lap(times):
            result = fn()
    return result, min(times), statistics.median(times)


def percentiles(samples_s: list[float] | np.ndarray, unit: str = "us") -> dict[str, float]:
    """p50, p99, mean and max of ``samples_s`` (seconds) in ``unit``, keyed ``p50_<unit>`` ..., and ``n``."""
    values = np.asarray(samples_s, dtype=float) * UNITS[unit]
    return {
        f"p50_{unit}": float(np.percentile(values, 50)),
        f"p99_{unit}": float(np.percentile(values, 99)),
        f"mean_{unit}": float(values.mean()),
        f"max_{unit}": float(values.max()),
        "n": int(values.size),
    }


def busy_wait(duration_s: float, repeats: int) -> list[float]:
    """Calibration: a pure busy-wait of ``duration_s``, timed like the code it stands beside.

    On a shared machine its tail is the scheduler's, not the code's."""
    samples: list[float] = []
    for _ in range(repeats):
        with lap(samples):
            end = time.perf_counter() + duration_s
            while time.perf_counter() < end:
                pass
    return samples


def machine() -> dict[str, Any]:
    """Where the numbers came from: load average (1, 5, 15 min), cores, Python."""
    return {
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
    }


def write_json(path: Path | None, data: dict[str, Any]) -> None:
    """Write ``data`` (with :func:`machine` added) as indented JSON and say so; no path, no file."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**data, **machine()}, indent=2) + "\n")
    print(f"wrote {path}")
