"""Windows of track and own states on whole decision steps, for the intent LSTM: a ring array.

:class:`HistoryRing` keeps, for ``N`` worlds x ``K`` hostile slots, the last ``L`` decision steps
of each slot's tracker posterior (``(N, K, L, 4)``) and of the friendly's state (``(N, L, 4)``),
on the grid of whole decision steps of vehicle time: step index ``s = round(t_s / dt_s)``.

- A state pushed at ``t_s`` off the grid is moved along its own velocity to ``s * dt_s`` (a
  constant-velocity shift of ``s * dt_s - t_s``; zero in simulation, where ``t_s`` is on the grid).
- A late or missing scan (a world's step advances by more than one) *coasts*: the steps in
  between are filled with the filter's prediction from the last entry (position += velocity x
  the steps' time; for the CV model that is the Kalman prediction of the mean) instead of
  clearing the window.
- A second push on the same step replaces that step's entry.
- A slot whose track is born (or born again) restarts its window with that entry; a slot
  without a live track has an empty window.
- ``ready`` ``(N, K)`` marks the live slots with a full window of ``L`` steps.
"""

from __future__ import annotations

import numpy as np

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.one_world import scalar_path


class HistoryRing:
    """The last ``window_steps`` decision steps of ``(n, k)`` track states and ``n`` own states."""

    def __init__(self, n: int, k: int, window_steps: int, dt_s: float) -> None:
        if n < 1 or k < 1 or window_steps < 1 or not dt_s > 0:
            raise ConfigError(
                f"HistoryRing: need n, k, window_steps >= 1 and dt_s > 0, got {n}, {k}, {window_steps}, {dt_s}"
            )
        self.n, self.k, self.window_steps, self.dt_s = n, k, window_steps, float(dt_s)
        self.track = np.zeros((n, k, window_steps, 4))
        """Ring of track states ``[north_m, east_m, vn_m_s, ve_m_s]``; ``head`` holds the latest."""
        self.own = np.zeros((n, window_steps, 4))
        """Ring of the friendly's ``[north_m, east_m, vn_m_s, ve_m_s]`` at the same steps."""
        self.head = np.zeros(n, dtype=np.int64)
        """Ring index of each world's latest step."""
        self.step = np.full(n, -1, dtype=np.int64)
        """Each world's latest step index; -1 before the first push."""
        self.count = np.zeros((n, k), dtype=np.int64)
        """Steps in each slot's window (0..L)."""
        self._live = np.zeros((n, k), dtype=bool)
        self._rows = np.arange(n)
        self._window_offsets = np.arange(1 - window_steps, 1)[None, :]
        """Ring offsets of a window's steps from its head, oldest first ``(1, L)``."""
        self._one_world = scalar_path(n)
        """Pushes after the first run :meth:`_push_one` (Python ints), chosen by :mod:`icsrl_mav.one_world`."""

    @property
    def ready(self) -> np.ndarray:
        """``(N, K)``: live slots with a full window."""
        return self._live & (self.count >= self.window_steps)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Empty the windows of the worlds where ``mask`` is true (all if None)."""
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.track[rows] = 0.0
        self.own[rows] = 0.0
        self.head[rows] = 0
        self.step[rows] = -1
        self.count[rows] = 0
        self._live[rows] = False

    def push(self, t_s: np.ndarray, state: np.ndarray, live: np.ndarray, born: np.ndarray, own: np.ndarray) -> None:
        """Record one decision step per world: times ``(N,)``, track states ``(N, K, 4)``, ``live`` and
        ``born`` ``(N, K)`` (from the tracker), own states ``(N, 4)``.

        Raises :class:`InputError` when a world's step index goes back (reset it first).
        """
        n, k, big_l, dt = self.n, self.k, self.window_steps, self.dt_s
        if np.shape(t_s) != (n,) or state.shape != (n, k, 4) or own.shape != (n, 4):
            raise InputError(
                f"HistoryRing.push: need t_s ({n},), state ({n}, {k}, 4), own ({n}, 4); "
                f"got {np.shape(t_s)}, {state.shape}, {own.shape}"
            )
        if self._one_world and not self.step[0] < 0:
            return self._push_one(float(t_s[0]), state, live, born, own)
        step = np.rint(t_s / dt).astype(np.int64)
        gap = step - self.step
        head = self.head
        first = self.step < 0
        if first.any():  # a world's first step: its ring starts at index 0, nothing to fill
            gap[first] = 1
            head = np.where(first, -1, head)
        if (gap < 0).any():
            rows = np.flatnonzero(gap < 0)[:10].tolist()
            raise InputError(f"HistoryRing.push: decision step went back in world(s) {rows}; reset those worlds first")
        offset = step * dt - t_s  # move off-grid states to the step's time
        if offset.any():
            state = _shift(state, offset[:, None])
            own = _shift(own, offset)
        if (gap > 1).any():
            self._coast(gap)
        head = (head + gap) % big_l
        self.track[self._rows, :, head] = state
        self.own[self._rows, head] = own
        self.head, self.step = head, step
        # Continuing slots grow by the steps advanced; born slots restart; others are empty.
        restart = born | ~self._live
        self.count = np.where(live, np.where(restart, 1, np.minimum(self.count + gap[:, None], big_l)), 0)
        self._live = live.copy()

    def _push_one(self, t_s: float, state: np.ndarray, live: np.ndarray, born: np.ndarray, own: np.ndarray) -> None:
        """:meth:`push` of a single world after its first step, with its step, head and counts as
        Python ints (live flight: NumPy's cost per call on one-element arrays was most of a push)."""
        big_l, dt = self.window_steps, self.dt_s
        step = round(t_s / dt)  # half to even, as np.rint
        gap = step - int(self.step[0])
        if gap < 0:
            raise InputError("HistoryRing.push: decision step went back in world(s) [0]; reset those worlds first")
        offset = step * dt - t_s
        if offset != 0.0:
            state = _shift(state, np.array([[offset]]))
            own = _shift(own, np.array([offset]))
        if gap > 1:
            self._coast(np.array([gap]))
        head = (int(self.head[0]) + gap) % big_l
        self.track[0, :, head] = state[0]
        self.own[0, head] = own[0]
        self.head[0], self.step[0] = head, step
        was_live, grow = self._live[0].tolist(), [min(c + gap, big_l) for c in self.count[0].tolist()]
        counts = [
            (1 if b or not w else g) if v else 0
            for v, b, w, g in zip(live[0].tolist(), born[0].tolist(), was_live, grow, strict=True)
        ]
        self.count = np.array([counts], dtype=np.int64)
        self._live = live.copy()

    def _coast(self, gap: np.ndarray) -> None:
        """Fill the missing steps before a world's new step with the latest entry's prediction.

        Step ``s - m`` (``m = 1 .. min(gap, L) - 1``) is the latest entry moved ``gap - m`` steps
        along its velocity (for the CV model, the Kalman prediction of the mean). The latest
        entries are read before any is overwritten.
        """
        big_l, dt = self.window_steps, self.dt_s
        back = np.minimum(gap, big_l) - 1
        rows = np.flatnonzero(back > 0)
        last_track = self.track[rows, :, self.head[rows]]
        last_own = self.own[rows, self.head[rows]]
        for m in range(1, int(back.max()) + 1):
            sel = back[rows] >= m
            r, ahead = rows[sel], gap[rows[sel]] - m
            dst = (self.head[r] + ahead) % big_l
            self.track[r, :, dst] = _shift(last_track[sel], (ahead * dt)[:, None])
            self.own[r, dst] = _shift(last_own[sel], ahead * dt)

    def windows(self, world: np.ndarray, slot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Windows of the slots ``(world[b], slot[b])``, oldest first: track ``(B, L, 4)`` and own ``(B, L, 4)``.

        Entries before a slot's window began (``count < L``) hold whatever the ring had there.
        """
        big_l = self.window_steps
        ring_idx = (self.head[world][:, None] + self._window_offsets) % big_l  # (B, L)
        return self.track[world[:, None], slot[:, None], ring_idx], self.own[world[:, None], ring_idx]


def _shift(state: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """States ``(..., 4)`` moved ``dt_s`` (broadcast over ``state.shape[:-1]``) along their velocity."""
    out = state.copy()
    out[..., :2] += dt_s[..., None] * state[..., 2:]
    return out
