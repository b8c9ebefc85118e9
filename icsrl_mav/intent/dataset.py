"""Intent samples from world rollouts: tracker histories in, true future positions out.

A rollout runs ``episodes`` worlds of one scenario to the end of their episodes. The friendly
flies the straight-line policy with a random turn-rate perturbation (an Ornstein-Uhlenbeck
process), so it crosses the hostile ring at varied places and hostiles intercept, search and
give up as they would against a real mission. Every step, a
:class:`~icsrl_mav.tracking.BatchTracker` (one slot per hostile, id = hostile index) receives
every world's measured hostile positions and velocities (``World.meas_pos`` / ``meas_vel``,
ADS-B style), so the histories are the tracker's posterior estimates, as in flight. With
``RolloutConfig.full_coverage`` (the default, and how the shipped model was trained) every
hostile is measured every step; without it only those inside the friendly's sensor range are,
and the others coast and, after ``coast_timeout_s``, end, exactly as in the
:class:`~icsrl_mav.intent.stage.IntentStage`.

Stored per trajectory (one hostile of one episode) over its steps ``0..T-1``: the track state
(zero where no track lives), the friendly's state, the hostile's true position and behaviour
mode. A sample is a pair (trajectory, t) whose slot has a full window at t (the
:class:`~icsrl_mav.intent.history.HistoryRing`'s ``ready``: a track alive for the last ``L``
steps) and a full horizon after it; windows are cut lazily, so memory grows with steps, not
with samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icsrl_mav.baselines.simple import StraightLinePolicy
from icsrl_mav.errors import ConfigError
from icsrl_mav.intent.features import IntentLayout
from icsrl_mav.intent.history import HistoryRing
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.tracking import BatchTracker, TrackerConfig
from icsrl_mav.world import World


@dataclass(frozen=True)
class RolloutConfig:
    """How the friendly is driven while intent data is recorded."""

    turn_noise_rad_s: float = 0.06
    """Stationary standard deviation of the turn-rate perturbation added to the straight-line command."""
    turn_noise_tau_s: float = 20.0
    """Correlation time of that perturbation (s)."""
    max_steps: int | None = None
    """Cut episodes after this many steps (None: the scenario's time limit)."""
    full_coverage: bool = True
    """Measure every hostile every step (ADS-B everywhere); False: only those inside the
    friendly's sensor range, so tracks coast out of range and end after the coast timeout."""

    def __post_init__(self) -> None:
        if self.turn_noise_rad_s < 0 or self.turn_noise_tau_s <= 0:
            raise ConfigError("RolloutConfig: turn_noise_rad_s must be >= 0 and turn_noise_tau_s > 0")


@dataclass(frozen=True, eq=False)
class IntentDataset:
    """Trajectories ``(M, T, .)`` padded to the longest, with their valid lengths ``(M,)``.

    ``track``: tracker posterior [north_m, east_m, vn_m_s, ve_m_s]; ``own``: friendly
    [north_m, east_m, vn_m_s, ve_m_s]; ``truth``: true hostile [north_m, east_m]; ``mode``:
    hostile behaviour (``world.PATROL``/``INTERCEPT``/``SEARCH``); ``episode``: episode index of
    each trajectory. ``index`` ``(S, 2)`` lists the samples as (trajectory, t).
    """

    layout: IntentLayout
    track: np.ndarray
    own: np.ndarray
    truth: np.ndarray
    mode: np.ndarray
    lengths: np.ndarray
    episode: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def windows(self, rows: np.ndarray | slice | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(track ``(B, L, 4)``, own ``(B, L, 4)``, future truth ``(B, K, 2)``) for samples ``rows``."""
        idx = self.index if rows is None else self.index[rows]
        traj, t = idx[:, 0:1], idx[:, 1:2]
        past = t + np.arange(-self.layout.window_steps + 1, 1)[None, :]
        future = t + np.arange(1, self.layout.horizon_steps + 1)[None, :]
        return self.track[traj, past], self.own[traj, past], self.truth[traj, future]

    def future_modes(self, rows: np.ndarray | slice | None = None) -> np.ndarray:
        """Hostile modes ``(B, K + 1)`` at t, t + dt, ..., t + K dt."""
        idx = self.index if rows is None else self.index[rows]
        steps = idx[:, 1:2] + np.arange(0, self.layout.horizon_steps + 1)[None, :]
        return self.mode[idx[:, 0:1], steps]

    def split_by_episode(self, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample rows of two disjoint episode sets; the second holds about ``fraction`` of the episodes."""
        episodes = np.unique(self.episode)
        rng = np.random.default_rng(seed)
        n_hold = max(1, round(fraction * episodes.size)) if episodes.size > 1 else 0
        held = rng.choice(episodes, size=n_hold, replace=False)
        is_held = np.isin(self.episode[self.index[:, 0]], held)
        return np.flatnonzero(~is_held), np.flatnonzero(is_held)


def collect(
    config: ScenarioConfig,
    episodes: int,
    seed: int,
    layout: IntentLayout | None = None,
    tracker: TrackerConfig | None = None,
    rollout: RolloutConfig | None = None,
    stride: int = 1,
    progress: bool = False,
) -> IntentDataset:
    """Run ``episodes`` seeded episodes (all in one vectorised world) and cut intent samples.

    ``stride`` keeps every stride-th prediction time. The same arguments give the same dataset.
    """
    if episodes < 1:
        raise ConfigError(f"collect: episodes must be >= 1, got {episodes}")
    if stride < 1:
        raise ConfigError(f"collect: stride must be >= 1, got {stride}")
    layout = layout or IntentLayout(dt_s=config.dt_s)
    if abs(layout.dt_s - config.dt_s) > 1e-12:
        raise ConfigError(f"collect: layout dt_s={layout.dt_s} differs from the scenario's dt_s={config.dt_s}")
    tracker = tracker or TrackerConfig.for_scenario(config)
    rollout = rollout or RolloutConfig()
    n, k = episodes, config.n_hostiles
    steps = rollout.max_steps or config.max_steps
    world = World(config, n=n, seed=seed, measure_all=rollout.full_coverage)
    policy = StraightLinePolicy(config)
    noise_rng = np.random.default_rng([seed, 0x1D7])
    tracks = BatchTracker(n, k, tracker)
    history = HistoryRing(n, k, layout.window_steps, layout.dt_s)

    track = np.zeros((n, k, steps + 1, 4))
    own = np.zeros((n, k, steps + 1, 4))
    truth = np.zeros((n, k, steps + 1, 2))
    mode = np.zeros((n, k, steps + 1), dtype=np.int8)
    ready = np.zeros((n, k, steps + 1), dtype=bool)
    length = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    turn = noise_rng.standard_normal(n) * rollout.turn_noise_rad_s
    decay = float(np.exp(-config.dt_s / rollout.turn_noise_tau_s))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps + 1, desc="rollout", unit="step")
    for step in range(steps + 1):
        own_state = np.concatenate(
            [world.pos, world.speed[:, None] * np.stack([np.cos(world.heading), np.sin(world.heading)], 1)], 1
        )
        meas_pos, meas_vel = world.meas_pos, world.meas_vel
        scan = tracks.update(world.t_s.copy(), meas_pos, meas_vel, np.isfinite(meas_pos).all(axis=-1))
        history.push(world.t_s.copy(), scan.state, scan.live, scan.born, own_state)
        track[alive, :, step] = scan.state[alive]  # a world past its episode's end keeps zeros
        ready[alive, :, step] = history.ready[alive]
        own[:, :, step] = own_state[:, None, :]
        truth[:, :, step] = world.h_pos
        mode[:, :, step] = world.h_mode
        length[alive] = step + 1
        alive &= ~world.done
        if bar is not None:
            bar.update(1)
        if not alive.any() or step == steps:
            break
        command = policy.decide(world.decision_input()).command
        turn = decay * turn + np.sqrt(1 - decay**2) * rollout.turn_noise_rad_s * noise_rng.standard_normal(n)
        command[:, 1] += turn
        world.step(command)
    if bar is not None:
        bar.close()

    big_t = int(length.max())
    lengths = np.repeat(length, k)
    ready = ready[:, :, :big_t].reshape(n * k, big_t)
    t = np.arange(big_t)
    ready &= (t[None, :] + layout.horizon_steps < lengths[:, None]) & ((t - layout.window_steps + 1) % stride == 0)
    traj, ts = np.nonzero(ready)
    index = np.stack([traj, ts], 1).astype(np.int64)
    return IntentDataset(
        layout=layout,
        track=track[:, :, :big_t].reshape(n * k, big_t, 4),
        own=own[:, :, :big_t].reshape(n * k, big_t, 4),
        truth=truth[:, :, :big_t].reshape(n * k, big_t, 2),
        mode=mode[:, :, :big_t].reshape(n * k, big_t),
        lengths=lengths,
        episode=np.repeat(np.arange(n), k),
        index=index,
    )
