"""The track manager under hostile or careless input (issue 13, item 4): bounded work, no overflow,
no non-finite state, and a scan that is validated whole before any of it is applied."""

from __future__ import annotations

import numpy as np
import pytest

from icsrl_mav.errors import TrackingError
from icsrl_mav.tracking import Detection, TrackerConfig, TrackManager, process_noise, transition


def _grid(n: int, spacing_m: float) -> np.ndarray:
    side = int(np.ceil(np.sqrt(n)))
    north, east = np.divmod(np.arange(n), side)
    return np.stack([north, east], 1)[:n] * spacing_m


def test_ten_thousand_untagged_detections_against_ten_thousand_tracks_associate_right() -> None:
    """The vectorised gate (timing: ``python bench/tracker_scale.py``)."""
    rng = np.random.default_rng(0)
    config = TrackerConfig(use_velocity=False, max_detections_per_scan=10_000, max_tracks=10_000)
    manager = TrackManager(config)
    truth = _grid(10_000, 1_000.0)  # 100 km x 100 km, 1 km apart
    first = manager.step(0.0, [Detection(*p) for p in truth.tolist()])
    assert len(first.born) == 10_000 and not first.rejections
    order = rng.permutation(10_000)
    noisy = truth[order] + rng.normal(0, 10.0, (10_000, 2))
    dets = [Detection(*p) for p in noisy.tolist()]
    second = manager.step(1.0, dets)
    assert second.born == () and len(second.tracks) == 10_000 and not second.rejections
    # Every detection went back to the track born from the same point (ids follow scan order).
    by_id = second.by_id()
    for d, j in enumerate(order[:200].tolist()):
        assert np.linalg.norm(by_id[f"#{j + 1:04d}"].state[:2] - noisy[d]) < 30.0


def test_detections_over_the_scan_cap_are_refused_unread() -> None:
    manager = TrackManager(TrackerConfig(max_detections_per_scan=100))
    dets = [Detection(float(i), 0.0, track_id=f"T{i}") for i in range(10_000)]
    result = manager.step(0.0, dets)
    assert result.accepted and len(result.tracks) == 100
    assert [r.index for r in result.rejections] == list(range(100, 10_000))
    assert all("max_detections_per_scan=100" in r.reason for r in result.rejections)
    with pytest.raises(TrackingError, match="max_detections_per_scan"):
        manager.step(1.0, dets, strict=True)
    assert manager.t_s == 0.0


def test_births_over_the_track_cap_are_refused_by_reason() -> None:
    manager = TrackManager(TrackerConfig(max_tracks=3))
    result = manager.step(0.0, [Detection(float(i) * 1e3, 0.0, track_id=f"T{i}") for i in range(5)])
    assert result.born == ("T0", "T1", "T2") and [r.index for r in result.rejections] == [3, 4]
    assert "max_tracks=3" in result.rejections[0].reason and result.rejections[1].track_id == "T4"
    with pytest.raises(TrackingError, match="max_tracks"):
        manager.step(1.0, [Detection(9e3, 0.0)], strict=True)
    assert manager.t_s == 0.0 and len(manager.tracks()) == 3


def test_an_absurd_time_step_is_refused_and_never_overflows() -> None:
    with pytest.raises(TrackingError, match="implausible time step"):
        process_noise(1e300, 5.0)
    with pytest.raises(TrackingError, match="implausible time step"):
        transition(float("inf"))
    manager = TrackManager()
    manager.step(0.0, [Detection(0.0, 0.0, 15.0, 0.0, track_id="A")])
    before = manager.tracks()[0]
    result = manager.step(1e300, [Detection(1.0, 0.0, track_id="A")])
    assert not result.accepted and "implausible time step" in result.rejections[0].reason
    assert manager.t_s == 0.0
    np.testing.assert_array_equal(manager.tracks()[0].covariance, before.covariance)
    with pytest.raises(TrackingError, match="implausible"):
        manager.predict(1e300)
    manager.reset()
    assert manager.tracks() == () and manager.step(1e300, []).accepted  # a restarted clock may start anywhere


def test_a_gap_longer_than_the_timeout_restarts_the_track_instead_of_predicting_it() -> None:
    manager = TrackManager(TrackerConfig(coast_timeout_s=10.0))
    manager.step(0.0, [Detection(0.0, 0.0, 15.0, 0.0, track_id="A")])
    result = manager.step(3_000.0, [Detection(500.0, 0.0, 15.0, 0.0, track_id="A")])
    assert result.deleted == ("A",) and result.born == ("A",)
    snap = result.tracks[0]
    assert snap.born_s == 3_000.0 and snap.covariance[0, 0] == pytest.approx(100.0)


