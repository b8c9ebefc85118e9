"""The batched Kalman filter against filterpy, track by track, and the world tracker built on it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from icsrl_mav.errors import InputError
from icsrl_mav.tracking import BatchTracker, Detection, TrackerConfig, TrackManager, batched
from icsrl_mav.tracking.model import H_POSITION, H_POSITION_VELOCITY, process_noise, transition

CONFIG = TrackerConfig(q_m2_s3=5.0, pos_noise_m=10.0, vel_noise_m_s=0.5)


def _filterpy_track(x0: np.ndarray, p0: np.ndarray) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = x0.reshape(4, 1).copy()
    kf.P = p0.copy()
    return kf


def test_batched_predict_and_update_equal_filterpy_per_track_on_the_samescans() -> None:
    """(N, K) = (3, 4) tracks, a different dt per world every scan, a random subset of slots
    updated (some position only, some position and velocity): equal to filterpy to 1e-9."""
    rng = np.random.default_rng(7)
    n, k = 3, 4
    truth = rng.normal(0, 1000, (n, k, 4))
    truth[..., 2:] = rng.normal(0, 15, (n, k, 2))
    has_vel = rng.random((n, k)) < 0.5
    x, p = batched.initiate(truth[..., :2], truth[..., 2:], has_vel, CONFIG)
    kfs = [[_filterpy_track(x[i, j], p[i, j]) for j in range(k)] for i in range(n)]
    r_pos, r_pv = CONFIG.r_position, CONFIG.r_position_velocity
    for _ in range(30):
        dt = rng.uniform(0.2, 3.0, n)
        x, p = batched.predict(x, p, dt[:, None], CONFIG.q_m2_s3)
        truth[..., :2] += dt[:, None, None] * truth[..., 2:]
        z = truth + rng.normal(0, 1, truth.shape) * np.array([10.0, 10.0, 0.5, 0.5])
        mask = rng.random((n, k)) < 0.6
        pv = mask & has_vel
        po = mask & ~has_vel
        i = np.nonzero(pv)
        x[i], p[i] = batched.update(x[i], p[i], z[i], r_pv)
        i = np.nonzero(po)
        x[i], p[i] = batched.update(x[i], p[i], z[i][:, :2], r_pos)
        for a in range(n):
            for b in range(k):
                kf = kfs[a][b]
                kf.predict(F=transition(dt[a]), Q=process_noise(dt[a], CONFIG.q_m2_s3))
                if pv[a, b]:
                    kf.update(z[a, b].reshape(4, 1), R=r_pv, H=H_POSITION_VELOCITY)
                elif po[a, b]:
                    kf.update(z[a, b, :2].reshape(2, 1), R=r_pos, H=H_POSITION)
                np.testing.assert_allclose(x[a, b], kf.x[:, 0], rtol=1e-9, atol=1e-9)
                np.testing.assert_allclose(p[a, b], kf.P, rtol=1e-9, atol=1e-9)


def test_zero_dt_predict_leaves_the_track_and_initiate_matches_the_manager() -> None:
    x, p = batched.initiate(np.array([[1.0, 2.0]]), np.array([[3.0, 4.0]]), np.array([False]), CONFIG)
    np.testing.assert_array_equal(x, [[1.0, 2.0, 0.0, 0.0]])  # position-only birth: velocity unknown
    np.testing.assert_array_equal(np.diag(p[0]), [100.0, 100.0, 400.0, 400.0])
    x2, p2 = batched.predict(x, p, 0.0, CONFIG.q_m2_s3)
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(p2, p)
    manager = TrackManager(CONFIG)
    snap = manager.step(0.0, [Detection(1.0, 2.0, 3.0, 4.0, track_id="a")]).tracks[0]
    xb, pb = batched.initiate(np.array([1.0, 2.0]), np.array([3.0, 4.0]), True, CONFIG)
    np.testing.assert_array_equal(snap.state, xb)
    np.testing.assert_array_equal(snap.covariance, pb)


def scans(steps: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two worlds, three slots: noisy measurements of straight-flying hostiles, some slots unseen."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5, 1.5, (steps, 2)), axis=0)
    start = rng.normal(0, 500, (2, 3, 2))
    vel = rng.normal(0, 15, (2, 3, 2))
    pos = start[None] + t[:, :, None, None] * vel[None] + rng.normal(0, 10, (steps, 2, 3, 2))
    meas_vel = vel[None] + rng.normal(0, 0.5, (steps, 2, 3, 2))
    valid = rng.random((steps, 2, 3)) < 0.7
    valid[:, 1, 2] = False
    valid[2:9, 0, 0] = False  # slot (0, 0) unseen for a while: coasts, then is deleted
    return t, pos, meas_vel, valid


def test_batch_tracker_equals_one_track_manager_per_world() -> None:
    config = TrackerConfig(coast_timeout_s=4.0)
    t, pos, vel, valid = scans(20, seed=3)
    tracker = BatchTracker(2, 3, config)
    managers = [TrackManager(config), TrackManager(config)]
    saw_delete = False
    for s in range(t.shape[0]):
        out = tracker.update(t[s], pos[s], vel[s], valid[s])
        saw_delete |= bool(out.deleted.any())
        for i, manager in enumerate(managers):
            dets = [Detection(*pos[s, i, j], *vel[s, i, j], track_id=str(j)) for j in range(3) if valid[s, i, j]]
            tracks = manager.step(float(t[s, i]), dets).by_id()
            assert sorted(tracks) == [str(j) for j in np.flatnonzero(out.live[i])]
            for j in np.flatnonzero(out.live[i]):
                snap = tracks[str(j)]
                np.testing.assert_allclose(out.state[i, j], snap.state, rtol=1e-9, atol=1e-9)
                np.testing.assert_allclose(out.covariance[i, j], snap.covariance, rtol=1e-9, atol=1e-9)
                assert out.coasting[i, j] == snap.coasting
    assert saw_delete


def test_batch_tracker_births_coasts_deletes_and_resets() -> None:
    tracker = BatchTracker(2, 2, TrackerConfig(coast_timeout_s=2.0))
    pos = np.array([[[0.0, 0.0], [100.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    vel = np.full((2, 2, 2), 10.0)
    first = tracker.update(np.array([0.0, 5.0]), pos, vel, np.array([[True, True], [True, False]]))
    assert first.born.tolist() == [[True, True], [True, False]] and first.live.tolist() == first.born.tolist()
    coast = tracker.update(np.array([1.0, 6.0]), pos, vel, np.array([[True, False], [False, False]]))
    assert coast.coasting.tolist() == [[False, True], [True, False]]
    np.testing.assert_allclose(coast.state[0, 1], [110.0, 10.0, 10.0, 10.0])  # the prediction
    gone = tracker.update(np.array([3.0, 7.0]), pos, vel, np.array([[True, False], [False, False]]))
    assert gone.deleted.tolist() == [[False, True], [False, False]] and gone.live.tolist() == [
        [True, False],
        [True, False],
    ]
    np.testing.assert_array_equal(gone.state[0, 1], 0.0)
    tracker.reset(np.array([False, True]))
    assert tracker.live.tolist() == [[True, False], [False, False]] and np.isnan(tracker.t_s[1])
    again = tracker.update(np.array([4.0, 0.0]), pos, vel, np.ones((2, 2), dtype=bool))  # world 1 restarts at 0 s
    assert again.born.tolist() == [[False, True], [True, True]]


def test_batch_tracker_refuses_bad_times_and_drops_bad_measurements() -> None:
    tracker = BatchTracker(2, 1, TrackerConfig(max_abs_position_m=1e6, max_speed_m_s=100.0))
    ok = np.ones((2, 1), dtype=bool)
    tracker.update(np.array([1.0, 1.0]), np.zeros((2, 1, 2)), np.zeros((2, 1, 2)), ok)
    before = tracker.x.copy()
    for times in ([1.0, 2.0], [2.0, np.nan], [0.5, 3.0]):
        with pytest.raises(InputError, match="reset those worlds"):
            tracker.update(np.array(times), np.zeros((2, 1, 2)), np.zeros((2, 1, 2)), ok)
    np.testing.assert_array_equal(tracker.x, before)
    with pytest.raises(InputError, match="need t_s"):
        tracker.update(np.array([2.0]), np.zeros((2, 1, 2)), None, ok)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # flagged, not warned about (no errstate around the checks)
        pos = np.array([[[1e308, 0.0]], [[np.nan, 0.0]]])
        out = tracker.update(np.array([2.0, 2.0]), pos, np.zeros((2, 1, 2)), ok)
        assert out.rejected.all() and out.coasting.all() and np.isfinite(out.state).all()
        fast = tracker.update(np.array([3.0, 3.0]), np.zeros((2, 1, 2)), np.array([[[1e3, 0.0]], [[0.0, 50.0]]]), ok)
        assert fast.rejected.tolist() == [[True], [False]] and np.isfinite(fast.state).all()
        wild = np.array([[[1e308, 1e308]], [[np.inf, np.nan]]])
        out = tracker.update(np.array([4.0, 4.0]), np.zeros((2, 1, 2)), wild, ok)
        assert out.rejected.all() and np.isfinite(out.state).all()


def test_the_gain_inverse_is_numpys_bit_for_bit() -> None:
    rng = np.random.default_rng(4)
    for shape in ((4, 4), (1, 4, 4), (3, 5, 4, 4), (2, 2, 2)):
        a = rng.normal(size=shape)
        s = a @ np.swapaxes(a, -1, -2) + np.eye(shape[-1])  # symmetric positive definite, as S is
        np.testing.assert_array_equal(batched._inverse(s), np.linalg.inv(s))
