"""S_aug: from a :class:`~icsrl_mav.observation.DecisionInput` to tracked and predicted hostiles.

:class:`IntentStage` is the intent half of the ICS-RL observation (the paper's S_aug = [S, predicted
states]) for ``N`` worlds at once: in-process inside ``run_episodes`` (``N`` worlds) and in live
flight (``N = 1``). Each call, for every world:

1. *track*: the measured hostiles (``hostile_valid``, by slot) go through a
   :class:`~icsrl_mav.tracking.BatchTracker`; slot ``k`` is the hostile with id
   ``hostile_id[:, k]``, and a new id in a slot starts a new track there. A hostile that leaves
   sensor range *coasts* on its prediction until ``coast_timeout_s`` has passed unseen.
2. *remember*: the posteriors and the friendly's state go into a
   :class:`~icsrl_mav.intent.history.HistoryRing` (whole decision steps; missing steps coast).
3. *predict*: every live slot with a full window goes through the LSTM, all ``N x K`` of them
   in one batched call; a live slot whose window is not full yet (a track younger than ``L``
   steps) gets the track's constant-velocity extrapolation instead, which is also the
   untrained model's answer (the network predicts a correction to it).

The answer is a copy of the input (``dataclasses.replace``) whose hostile slots hold the tracked
estimates (``hostile_valid`` = live track) and whose ``predicted_m`` ``(N, K, H, 2)`` holds the
predicted positions at ``lead_s`` (``(H,)``: dt, 2 dt, ..., H dt after ``t_s``; zero where no track
lives). Deterministic: the same inputs give the same outputs.

One world (``N = 1``, live flight) does the stage's own bookkeeping (slots, constant-velocity
forecasts, the tracked estimates) on Python values; tracker, ring and LSTM are called as for a
batch, and the answer equals a batched call of one world (tests/test_one_world.py);
:func:`icsrl_mav.one_world.scalar_path` chooses, when the stage is built.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.intent.history import HistoryRing
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.observation import DecisionInput
from icsrl_mav.one_world import scalar_path
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.tracking import BatchTracker, TrackerConfig, cv_extrapolate


class IntentStage:
    """Tracker + history ring + intent LSTM for ``n`` worlds of ``k`` hostile slots."""

    def __init__(self, predictor: IntentPredictor, n: int, k: int, tracker: TrackerConfig | None = None) -> None:
        layout = predictor.layout
        self.predictor = predictor
        self.n, self.k = n, k
        self.tracker = BatchTracker(n, k, tracker)
        self.history = HistoryRing(n, k, layout.window_steps, layout.dt_s)
        self.lead_s = layout.lead_s.copy()
        self.slot_id = np.full((n, k), -1, dtype=np.int64)
        """Id of the hostile each slot tracks (-1: none yet)."""
        self._one_world = scalar_path(n)
        """Calls run :meth:`_call_one` (Python values), chosen by :mod:`icsrl_mav.one_world`."""
        predictor.warm_up(range(1, k + 1))  # every batch size one world can ask for (live flight), now

    @classmethod
    def for_scenario(cls, config: ScenarioConfig, predictor: IntentPredictor, n: int, **tracker: object) -> IntentStage:
        """The stage for ``n`` worlds of ``config``: its hostile count and sensor noise, the process
        noise ``q`` the model was trained with (from its checkpoint, where it says), ``tracker`` overrides."""
        if abs(predictor.layout.dt_s - config.dt_s) > 1e-12:
            raise ConfigError(
                f"IntentStage: the model's decision step {predictor.layout.dt_s} s differs from the "
                f"scenario's {config.dt_s} s"
            )
        trained = predictor.meta.extra.get("tracker", {}) if predictor.meta is not None else {}
        changes = {"q_m2_s3": float(trained["q_m2_s3"])} if "q_m2_s3" in trained else {}
        return cls(predictor, n, config.n_hostiles, TrackerConfig.for_scenario(config, **(changes | tracker)))

    @property
    def ready(self) -> np.ndarray:
        """``(N, K)``: slots whose prediction came from the LSTM at the last call."""
        return self.history.ready

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget tracks and histories in the worlds where ``mask`` is true (all if None): new episodes."""
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.tracker.reset(mask)
        self.history.reset(mask)
        self.slot_id[rows] = -1

    def __call__(self, x: DecisionInput) -> DecisionInput:
        """S_aug of ``x``: tracked hostiles and their predicted positions (see the module docstring).

        Raises :class:`~icsrl_mav.errors.InputError` on a batch of the wrong size, a non-finite own
        state, or a time that does not advance in some world (reset it first).
        """
        if x.hostile_valid.shape != (self.n, self.k):
            raise InputError(f"IntentStage: expected ({self.n}, {self.k}) hostile slots, got {x.hostile_valid.shape}")
        if self._one_world and x.pos_m.shape == (1, 2) and x.vel_m_s.shape == (1, 2):
            return self._call_one(x)
        own = np.concatenate([x.pos_m, x.vel_m_s], axis=1)
        if own.shape != (self.n, 4) or not np.isfinite(own).all():
            raise InputError("IntentStage: own position/velocity must be finite, shaped (N, 2) each")
        valid = x.hostile_valid
        new_id = valid & (x.hostile_id != self.slot_id)  # another hostile in this slot: a new track
        scan = self.tracker.update(x.t_s, x.hostile_pos_m, x.hostile_vel_m_s, valid, restart=new_id)
        self.history.push(x.t_s, scan.state, scan.live, scan.born, own)
        self.slot_id = np.where(new_id, x.hostile_id, self.slot_id)

        live, state, ready = scan.live, scan.state, self.history.ready
        predicted = np.zeros((self.n, self.k, self.lead_s.size, 2))
        young = live & ~ready
        if young.any():
            predicted[young] = cv_extrapolate(state[young], self.lead_s)
        wi, ki = np.nonzero(ready)
        if wi.size:
            track, own_window = self.history.windows(wi, ki)
            positions = self.predictor.positions(track, own_window)
            # The windows sit on whole steps; move the forecast from that step's time to t_s.
            off_grid = x.t_s[wi] - self.history.step[wi] * self.history.dt_s
            if off_grid.any():
                positions += (off_grid[:, None] * state[wi, ki, 2:])[:, None, :]
            predicted[wi, ki] = positions
        tracked = np.where(live[..., None], state, 0.0)
        return dataclasses.replace(
            x,
            hostile_id=np.where(live, self.slot_id, x.hostile_id),
            hostile_valid=live,
            hostile_pos_m=tracked[..., :2],
            hostile_vel_m_s=tracked[..., 2:],
            predicted_m=predicted,
            lead_s=self.lead_s.copy(),
        )

    def _call_one(self, x: DecisionInput) -> DecisionInput:
        """:meth:`__call__` for a single world, its bookkeeping on Python values (same operations)."""
        own = x.pos_m[0].tolist() + x.vel_m_s[0].tolist()
        if not all(math.isfinite(v) for v in own):
            raise InputError("IntentStage: own position/velocity must be finite, shaped (N, 2) each")
        valid, ids, slot_id = x.hostile_valid[0].tolist(), x.hostile_id[0].tolist(), self.slot_id[0].tolist()
        new_id = [v and i != s for v, i, s in zip(valid, ids, slot_id, strict=True)]  # a new track there
        scan = self.tracker.update(
            x.t_s, x.hostile_pos_m, x.hostile_vel_m_s, x.hostile_valid, restart=np.array([new_id])
        )
        self.history.push(x.t_s, scan.state, scan.live, scan.born, np.array([own]))
        slot_id = [i if new else s for new, i, s in zip(new_id, ids, slot_id, strict=True)]
        self.slot_id = np.array([slot_id], dtype=np.int64)

        live, ready, state = scan.live[0].tolist(), self.history.ready[0].tolist(), scan.state[0].tolist()
        lead_s, h = self.lead_s.tolist(), self.lead_s.size
        predicted = [0.0] * (self.k * h * 2)  # flat (K, H, 2): NumPy reads a flat list fastest
        for j, (alive, full, (p_n, p_e, v_n, v_e)) in enumerate(zip(live, ready, state, strict=True)):
            if alive and not full:  # a young track: the constant-velocity forecast (cv_extrapolate: p + lead v)
                predicted[2 * h * j : 2 * h * (j + 1)] = [
                    c for lead in lead_s for c in (p_n + lead * v_n, p_e + lead * v_e)
                ]
        slots = [j for j, full in enumerate(ready) if full]
        if slots:
            track, own_window = self.history.windows(np.zeros(len(slots), dtype=np.int64), np.array(slots))
            positions = self.predictor.positions(track, own_window)
            off_grid = x.t_s.tolist()[0] - int(self.history.step[0]) * self.history.dt_s
            if off_grid != 0.0:  # the windows sit on whole steps; move the forecast to t_s
                positions += (off_grid * scan.state[0, slots, 2:])[:, None, :]
            for j, forecast in zip(slots, positions.reshape(len(slots), -1).tolist(), strict=True):
                predicted[2 * h * j : 2 * h * (j + 1)] = forecast
        tracked = [row if alive else [0.0, 0.0, 0.0, 0.0] for alive, row in zip(live, state, strict=True)]
        return dataclasses.replace(
            x,
            hostile_id=np.array([[s if alive else i for alive, s, i in zip(live, slot_id, ids, strict=True)]]),
            hostile_valid=scan.live,
            hostile_pos_m=np.array([[row[:2] for row in tracked]]),
            hostile_vel_m_s=np.array([[row[2:] for row in tracked]]),
            predicted_m=np.array(predicted).reshape(1, self.k, h, 2),
            lead_s=self.lead_s.copy(),
        )