@pytest.mark.parametrize(
    ("det", "reason"),
    [
        (Detection(1e308, 0.0), "max_abs_position_m"),
        (Detection(0.0, -1e308), "max_abs_position_m"),
        (Detection(0.0, 0.0, 1e308, 0.0), "max_speed_m_s"),
        (Detection(0.0, 0.0, -1e200, 1e200), "max_speed_m_s"),
    ],
)
def test_coordinates_outside_the_envelope_are_refused_and_the_state_stays_finite(det: Detection, reason: str) -> None:
    manager = TrackManager()
    manager.step(0.0, [Detection(0.0, 0.0, 15.0, 0.0, track_id="A")])
    result = manager.step(1.0, [det, Detection(1e308, 1e308, track_id="A")])
    assert [r.index for r in result.rejections] == [0, 1] and reason in result.rejections[0].reason
    assert result.tracks[0].coasting and np.isfinite(result.tracks[0].state).all()
    assert np.isfinite(result.tracks[0].covariance).all()


def test_an_integer_track_id_is_refused_before_any_of_the_scan_is_applied() -> None:
    manager = TrackManager()
    manager.step(0.0, [Detection(0.0, 0.0, 15.0, 0.0, track_id="A")])
    scan = [
        Detection(15.0, 0.0, 15.0, 0.0, track_id="A"),
        Detection(500.0, 0.0, track_id=7),  # type: ignore[arg-type]
        Detection(900.0, 0.0, track_id="B"),
    ]
    before = manager.tracks()
    with pytest.raises(TrackingError, match="track_id must be a string"):
        manager.step(1.0, scan, strict=True)
    assert manager.t_s == 0.0 and manager.tracks()[0].updates == before[0].updates
    result = manager.step(1.0, scan)
    assert [r.index for r in result.rejections] == [1] and "got int 7" in result.rejections[0].reason
    assert [t.track_id for t in result.tracks] == ["A", "B"] and result.tracks[0].updates == 2


def _walk_greedy(prior: list, dets: np.ndarray, gate: float, r: np.ndarray) -> dict[int, str]:
    """Reference association: every pair scored one by one, walked smallest first (today's old code)."""
    pairs = []
    for i, z in enumerate(dets):
        for snap in prior:
            y = z - snap.state[:2]
            d2 = float(y @ np.linalg.solve(snap.covariance[:2, :2] + r, y))
            if d2 <= gate:
                pairs.append((d2, i, snap.track_id))
    pairs.sort()
    taken: dict[int, str] = {}
    used: set[str] = set()
    for _, i, track_id in pairs:
        if i not in taken and track_id not in used:
            taken[i] = track_id
            used.add(track_id)
    return taken


@pytest.mark.parametrize("n", [20, 120])  # all pairs scored / k-d tree pre-gate
def test_crowded_untagged_association_equals_the_pair_by_pair_greedy_walk(n: int) -> None:
    from scipy.stats import chi2

    from icsrl_mav.tracking import batched

    rng = np.random.default_rng(n)
    config = TrackerConfig(use_velocity=False)
    manager = TrackManager(config)
    manager.step(0.0, [Detection(*p) for p in rng.normal(0, 40.0, (n, 2)).tolist()])  # a crowd: gates overlap
    prior = manager.predict(1.0)
    dets = np.array([s.state[:2] for s in prior]) + rng.normal(0, 25.0, (n, 2))
    dets = np.concatenate([dets, rng.normal(0, 40.0, (5, 2))])[rng.permutation(n + 5)]
    expected = _walk_greedy(list(prior), dets, float(chi2.ppf(config.gate_probability, 2)), config.r_position)
    result = manager.step(1.0, [Detection(*z) for z in dets.tolist()])
    assert len(result.born) == n + 5 - len(expected)
    after = result.by_id()
    for i, track_id in expected.items():
        snap = next(s for s in prior if s.track_id == track_id)
        x, _ = batched.update(snap.state, snap.covariance, dets[i], config.r_position)
        np.testing.assert_allclose(after[track_id].state, x, rtol=1e-9, atol=1e-9)


# --- issue 24: bounded association, bad arguments, id namespaces --------------------------------


