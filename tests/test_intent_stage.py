"""The history ring (late, missing and repeated scans, rebirth) and the batched S_aug stage."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.intent.dataset import RolloutConfig, collect
from icsrl_mav.intent.features import IntentLayout, anchor_rotation, build_features
from icsrl_mav.intent.history import HistoryRing
from icsrl_mav.intent.model import IntentLSTM, IntentModelConfig
from icsrl_mav.intent.predictor import IntentPredictor
from icsrl_mav.intent.stage import IntentStage
from icsrl_mav.observation import DecisionInput, ObservationLayout
from icsrl_mav.scenario import get_scenario
from icsrl_mav.tracking import Detection, TrackerConfig, TrackManager
from icsrl_mav.world import World

VEL = np.array([10.0, -5.0])


def _state(t_s: float) -> np.ndarray:
    """One hostile flying straight: [north, east, vn, ve] at t_s."""
    return np.array([[[*(VEL * t_s + [100.0, 200.0]), *VEL]]])


def _push(ring: HistoryRing, t_s: float, born: bool = False, live: bool = True) -> None:
    own = np.array([[1000.0 + 25.0 * t_s, 0.0, 25.0, 0.0]])
    ring.push(np.array([t_s]), _state(t_s), np.array([[live]]), np.array([[born]]), own)


def _window(ring: HistoryRing) -> tuple[np.ndarray, np.ndarray]:
    track, own = ring.windows(np.array([0]), np.array([0]))
    return track[0], own[0]


def test_history_ring_fills_a_window_on_whole_steps() -> None:
    ring = HistoryRing(1, 1, window_steps=4, dt_s=1.0)
    _push(ring, 0.0, born=True)
    for t in (1.0, 2.0):
        _push(ring, t)
        assert not ring.ready[0, 0]
    _push(ring, 3.0)
    assert ring.ready[0, 0]
    for t in (4.0, 5.0):
        _push(ring, t)
    track, own = _window(ring)
    np.testing.assert_allclose(track, np.concatenate([_state(t)[0] for t in (2.0, 3.0, 4.0, 5.0)]))
    np.testing.assert_allclose(own[:, 0], 1000.0 + 25.0 * np.arange(2.0, 6.0))


def test_a_late_or_missing_scan_coasts_the_window_instead_of_clearing_it() -> None:
    ring = HistoryRing(1, 1, window_steps=4, dt_s=1.0)
    _push(ring, 0.0, born=True)
    for t in (1.0, 2.0, 3.0):
        _push(ring, t)
    # Step 4 never arrives; step 5 arrives 0.3 s late (t = 5.3 is still step 5).
    late = _state(5.3)
    late[0, 0, :2] += [3.0, -2.0]  # the filter's new estimate differs a little from the prediction
    ring.push(np.array([5.3]), late, np.array([[True]]), np.array([[False]]), np.array([[0.0, 0.0, 25.0, 0.0]]))
    assert ring.ready[0, 0] and ring.step[0] == 5
    track, own = _window(ring)
    np.testing.assert_allclose(track[:3], np.concatenate([_state(t)[0] for t in (2.0, 3.0, 4.0)]))  # 4: predicted
    np.testing.assert_allclose(track[3], _state(5.0)[0, 0] + [3.0, -2.0, 0.0, 0.0])  # moved back to t = 5
    np.testing.assert_allclose(own[2], [1100.0, 0.0, 25.0, 0.0])  # own state coasts too
    np.testing.assert_allclose(own[3], [-7.5, 0.0, 25.0, 0.0])
    # A second scan on the same step replaces that step; a gap longer than the window refills all of it.
    _push(ring, 5.0)
    np.testing.assert_allclose(_window(ring)[0][3], _state(5.0)[0, 0])
    _push(ring, 12.0)
    assert ring.ready[0, 0]
    np.testing.assert_allclose(_window(ring)[0], np.concatenate([_state(t)[0] for t in (9.0, 10.0, 11.0, 12.0)]))
    with pytest.raises(InputError, match="went back"):
        _push(ring, 10.0)


def test_a_reborn_track_restarts_its_window_and_a_dead_one_is_not_ready() -> None:
    ring = HistoryRing(1, 1, window_steps=3, dt_s=1.0)
    for t in range(5):
        _push(ring, float(t), born=t == 0)
    assert ring.ready[0, 0]
    _push(ring, 5.0, born=True)  # the tracker started this slot again (a new hostile, or after a timeout)
    assert not ring.ready[0, 0] and ring.count[0, 0] == 1
    _push(ring, 6.0)
    _push(ring, 7.0)
    assert ring.ready[0, 0]
    _push(ring, 8.0, live=False)
    assert not ring.ready[0, 0] and ring.count[0, 0] == 0
    ring.reset()
    assert ring.step[0] == -1 and not ring.ready.any()


def test_features_written_out_equal_the_rotation_definition() -> None:
    rng = np.random.default_rng(0)
    track = np.cumsum(rng.normal(0, 5, (6, 7, 4)), axis=1)
    track[0, -1, 2:] = 0.0  # a hovering track: the north-aligned frame
    own = track + rng.normal(0, 800, (6, 7, 4))
    feats, rot = build_features(track, own)
    r = anchor_rotation(track[:, -1])
    np.testing.assert_array_equal(rot, r)

    def to_anchor(vec: np.ndarray) -> np.ndarray:
        return np.einsum("bij,blj->bli", r, vec)

    to_own = own[..., :2] - track[..., :2]
    dist = np.linalg.norm(to_own, axis=-1, keepdims=True)
    reference = np.concatenate(
        [
            to_anchor(track[..., :2] - track[:, -1:, :2]) / 100.0,
            to_anchor(track[..., 2:4]) / 15.0,
            to_anchor(to_own / dist),
            np.minimum(dist / 1500.0, 3.0),
            to_anchor(own[..., 2:4]) / 25.0,
        ],
        axis=-1,
    )
    np.testing.assert_allclose(feats, reference.astype(np.float32), rtol=1e-6, atol=1e-7)


def small_predictor(window: int = 4) -> IntentPredictor:
    torch.manual_seed(0)
    model = IntentLSTM(IntentModelConfig(hidden_size=8, horizon_steps=5))
    with torch.no_grad():
        model.head.weight.normal_(0, 0.5)
        model.head.bias.normal_(0, 0.5)
    return IntentPredictor(model, IntentLayout(window_steps=window, horizon_steps=5))


def _measured_input(world: World):
    """``world.decision_input()`` with every measured hostile (``measure_all``), not only those in range."""
    pos, vel = world.meas_pos, world.meas_vel
    valid = np.isfinite(pos).all(axis=-1)
    return dataclasses.replace(
        world.decision_input(),
        hostile_valid=valid,
        hostile_pos_m=np.where(valid[..., None], pos, 0.0),
        hostile_vel_m_s=np.where(valid[..., None], vel, 0.0),
    )


def _run_stage(stage: IntentStage, world: World, steps: int) -> list:
    outs = []
    for _ in range(steps):
        x = _measured_input(world)
        outs.append((x, stage(x)))
        world.step(np.tile([[0.0, 0.02]], (world.n, 1)))
    return outs


def test_stage_predicts_every_ready_slot_with_the_lstm_and_young_ones_by_cv() -> None:
    config = get_scenario("static")
    predictor = small_predictor()
    world = World(config, n=3, seed=4, measure_all=True)
    stage = IntentStage.for_scenario(config, predictor, n=3)
    outs = _run_stage(stage, world, 6)
    x, y = outs[-1]
    assert y is not x and y.validate() is y and y.predicted_m.shape == (3, config.n_hostiles, 5, 2)
    np.testing.assert_array_equal(y.lead_s, [1.0, 2.0, 3.0, 4.0, 5.0])
    assert stage.ready.all() and y.hostile_valid.all()
    np.testing.assert_array_equal(y.pos_m, x.pos_m)  # own state passes through
    wi, ki = np.nonzero(stage.ready)
    track, own = stage.history.windows(wi, ki)
    np.testing.assert_allclose(y.predicted_m[wi, ki], predictor.predict(track, own).positions_m, rtol=0, atol=1e-9)
    # The tracked estimate follows the measurement (10 m noise) closely.
    assert np.abs(y.hostile_pos_m - world.h_pos).max() < 60.0
    _, young = outs[1]
    np.testing.assert_allclose(
        young.predicted_m[..., 2, :], young.hostile_pos_m + 3.0 * young.hostile_vel_m_s, rtol=1e-12
    )
    encoded = ObservationLayout.for_scenario(config, intent_leads=(1, 5)).encode(y)
    assert encoded.shape == (3, ObservationLayout.for_scenario(config, intent_leads=(1, 5)).size)


def test_stage_is_deterministic() -> None:
    """(One world against its row of a batch: tests/test_one_world.py.)"""
    config = get_scenario("static")
    predictor = small_predictor()
    batched = _run_stage(IntentStage.for_scenario(config, predictor, 3), World(config, 3, seed=9, measure_all=True), 8)
    again = _run_stage(IntentStage.for_scenario(config, predictor, 3), World(config, 3, seed=9, measure_all=True), 8)
    for (_, a), (_, b) in zip(batched, again, strict=True):
        np.testing.assert_array_equal(a.predicted_m, b.predicted_m)
        np.testing.assert_array_equal(a.hostile_pos_m, b.hostile_pos_m)


@pytest.mark.one_world
def test_a_hostile_leaving_sensor_range_coasts_then_ends() -> None:
    config = get_scenario("contested")
    predictor = small_predictor()
    stage = IntentStage.for_scenario(config, predictor, n=1, coast_timeout_s=3.0)
    base = World(config, 1, seed=0).decision_input()
    k = base.k

    def frame(t: float, seen: bool, hostile_id: int = 0):
        valid = np.zeros((1, k), dtype=bool)
        valid[0, 0] = seen
        pos = np.zeros((1, k, 2))
        vel = np.zeros((1, k, 2))
        if seen:
            pos[0, 0] = [5000.0 + 15.0 * t, 5000.0]
            vel[0, 0] = [15.0, 0.0]
        ids = np.arange(k)[None].copy()
        ids[0, 0] = hostile_id
        return dataclasses.replace(
            base, t_s=np.array([t]), hostile_valid=valid, hostile_pos_m=pos, hostile_vel_m_s=vel, hostile_id=ids
        )

    for t in range(6):
        y = stage(frame(float(t), True))
    assert stage.ready[0, 0]
    for t in (6.0, 7.0, 8.0):  # out of range: the track coasts on its prediction, still a valid slot
        y = stage(frame(t, False))
        assert y.hostile_valid[0, 0] and not y.hostile_valid[0, 1:].any()
        np.testing.assert_allclose(y.hostile_pos_m[0, 0], [5000.0 + 15.0 * t, 5000.0], atol=1.0)
        assert stage.ready[0, 0]  # the window keeps coasting too
    y = stage(frame(9.0, False))  # unseen for more than 3 s: gone
    assert not y.hostile_valid.any() and not y.predicted_m.any() and not stage.ready.any()
    y = stage(frame(10.0, True, hostile_id=7))  # another hostile in the slot: a new track
    assert y.hostile_valid[0, 0] and y.hostile_id[0, 0] == 7 and not stage.ready[0, 0]
    stage.reset()
    with pytest.raises(InputError, match="hostile slots"):
        stage(World(config, 2, seed=0).decision_input())
    stage(frame(0.0, True))  # after a reset, time may start again
    with pytest.raises(InputError, match="reset those worlds"):
        stage(frame(0.0, True))


def test_stage_takes_the_scenario_noise_and_the_checkpoint_q() -> None:
    predictor = small_predictor()
    stage = IntentStage.for_scenario(get_scenario("static").replace(pos_noise_m=4.0), predictor, 2)
    assert stage.tracker.config == TrackerConfig(pos_noise_m=4.0)
    predictor.meta = dataclasses.replace(
        IntentPredictor.load("policies/intent").meta, extra={"tracker": {"q_m2_s3": 2.0}}
    )
    assert IntentStage.for_scenario(get_scenario("static"), predictor, 1).tracker.config.q_m2_s3 == 2.0
    with pytest.raises(ConfigError, match="decision step"):
        IntentStage.for_scenario(get_scenario("static").replace(dt_s=0.5), predictor, 1)


def test_collected_tracks_equal_a_track_manager_per_world_and_sensor_coverage_coasts() -> None:
    config = get_scenario("static")
    layout = IntentLayout(window_steps=6, horizon_steps=3)
    data = collect(config, 2, seed=3, layout=layout, rollout=RolloutConfig(max_steps=40))
    world = World(config, 2, seed=3, measure_all=True)
    managers = [TrackManager(TrackerConfig.for_scenario(config)) for _ in range(2)]
    from icsrl_mav.baselines.simple import StraightLinePolicy

    noise = np.random.default_rng([3, 0x1D7])
    rollout = RolloutConfig()
    turn = noise.standard_normal(2) * rollout.turn_noise_rad_s
    decay = float(np.exp(-config.dt_s / rollout.turn_noise_tau_s))
    policy = StraightLinePolicy(config)
    for step in range(20):
        for i, manager in enumerate(managers):
            pos, vel = world.meas_pos[i], world.meas_vel[i]
            dets = [Detection(*pos[j], *vel[j], track_id=str(j)) for j in range(config.n_hostiles)]
            tracks = manager.step(float(world.t_s[i]), dets).by_id()
            for j in range(config.n_hostiles):
                np.testing.assert_allclose(data.track[i * config.n_hostiles + j, step], tracks[str(j)].state, atol=1e-9)
        command = policy.decide(world.decision_input()).command
        turn = decay * turn + np.sqrt(1 - decay**2) * rollout.turn_noise_rad_s * noise.standard_normal(2)
        command[:, 1] += turn
        world.step(command)
    assert (data.index[:, 1] >= 5).all()

    contested = get_scenario("contested")
    sensed = collect(contested, 4, seed=1, layout=layout, rollout=RolloutConfig(max_steps=300, full_coverage=False))
    full = collect(contested, 4, seed=1, layout=layout, rollout=RolloutConfig(max_steps=300))
    assert 0 < len(sensed) < len(full)
    track, _, _ = sensed.windows()
    assert (np.abs(track).sum(axis=-1) > 0).all()  # every window lies inside one track's life


def test_scans_off_the_step_grid_predict_the_same_motion_from_their_own_time() -> None:
    """Hostiles at constant velocity, measured exactly, once on whole steps and once 0.3 s late:
    the late stage's windows are moved back onto the grid, so it predicts the same positions
    shifted by 0.3 s of motion."""
    predictor = small_predictor()
    config = get_scenario("static")
    base = World(config, 1, seed=0).decision_input()
    k = base.k
    vel = np.stack([np.linspace(-15, 15, k), np.linspace(10, -10, k)], axis=1)
    start = np.stack([np.linspace(2000, 8000, k), np.full(k, 5000.0)], axis=1)

    def frame(t: float):
        return dataclasses.replace(
            base,
            t_s=np.array([t]),
            pos_m=np.array([[1000.0 + 25.0 * t, 3000.0]]),
            vel_m_s=np.array([[25.0, 0.0]]),
            hostile_valid=np.ones((1, k), dtype=bool),
            hostile_pos_m=(start + t * vel)[None],
            hostile_vel_m_s=vel[None],
        )

    on_grid = IntentStage.for_scenario(config, predictor, 1)
    late = IntentStage.for_scenario(config, predictor, 1)
    for step in range(8):
        a = on_grid(frame(float(step)))
        b = late(frame(step + 0.3))
    assert on_grid.ready.all() and late.ready.all()
    np.testing.assert_allclose(b.predicted_m, a.predicted_m + 0.3 * vel[None, :, None, :], rtol=0, atol=1e-6)


@pytest.mark.parametrize("n", [1, 2])
def test_a_slot_keeps_the_id_of_its_track_while_it_coasts(n: int) -> None:
    """Slot 0 is taken by a new hostile (id 9 after 7): a new track, which keeps id 9 while it coasts
    unmeasured; a slot without a track passes the input's id through (both for one world and a batch)."""
    config = get_scenario("static")
    stage = IntentStage.for_scenario(config, small_predictor(), n)
    base = World(config, n, seed=0).decision_input()
    k = base.k

    def scan(t_s: float, ids: list[int], measured: list[bool]) -> DecisionInput:
        valid = np.tile(measured, (n, 1))
        pos = np.where(valid[..., None], np.full((n, k, 2), 1000.0 + 10.0 * t_s), 0.0)
        return dataclasses.replace(
            base,
            t_s=np.full(n, t_s),
            hostile_id=np.tile(ids, (n, 1)),
            hostile_valid=valid,
            hostile_pos_m=pos,
            hostile_vel_m_s=np.where(valid[..., None], np.full((n, k, 2), 10.0), 0.0),
        )

    others = list(range(1, k))
    first = stage(scan(0.0, [7, *others], [True] + [False] * (k - 1)))
    assert first.hostile_id[:, 0].tolist() == [7] * n and first.hostile_valid[:, 0].all()
    taken = stage(scan(1.0, [9, *others], [True] + [False] * (k - 1)))
    assert taken.hostile_id[:, 0].tolist() == [9] * n and stage.tracker.live[:, 0].all()
    coasting = stage(scan(2.0, [-1, *others], [False] * k))  # unmeasured: the track's own id stays
    assert coasting.hostile_id[:, 0].tolist() == [9] * n and coasting.hostile_valid[:, 0].all()
    assert coasting.hostile_id[:, 1].tolist() == [1] * n and not coasting.hostile_valid[:, 1].any()
