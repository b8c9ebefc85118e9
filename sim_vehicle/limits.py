"""What one link may make the vehicle do per second (wall time): a hostile or broken ground
station must not drown the others.

Two limits per connection, each a token bucket (:class:`RateLimit`: a burst, then a steady rate):

- PARAM_SET answered (:data:`PARAM_SET_PER_S`, :data:`PARAM_SET_BURST`): every PARAM_SET is
  applied, in order (the vehicle's parameters are always the last values written, as over a
  lossless link), but beyond the limit nothing it makes the vehicle send to this link (its
  PARAM_VALUE, a STATUSTEXT) is sent, as if lost on the radio; a ground station retries a
  PARAM_SET it got no PARAM_VALUE for, and its answer is the value in force;
- events it causes on the *other* links (:data:`EVENTS_PER_S`, :data:`EVENTS_BURST`): the
  STATUSTEXT and changed-parameter PARAM_VALUE that a message from this link makes the vehicle
  send to every link. Beyond it the event still reaches the link that caused it, not the others.
  Telemetry and what a physics tick reports (a lockstep step flies ticks for every link) are
  never limited.

Whatever is dropped is counted per link and reason (:data:`PARAM_SET_UNANSWERED`,
:data:`EVENTS_DROPPED`); the link that went over is told by a STATUSTEXT at most once per
:data:`WARN_INTERVAL_S`.

Wall time, not vehicle time: what is protected is the other links' sockets and the vehicle's
processor, and a lockstep vehicle's clock stands still while a client sets parameters.
"""

from __future__ import annotations

import time
from collections.abc import Callable

PARAM_SET_PER_S = 20.0
"""PARAM_SET answered per second per connection, steady (a GCS sets a handful at a time)."""
PARAM_SET_BURST = 64
"""PARAM_SET answered at once per connection: a whole parameter file (the vehicle has fewer
than 64 parameters) loaded in one go (MAVProxy ``param load``) is answered whole."""
EVENTS_PER_S = 10.0
"""Events (STATUSTEXT, changed PARAM_VALUE) one connection may cause on the other links, per
second, steady: a flood adds at most 10 frames a second to another ground station's stream
(LOCAL_POSITION_NED alone is 10 a second by default)."""
EVENTS_BURST = 20
"""Events one connection may cause on the other links at once (an arming, a take-off and a
few changed parameters)."""
WARN_INTERVAL_S = 1.0
"""At most one STATUSTEXT per this many seconds tells a connection what of it was dropped."""

PARAM_SET_UNANSWERED, EVENTS_DROPPED = "PARAM_SET unanswered", "events"
"""Reasons in the counts: PARAM_SET applied but not answered, events not sent to the other links."""


class RateLimit:
    """A token bucket: ``burst`` at once, refilled at ``per_s`` a second (wall clock)."""

    def __init__(self, per_s: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.per_s = per_s
        self.burst = float(burst)
        self.tokens = float(burst)
        self._clock = clock
        self._last = clock()

    def take(self) -> bool:
        """True (and one token used) if one more is allowed now."""
        now = self._clock()
        self.tokens = min(self.burst, self.tokens + (now - self._last) * self.per_s)
        self._last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False