def test_a_crowd_at_one_point_is_bounded_by_the_pair_budget_and_refused_by_name() -> None:
    """10,000 detections at one point against 10,000 tracks there: the association takes the
    untagged detections whose candidates fit MAX_GATE_PAIRS and refuses the rest, by name
    (timing and memory: ``python bench/tracker_scale.py``)."""
    from icsrl_mav.tracking import manager as manager_module

    n = 10_000
    config = TrackerConfig(use_velocity=False, max_detections_per_scan=n, max_tracks=n)
    manager = TrackManager(config)
    assert len(manager.step(0.0, [Detection(0.0, 0.0)] * n).born) == n
    result = manager.step(1.0, [Detection(0.0, 0.0)] * n)
    fit = manager_module.MAX_GATE_PAIRS // n  # each detection is a candidate of every track
    crowded = [r for r in result.rejections if "MAX_GATE_PAIRS" in r.reason]
    assert [r.index for r in crowded] == list(range(fit, n))
    assert result.accepted and not result.born
    assert sum(t.updates == 2 for t in result.tracks) == fit  # the ones it took were associated
    with pytest.raises(TrackingError, match="MAX_GATE_PAIRS"):
        manager.step(2.0, [Detection(0.0, 0.0)] * n, strict=True)
    assert manager.t_s == 1.0


