"""Track manager: Kalman maths against hand-computed values, lifecycle driven by timestamps, rejections."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from icsrl_mav.errors import TrackingError
from icsrl_mav.tracking import Detection, TrackerConfig, TrackManager, cv_extrapolate, process_noise, transition


def test_transition_and_process_noise_match_the_textbook_ncv_model() -> None:
    f = transition(2.0)
    np.testing.assert_array_equal(f, [[1, 0, 2, 0], [0, 1, 0, 2], [0, 0, 1, 0], [0, 0, 0, 1]])
    q = process_noise(2.0, 0.5)
    # q dt^3/3 = 0.5 * 8 / 3, q dt^2/2 = 0.5 * 4 / 2, q dt = 1.0; axes do not couple.
    assert q[0, 0] == pytest.approx(4.0 / 3.0) and q[1, 1] == pytest.approx(4.0 / 3.0)
    assert q[0, 2] == q[2, 0] == pytest.approx(1.0) and q[1, 3] == pytest.approx(1.0)
    assert q[2, 2] == pytest.approx(1.0) and q[3, 3] == pytest.approx(1.0)
    assert q[0, 1] == q[0, 3] == q[2, 3] == 0.0
    with pytest.raises(TrackingError):
        transition(0.0)


def test_predict_over_a_gap_uses_the_timestamp_difference() -> None:
    manager = TrackManager(TrackerConfig(q_m2_s3=0.5))
    manager.step(10.0, [Detection(100.0, 200.0, 10.0, -5.0, track_id="ICAO1")])
    snap = manager.step(12.0, []).tracks[0]  # dt = 2 s, no detection: a pure prediction
    np.testing.assert_allclose(snap.state, [120.0, 190.0, 10.0, -5.0])
    # P = F P0 F' + Q with P0 = diag(100, 100, 0.25, 0.25), dt = 2, q = 0.5.
    assert snap.covariance[0, 0] == pytest.approx(100.0 + 4 * 0.25 + 0.5 * 8 / 3)
    assert snap.covariance[0, 2] == pytest.approx(2 * 0.25 + 0.5 * 4 / 2)
    assert snap.covariance[2, 2] == pytest.approx(0.25 + 0.5 * 2)
    assert snap.coasting and snap.misses == 1 and snap.last_update_s == 10.0

    # An irregular step: 0.5 s later the track has moved 0.5 s worth.
    manager.step(12.5, [Detection(125.0, 187.5, 10.0, -5.0, track_id="ICAO1")])
    assert manager.tracks()[0].state[0] == pytest.approx(125.0, abs=1e-6)


def test_position_only_update_matches_hand_computed_gain() -> None:
    manager = TrackManager(TrackerConfig(q_m2_s3=0.0, pos_noise_m=10.0, birth_vel_std_m_s=20.0))
    manager.step(0.0, [Detection(0.0, 0.0, track_id="a")])
    snap = manager.step(1.0, [Detection(10.0, 0.0, track_id="a")]).tracks[0]
    # Prior after dt = 1: P_nn = 100 + 400 = 500, P_n,vn = 400, R = 100.
    # K_n = 500 / 600, K_vn = 400 / 600; the innovation is 10 m north.
    assert snap.state[0] == pytest.approx(10.0 * 500 / 600)
    assert snap.state[2] == pytest.approx(10.0 * 400 / 600)
    assert snap.state[1] == pytest.approx(0.0) and snap.state[3] == pytest.approx(0.0)
    assert snap.covariance[0, 0] == pytest.approx(500 * 100 / 600)
    assert snap.covariance[2, 2] == pytest.approx(400 - 400 * 400 / 600)
    assert not snap.coasting and snap.updates == 2


def test_position_velocity_update_fuses_both() -> None:
    manager = TrackManager(TrackerConfig(q_m2_s3=0.0, pos_noise_m=10.0, vel_noise_m_s=1.0))
    manager.step(0.0, [Detection(0.0, 0.0, 0.0, 0.0, track_id="a")])
    snap = manager.step(1.0, [Detection(0.0, 0.0, 2.0, 0.0, track_id="a")]).tracks[0]
    # Prior P = [[101, 1], [1, 1]] per axis (dt = 1); R = diag(100, 1); z - Hx = (0, 2).
    p = np.array([[101.0, 1.0], [1.0, 1.0]])
    k = p @ np.linalg.inv(p + np.diag([100.0, 1.0]))
    expected = k @ np.array([0.0, 2.0])
    assert snap.state[0] == pytest.approx(expected[0])
    assert snap.state[2] == pytest.approx(expected[1])


def test_track_lifecycle_birth_coast_delete_by_timestamps() -> None:
    manager = TrackManager(TrackerConfig(coast_timeout_s=3.0))
    first = manager.step(0.0, [Detection(0.0, 0.0, 15.0, 0.0, track_id="A"), Detection(5e3, 0.0, track_id="B")])
    assert first.born == ("A", "B") and [t.track_id for t in first.tracks] == ["A", "B"]
    manager.step(1.0, [Detection(15.0, 0.0, 15.0, 0.0, track_id="A"), Detection(5e3, 0.0, track_id="B")])
    coast = manager.step(4.0, [Detection(60.0, 0.0, 15.0, 0.0, track_id="A")])
    assert coast.by_id()["B"].coasting and coast.by_id()["B"].misses == 1 and coast.deleted == ()
    assert not coast.by_id()["A"].coasting
    gone = manager.step(4.5, [Detection(67.5, 0.0, 15.0, 0.0, track_id="A")])
    assert gone.deleted == ("B",) and [t.track_id for t in gone.tracks] == ["A"]
    reborn = manager.step(5.0, [Detection(75.0, 0.0, 15.0, 0.0, track_id="A"), Detection(5e3, 0.0, track_id="B")])
    assert reborn.born == ("B",) and reborn.by_id()["B"].born_s == 5.0


def test_rejected_scans_and_detections_change_nothing() -> None:
    manager = TrackManager()
    manager.step(1.0, [Detection(0.0, 0.0, 15.0, 0.0, track_id="A")])
    before = manager.tracks()[0]
    for t_s, kind in ((1.0, "duplicate"), (0.5, "out-of-order"), (math.nan, "not a finite")):
        result = manager.step(t_s, [Detection(1.0, 1.0, track_id="A")])
        assert not result.accepted and kind in result.rejections[0].reason
        with pytest.raises(TrackingError, match=kind):
            manager.step(t_s, [], strict=True)
    assert manager.t_s == 1.0
    np.testing.assert_array_equal(manager.tracks()[0].state, before.state)

    result = manager.step(
        2.0,
        [
            Detection(math.nan, 0.0, track_id="A"),
            Detection(0.0, math.inf, track_id="B"),
            Detection(0.0, 0.0, 1.0, None, track_id="C"),
            Detection(15.0, 0.0, 15.0, 0.0, track_id="A"),
            Detection(16.0, 0.0, 15.0, 0.0, track_id="A"),
        ],
    )
    reasons = {r.index: r.reason for r in result.rejections}
    assert result.accepted and set(reasons) == {0, 1, 2, 4}
    assert "non-finite" in reasons[0] and "non-finite" in reasons[1]
    assert "both components" in reasons[2] and "duplicate detection" in reasons[4]
    assert [t.track_id for t in result.tracks] == ["A"] and result.tracks[0].updates == 2
    with pytest.raises(TrackingError, match="non-finite"):
        manager.step(3.0, [Detection(math.nan, 0.0)], strict=True)
    odd = manager.step(np.float32(3.0), [(1.0, 2.0), Detection("x", 0.0)])  # type: ignore[list-item,arg-type]
    assert odd.accepted and [r.index for r in odd.rejections] == [0, 1]
    assert "not a Detection" in odd.rejections[0].reason and "not numeric" in odd.rejections[1].reason
    assert not manager.step("4", []).accepted  # type: ignore[arg-type]


def test_snapshots_are_immutable_copies() -> None:
    manager = TrackManager()
    snap = manager.step(0.0, [Detection(0.0, 0.0, 15.0, 0.0, track_id="A")]).tracks[0]
    with pytest.raises(ValueError):
        snap.state[0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.t_s = 3.0  # type: ignore[misc]
    manager.step(1.0, [Detection(15.0, 0.0, 15.0, 0.0, track_id="A")])
    np.testing.assert_array_equal(snap.state, [0.0, 0.0, 15.0, 0.0])
    predicted = manager.predict(3.0)[0]
    assert predicted.t_s == 3.0 and predicted.state[0] == pytest.approx(manager.tracks()[0].state[0] + 30.0, abs=1)
    assert manager.t_s == 1.0  # predict() leaves the tracker alone
    with pytest.raises(TrackingError):
        manager.predict(0.5)


def test_gated_nearest_neighbour_keeps_untagged_tracks_apart() -> None:
    rng = np.random.default_rng(3)
    manager = TrackManager(TrackerConfig(use_velocity=False))
    targets = np.array([[0.0, 0.0, 15.0, 0.0], [0.0, 300.0, 0.0, 15.0]])
    ids_at_start: dict[int, str] = {}
    for step in range(20):
        t = float(step)
        truth = targets[:, :2] + t * targets[:, 2:]
        order = rng.permutation(2)
        dets = [Detection(*(truth[j] + rng.normal(0, 10.0, 2))) for j in order]
        result = manager.step(t, dets)
        assert len(result.tracks) == 2
        for snap in result.tracks:
            j = int(np.argmin(np.linalg.norm(truth - snap.state[:2], axis=1)))
            ids_at_start.setdefault(j, snap.track_id)
            assert ids_at_start[j] == snap.track_id
    final = manager.tracks()
    speeds = sorted(np.linalg.norm(s.state[2:]) for s in final)
    assert speeds == pytest.approx([15.0, 15.0], abs=3.0)
    # A detection far outside every gate starts a new track instead of corrupting one.
    result = manager.step(20.0, [Detection(5_000.0, 5_000.0)])
    assert len(result.born) == 1 and len(result.tracks) == 3


def test_cv_extrapolate() -> None:
    out = cv_extrapolate(np.array([[1.0, 2.0, 3.0, -1.0]]), np.array([1.0, 2.0]))
    np.testing.assert_allclose(out, [[[4.0, 1.0], [7.0, 0.0]]])


def test_tracker_config_for_scenario_takes_the_sensor_noise_from_the_scenario() -> None:
    from icsrl_mav.errors import ConfigError
    from icsrl_mav.scenario import get_scenario

    noisy = get_scenario("static").replace(pos_noise_m=3.0, vel_noise_m_s=0.2)
    config = TrackerConfig.for_scenario(noisy, q_m2_s3=1.0)
    assert (config.pos_noise_m, config.vel_noise_m_s, config.q_m2_s3) == (3.0, 0.2, 1.0)
    np.testing.assert_allclose(np.diag(config.r_position_velocity), [9.0, 9.0, 0.04, 0.04])
    assert TrackerConfig() == TrackerConfig.for_scenario(get_scenario("static"))
    with pytest.raises(ConfigError, match="no field"):
        TrackerConfig.for_scenario(noisy, q=1.0)
    with pytest.raises(ConfigError, match="max_scan_gap_s"):
        TrackerConfig(max_scan_gap_s=1.0)
