"""``DQNConfig.timeout_penalty``: the step that reaches the time limit gets the penalty and is
stored as terminal, in both trainers; every other transition is stored exactly as without it.

Each pair of runs has the same seed and never updates (``learning_starts`` beyond the run), so
both collect the same transitions and the stored replays can be compared row by row.
"""

from __future__ import annotations

import numpy as np
import pytest

from icsrl_mav.agents import dqn, ensemble_train
from icsrl_mav.agents.config import get_preset
from icsrl_mav.agents.replay import ReplayBuffer
from icsrl_mav.errors import ConfigError
from icsrl_mav.scenario import get_scenario

SHORT = get_scenario("static").replace(time_limit_s=30.0)  # most ci episodes end on the time limit
CONFIG = get_preset("ci").replace(total_env_steps=400, learning_starts=10**6, eval_episodes=0)
PENALTY = -50.0


def _stored(monkeypatch: pytest.MonkeyPatch, cls: type, method: str, run) -> tuple[np.ndarray, np.ndarray]:
    """(rewards, dones) of every transition ``run()`` stored through ``cls.method``."""
    rewards, dones = [], []
    real = getattr(cls, method)

    def spy(self, *args):
        rewards.append(np.array(args[2], dtype=float))
        dones.append(np.array(args[4], dtype=float))
        return real(self, *args)

    monkeypatch.setattr(cls, method, spy)
    run()
    return np.concatenate(rewards), np.concatenate(dones)


@pytest.mark.parametrize("trainer", ["ddqn", "ics"])
def test_the_time_limit_step_is_penalised_and_terminal_and_nothing_else_changes(trainer: str, monkeypatch) -> None:
    cls, method = ReplayBuffer, "add"  # the one replay of both trainers
    if trainer == "ddqn":

        def run(config):
            return lambda: dqn.train_dqn(config, SHORT)
    else:

        def run(config):
            return lambda: ensemble_train.train_ensemble(config, SHORT, intent=False, method="ca")

    plain_r, plain_d = _stored(monkeypatch, cls, method, run(CONFIG))
    monkeypatch.undo()
    pen_r, pen_d = _stored(monkeypatch, cls, method, run(CONFIG.replace(timeout_penalty=PENALTY)))
    timed_out = (pen_d == 1) & (plain_d == 0)
    assert timed_out.sum() >= 10  # several episodes ran into the limit
    assert np.array_equal(pen_d, np.maximum(plain_d, timed_out))
    penalty = np.where(timed_out, PENALTY * CONFIG.reward_scale, 0.0)
    diff = pen_r - plain_r  # (T,) or, for the ensemble, (T, E): every expert's column
    expected = np.broadcast_to(penalty[:, None] if diff.ndim == 2 else penalty, diff.shape)
    np.testing.assert_allclose(diff, expected, atol=1e-5)


def test_a_positive_timeout_penalty_is_refused() -> None:
    with pytest.raises(ConfigError, match="timeout_penalty"):
        CONFIG.replace(timeout_penalty=1.0)
