"""SIGINT/SIGTERM end a mission (or a bridge) at its next tick instead of killing it mid-flight."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager


class Stop:
    """Set by SIGINT/SIGTERM: the loop ends at its next tick and the exit mode is set."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __call__(self, signum: int, frame: object) -> None:
        self.signal = signum


@contextmanager
def stop_on_signals() -> Iterator[Stop]:
    """A :class:`Stop` that SIGINT/SIGTERM set while the block runs; the old handlers after it."""
    stop = Stop()
    try:
        previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: no handlers (tests driving a mission from a thread)
        yield stop
        return
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
