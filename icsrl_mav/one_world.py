"""The one place that chooses the one-world path: Python-float copies of the batched code for ``N = 1``.

Live flight decides for one world (``N = 1``); evaluation and training for many. At ``N = 1``
NumPy's cost per call on arrays of one to five elements was most of a decision's time, so five
objects carry a copy of their batched code on Python values, used for one world only:

- ``BatchTracker._update_one`` (with the per-axis filter of :mod:`~icsrl_mav.tracking.axis`),
- ``ObservationLayout._encode_one``,
- ``HistoryRing._push_one``,
- ``IntentStage._call_one``,
- the ensemble's ``_OneWorldPredictions`` (scoring past intent predictions).

Each asks :func:`scalar_path` and nothing else; ``BatchTracker``, ``HistoryRing`` and
``IntentStage`` ask once, when built (their ``n`` is fixed), ``ObservationLayout.encode`` and the
ensemble's scoring when they see a batch's ``n``. The copies equal the batched code at ``N = 1``:
bit for bit, or to rounding where the two order floating-point operations differently
(tests/test_one_world.py, one parametrised case per copy).

``ICSRL_BATCHED_ONLY=1`` in the environment (read once, at import) switches every copy off: one
world then runs the batched code too. It exists to run the tests on the batched code alone
(scripts/test.sh runs the live-decision tests so, in CI) and to measure what the copies buy
(``python bench/decision_latency.py --batched-only``); flight does not need it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

ENV_SWITCH = "ICSRL_BATCHED_ONLY"
"""The environment variable that, set to anything but ``""`` or ``"0"``, turns the one-world copies off."""

BATCHED_ONLY: bool = os.environ.get(ENV_SWITCH, "") not in ("", "0")
"""Whether the one-world copies are off (the environment switch, read at import; :func:`batched_only`
changes it for a block)."""


def scalar_path(n: int) -> bool:
    """Whether a batch of ``n`` worlds runs the one-world copy on Python values: only for ``n == 1``,
    and never under ``ICSRL_BATCHED_ONLY``."""
    return n == 1 and not BATCHED_ONLY


@contextmanager
def batched_only(on: bool = True) -> Iterator[None]:
    """Within the block, :func:`scalar_path` answers as under ``ICSRL_BATCHED_ONLY=1`` (``on``) or as
    without it: for tests and benchmarks that build one world both ways in one process. Objects
    built inside keep the path they chose (see the module docstring); not for use across threads."""
    global BATCHED_ONLY
    saved, BATCHED_ONLY = BATCHED_ONLY, on
    try:
        yield
    finally:
        BATCHED_ONLY = saved