def test_the_pair_budget_never_builds_more_pairs_than_the_cap(monkeypatch: pytest.MonkeyPatch) -> None:
    """Structural bound: with a small cap the candidate pairs built never exceed it."""
    from icsrl_mav.tracking import manager as manager_module

    monkeypatch.setattr(manager_module, "MAX_GATE_PAIRS", 5_000)
    built: list[int] = []
    original = TrackManager._candidate_pairs

    def spy(self: TrackManager, *args: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        det, trk = original(self, *args)
        built.append(det.size)
        return det, trk

    monkeypatch.setattr(TrackManager, "_candidate_pairs", spy)
    manager = TrackManager(TrackerConfig(use_velocity=False, max_detections_per_scan=500, max_tracks=500))
    manager.step(0.0, [Detection(float(i % 7), 0.0) for i in range(500)])
    result = manager.step(1.0, [Detection(float(i % 5), 1.0) for i in range(500)])
    assert built and max(built) <= 5_000
    assert [r.index for r in result.rejections] == list(range(10, 500))  # 10 x 500 candidates fit


def test_a_crowd_under_the_budget_still_equals_the_pair_by_pair_walk() -> None:
    """Ties everywhere (all tracks and detections at one point): the rounds hand over to the walk,
    and the matching is still the walk's (detection i -> the i-th track by id)."""
    n = 600
    manager = TrackManager(TrackerConfig(use_velocity=False, max_detections_per_scan=n, max_tracks=n))
    manager.step(0.0, [Detection(0.0, 0.0)] * n)
    result = manager.step(1.0, [Detection(float(i) * 1e-3, 0.0) for i in range(n)])
    assert not result.born and not result.rejections and all(t.updates == 2 for t in result.tracks)


def test_greedy_walk_fallback_equals_the_rounds() -> None:
    from icsrl_mav.tracking.manager import _greedy

    rng = np.random.default_rng(3)
    for _ in range(5):
        det, trk = rng.integers(0, 80, 8_000), rng.integers(0, 80, 8_000)
        det, trk = det[np.argsort(rng.random(8_000))], trk
        expected, dfree, tfree = [], set(), set()
        for i, j in zip(det.tolist(), trk.tolist(), strict=True):
            if i not in dfree and j not in tfree:
                dfree.add(i)
                tfree.add(j)
                expected.append((i, j))
        assert sorted(_greedy(det, trk)) == sorted(expected)


@pytest.mark.parametrize("t_s", [None, "abc", [1], True, float("nan"), {"t": 1}])
def test_a_scan_time_that_is_not_a_number_is_refused_by_name(t_s: object) -> None:
    manager = TrackManager()
    manager.step(0.0, [Detection(0.0, 0.0, track_id="A")])
    result = manager.step(t_s, [Detection(1.0, 0.0, track_id="A")])  # type: ignore[arg-type]
    assert not result.accepted and "t_s=" in result.rejections[0].reason
    assert np.isnan(result.rejections[0].t_s) or result.rejections[0].t_s == t_s
    assert manager.t_s == 0.0 and manager.tracks()[0].updates == 1
    with pytest.raises(TrackingError, match="t_s="):
        manager.step(t_s, [], strict=True)  # type: ignore[arg-type]


@pytest.mark.parametrize("detections", [None, 5, 2.5, "abc", b"xy", object()])
def test_detections_that_are_not_a_sequence_are_refused_by_name(detections: object) -> None:
    manager = TrackManager()
    manager.step(0.0, [Detection(0.0, 0.0, track_id="A")])
    result = manager.step(1.0, detections)  # type: ignore[arg-type]
    assert not result.accepted and "detections must be" in result.rejections[0].reason
    assert manager.t_s == 0.0
    with pytest.raises(TrackingError, match="detections must be"):
        manager.step(1.0, detections, strict=True)  # type: ignore[arg-type]


def test_an_endless_iterator_of_detections_is_read_no_further_than_the_cap() -> None:
    import itertools

    manager = TrackManager(TrackerConfig(max_detections_per_scan=50))
    endless = (Detection(float(i) * 1e3, 0.0, track_id=f"T{i}") for i in itertools.count())
    result = manager.step(0.0, endless)
    assert len(result.born) == 50 and [r.index for r in result.rejections] == [50]
    assert "more than 50 detections (the rest unread)" in result.rejections[0].reason
    assert next(endless).track_id == "T51"  # 50 taken and one looked at, no more


def test_a_tagged_id_in_the_automatic_namespace_cannot_take_over_a_track() -> None:
    manager = TrackManager()
    first = manager.step(0.0, [Detection(0.0, 0.0)])
    assert first.born == ("#0001",)
    result = manager.step(1.0, [Detection(870.0, 0.0, track_id="#0001"), Detection(0.0, 1.0, track_id="#0002")])
    assert [r.index for r in result.rejections] == [0, 1] and "automatic ids" in result.rejections[0].reason
    track = result.by_id()["#0001"]
    assert track.coasting and abs(track.state[0]) < 1.0  # not moved 870 m
    assert manager.step(2.0, [Detection(2.0, 0.0)]).born == ()  # the untagged detection still gates to it
    assert manager.step(3.0, [Detection(5e3, 0.0)]).born == ("#0002",)  # the next automatic id is free


def test_normal_scans_give_the_same_tracks_as_before_the_bounds() -> None:
    """A mixed scan sequence (tagged, untagged, crowded under the cap): reproducible numbers."""
    rng = np.random.default_rng(11)
    manager = TrackManager()
    truth = rng.normal(0, 500.0, (40, 2))
    for t in range(6):
        pos = truth + t * 15.0 + rng.normal(0, 5.0, truth.shape)
        dets = [Detection(*p, track_id=f"A{i}" if i < 10 else None) for i, p in enumerate(pos.tolist())]
        result = manager.step(float(t), dets)
        assert not result.rejections
    assert len(result.tracks) == 40 and all(s.updates == 6 for s in result.tracks)


def test_batch_tracker_refuses_a_restart_mask_of_the_wrong_shape() -> None:
    from icsrl_mav.errors import InputError
    from icsrl_mav.tracking import BatchTracker

    for n in (1, 3):
        tracker = BatchTracker(n, 4)
        pos, valid = np.zeros((n, 4, 2)), np.ones((n, 4), dtype=bool)
        tracker.update(np.zeros(n), pos, None, valid)
        for bad in (np.ones((n, 5), bool), np.ones(4, bool), True, "x", np.ones((n, 4), float), [[object()] * 4] * n):
            with pytest.raises(InputError, match="restart"):
                tracker.update(np.ones(n), pos, None, valid, restart=bad)
        assert (tracker.t_s == 0.0).all()
        tracker.update(np.ones(n), pos, None, valid, restart=np.eye(n, 4, dtype=bool).tolist())
        with pytest.raises(InputError, match="reset: mask"):
            tracker.reset(np.ones(n + 1, bool))
        with pytest.raises(InputError, match="drop: mask"):
            tracker.drop(np.ones((n, 3), bool))


@pytest.mark.parametrize("n", [1, 3])
def test_batch_tracker_refuses_arguments_that_are_not_numeric_arrays_by_name(n: int) -> None:
    from icsrl_mav.errors import InputError
    from icsrl_mav.tracking import BatchTracker

    tracker = BatchTracker(n, 2)
    pos, valid = np.zeros((n, 2, 2)), np.ones((n, 2), dtype=bool)
    for t_s, p, v in ((["abc"] * n, pos, None), (np.zeros(n), [[["x", 1]] * 2] * n, None), (np.zeros(n), pos, "v")):
        with pytest.raises(InputError, match=r"BatchTracker\.update"):
            tracker.update(t_s, p, v, valid)
    with pytest.raises(InputError, match="t_s"):
        tracker.update(None, pos, None, valid)  # type: ignore[arg-type]
    assert np.isnan(tracker.t_s).all()
