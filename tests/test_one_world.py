"""The one-world copies (icsrl_mav/one_world.py) against the batched code, one parametrised case each.

Live flight (``N = 1``) runs five objects' copies of their batched code on Python values:
``BatchTracker._update_one`` (with tracking/axis.py), ``ObservationLayout._encode_one``,
``HistoryRing._push_one``, ``IntentStage._call_one`` and the ensemble's ``_OneWorldPredictions``.
Every case feeds the same seeded, realistic inputs to ``n > 1`` worlds on the batched code
(``batch``), to each world alone (``n = 1``) on the batched code (``one_world.batched_only()``)
and to each world alone on its one-world copy (the live path), parametrised by ``path``:

- ``batched``: one world on the batched code against its row of ``batch`` (what the batched code
  alone, ``ICSRL_BATCHED_ONLY=1``, relies on in flight);
- ``scalar``: one world on its copy against one world on the batched code (the copy's equality).

Exact where the two compute the same correctly rounded operations in the same order; a stated
tolerance where the order differs (the batched Kalman filter's 4x4 products go through BLAS,
which may use fused multiply-adds and its own summation order, its kernel chosen by CPU; the
LSTM's float32 kernels differ by batch size). Every exact assertion below holds on any x86-64
CPU for the reason given beside it; the cases are ``cpu_sensitive`` (scripts/test.sh runs them
again with NumPy's SIMD dispatch narrowed) and ``one_world`` (again with ``ICSRL_BATCHED_ONLY=1``).

The dueling forwards (torch ``DuelingQNetwork.forward``, NumPy ``DuelingForward`` and
``StackedDuelingForward``) have no one-world copy: every batch size, one included, runs the same
row-by-row code (tests/test_agents_inference.py compares them, batch 1 against its row of a batch).

Under ``ICSRL_BATCHED_ONLY=1`` there is no one-world copy to run: the ``scalar`` comparison is
skipped (the test says so) and ``batched`` is still compared with ``batch``.
"""

from __future__ import annotations

import dataclasses
from contextlib import AbstractContextManager

import numpy as np
import pytest
from test_intent_stage import small_predictor  # tests/test_intent_stage.py
from test_tracking_batched import scans  # tests/test_tracking_batched.py: the same draws (its valid mask unused here)

from icsrl_mav import one_world
from icsrl_mav.errors import InputError
from icsrl_mav.intent.history import HistoryRing
from icsrl_mav.intent.stage import IntentStage
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import get_scenario
from icsrl_mav.tracking import BatchTracker, TrackerConfig
from icsrl_mav.world import World

pytestmark = [pytest.mark.cpu_sensitive, pytest.mark.one_world]

SCALAR = not one_world.BATCHED_ONLY
"""Whether the one-world copies exist in this run (not under ICSRL_BATCHED_ONLY)."""
PATHS = ["batched", "scalar"]


def _path(path: str) -> AbstractContextManager[None]:
    """The block in which ``n = 1`` objects are built (and encode runs) on ``path``."""
    if path == "scalar" and not SCALAR:
        pytest.skip(f"{one_world.ENV_SWITCH} is set: no one-world copy to compare with the batched code")
    return one_world.batched_only(path == "batched")


def _batched() -> AbstractContextManager[None]:
    """The block in which ``n = 1`` objects are built (and encode runs) on the batched code."""
    return one_world.batched_only(True)


def _assert_equal(path: str, got: np.ndarray, want: np.ndarray, msg: str, **tolerance: float) -> None:
    """``got`` (one world on ``path``) against ``want``: exact without a tolerance, else ``assert_allclose``."""
    if tolerance:
        np.testing.assert_allclose(got, want, err_msg=f"{path}: {msg}", **tolerance)
    else:
        np.testing.assert_array_equal(got, want, err_msg=f"{path}: {msg}")


# --------------------------------------------------------------------------------------------
# BatchTracker._update_one and tracking/axis.py
# --------------------------------------------------------------------------------------------
KALMAN = {"rtol": 1e-12, "atol": 1e-9}
"""The filter on Python floats (axis.py) and on arrays (BLAS 4x4 products, FMA or not by CPU):
the same equations in another order, so equal to rounding, not bit for bit."""


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("velocity", [True, False], ids=["position-velocity", "position"])
def test_tracker(path: str, velocity: bool) -> None:
    """The same tracks, births, coasts, deletions, restarts and rejections (exact: comparisons of
    the same floats), states and covariances to :data:`KALMAN` on the scalar path and across batch
    sizes (BLAS may pick its kernel by the stack's size and alignment)."""
    config = TrackerConfig(coast_timeout_s=3.0, use_velocity=velocity, max_abs_position_m=1e6, max_speed_m_s=100.0)
    rng = np.random.default_rng(11)
    n, k, steps = 4, 5, 60
    t, pos, vel, _ = scans(steps, seed=5)  # (steps, 2, 3, ...): widen to (n, k)
    pos = np.concatenate([pos, pos[:, :, :2] + 50.0], axis=2)[:, [0, 1, 0, 1]]
    vel = np.concatenate([vel, vel[:, :, :2]], axis=2)[:, [0, 1, 0, 1]]
    valid = rng.random((steps, n, k)) < 0.65
    valid[10:16, :, 0] = False  # unseen past the timeout: deleted, then born again
    pos[20, 1, 2] = np.nan  # bad measurements: refused, the track coasts
    pos[21, 2, 3, 0] = 2e6
    vel[22, 3, 1] = [150.0, 0.0]
    times = t[:, [0, 1, 0, 1]] + np.arange(n) * 0.25
    batch = BatchTracker(n, k, config)
    with _path(path):
        ones = [BatchTracker(1, k, config) for _ in range(n)]
    with _batched():
        refs = [BatchTracker(1, k, config) for _ in range(n)] if path == "scalar" else []
    assert all(one._one_world == (path == "scalar") for one in ones) and not any(r._one_world for r in refs)
    seen = {"born": 0, "deleted": 0, "rejected": 0, "restart": 0}
    for s in range(steps):
        restart = rng.random((n, k)) < 0.03
        out = batch.update(times[s], pos[s], vel[s] if velocity else None, valid[s], restart=restart)

        for i, one in enumerate(ones):
            world = (
                times[s, i : i + 1],
                pos[s, i : i + 1],
                vel[s, i : i + 1] if velocity else None,
                valid[s, i : i + 1],
            )
            got = one.update(*world, restart=restart[i : i + 1])
            want = refs[i].update(*world, restart=restart[i : i + 1]) if refs else out  # one world, or the batch
            j = 0 if refs else i
            for name in ("live", "coasting", "born", "deleted", "rejected", "t_s"):
                _assert_equal(path, getattr(got, name)[0], getattr(want, name)[j], f"{name} scan {s} world {i}")
            _assert_equal(path, got.state[0], want.state[j], f"state scan {s} world {i}", **KALMAN)
            _assert_equal(path, got.covariance[0], want.covariance[j], f"covariance scan {s} world {i}", **KALMAN)
        for name in ("born", "deleted", "rejected"):
            seen[name] += int(getattr(out, name).sum())
        seen["restart"] += int((restart & batch.live).sum())
    assert all(v > 0 for v in seen.values()), seen
    with pytest.raises(InputError, match="reset those worlds"):
        ones[0].update(times[-1, :1], pos[-1, :1], vel[-1, :1], valid[-1, :1])


# --------------------------------------------------------------------------------------------
# ObservationLayout._encode_one
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("intent_leads", [(), (5, 10)], ids=["plain", "intent"])
def test_encode(path: str, intent_leads: tuple[int, ...]) -> None:
    """Bit for bit over real episodes (hostiles entering and leaving range, ties in range included):
    ``+ - * /`` and sqrt are correctly rounded in Python as in NumPy, cos and sin are NumPy's own in
    both, and a float32 product is the exact float64 product of two float32 values rounded once."""
    config = get_scenario("contested")
    layout = ObservationLayout.for_scenario(config, intent_leads=intent_leads)
    world = World(config, 6, seed=4, measure_all=True)
    rng = np.random.default_rng(0)
    lead_s = np.arange(1, 11) * config.dt_s
    rows_with_hostiles = 0
    for step in range(150):
        x = world.decision_input()
        pos = x.hostile_pos_m.copy()
        if step % 7 == 0:  # two hostiles at exactly the same range: the tie goes to the lower slot
            pos[:, 1] = 2 * x.pos_m - pos[:, 0]  # slot 1 mirrors slot 0 through the friendly
        valid = rng.random(x.hostile_valid.shape) < 0.6  # some slots measured, some not
        valid[:, :2] |= step % 7 == 0
        pos[~valid] = 0.0
        vel = np.where(valid[..., None], x.hostile_vel_m_s, 0.0)
        x = dataclasses.replace(x, hostile_pos_m=pos, hostile_vel_m_s=vel, hostile_valid=valid)
        if intent_leads:
            noise = rng.normal(0.0, 30.0, (*x.hostile_pos_m.shape[:2], lead_s.size, 2))
            predicted = x.hostile_pos_m[:, :, None, :] + lead_s[None, None, :, None] * noise
            x = dataclasses.replace(x, predicted_m=predicted, lead_s=lead_s)
        batch = layout.encode(x)
        for i in range(x.n):
            with _path(path):
                one = layout.encode(x.take(np.array([i])))
            if path == "scalar":
                with _batched():
                    want = layout.encode(x.take(np.array([i])))[0]
            else:
                want = batch[i]
            assert one.dtype == np.float32 and one.shape == (1, layout.size)
            _assert_equal(path, one[0], want, f"step {step}, row {i}")
        rows_with_hostiles += int((x.hostile_valid.sum(axis=1) > 1).sum())
        world.step(rng.uniform(-1.0, 1.0, (x.n, 2)) * [config.a_max_m_s2, config.w_max_rad_s])
    assert rows_with_hostiles > 500, "too few rows saw a hostile: the slot part was hardly compared"


# --------------------------------------------------------------------------------------------
# HistoryRing._push_one
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", PATHS)
def test_history_ring(path: str) -> None:
    """The same windows, counts and readiness through births, deaths, repeated, late (off-grid) and
    missing steps, bit for bit: both paths copy the states and move them with the same ``_shift``
    (one multiply-add per element, no reduction); steps and counts are integers."""
    rng = np.random.default_rng(2)
    n, k, big_l = 3, 4, 5
    batched = HistoryRing(n, k, big_l, 1.0)
    with _path(path):
        ones = [HistoryRing(1, k, big_l, 1.0) for _ in range(n)]
    with _batched():
        refs = [HistoryRing(1, k, big_l, 1.0) for _ in range(n)] if path == "scalar" else []
    t = np.zeros(n)
    for _ in range(80):
        t = t + rng.choice([0.0, 1.0, 1.0, 1.0, 2.0, 4.0], n) + rng.choice([0.0, 0.0, 0.3, -0.2], n)
        t = np.maximum(t, batched.step * 1.0 + 0.6)  # never back a step
        state = rng.normal(0.0, 100.0, (n, k, 4))
        live = rng.random((n, k)) < 0.8
        born = live & (rng.random((n, k)) < 0.1)
        own = rng.normal(0.0, 100.0, (n, 4))
        batched.push(t, state, live, born, own)
        for i, one in enumerate(ones):
            for ring in (one, *refs[i : i + 1]):
                ring.push(t[i : i + 1], state[i : i + 1], live[i : i + 1], born[i : i + 1], own[i : i + 1])
            want, j = (refs[i], 0) if refs else (batched, i)  # one world on the batched code, or row i
            for name in ("track", "own", "head", "step", "count", "ready"):
                _assert_equal(path, getattr(one, name)[0], getattr(want, name)[j], name)
    assert batched.ready.any() and (batched.count < big_l).any()


# --------------------------------------------------------------------------------------------
# IntentStage._call_one
# --------------------------------------------------------------------------------------------
LSTM = {"rtol": 0.0, "atol": 1e-4}
"""The float32 LSTM: kernels for other batch sizes round differently (a few micrometres), and on
the scalar path its inputs come from the tracker on Python floats (:data:`KALMAN`)."""


def _measured_inputs(world: World, steps: int) -> list:
    """``steps`` decision inputs with every measured hostile (``measure_all``), the friendly turning."""
    out = []
    for _ in range(steps):
        pos, vel = world.meas_pos, world.meas_vel
        valid = np.isfinite(pos).all(axis=-1)
        out.append(
            dataclasses.replace(
                world.decision_input(),
                hostile_valid=valid,
                hostile_pos_m=np.where(valid[..., None], pos, 0.0),
                hostile_vel_m_s=np.where(valid[..., None], vel, 0.0),
            )
        )
        world.step(np.tile([[0.0, 0.02]], (world.n, 1)))
    return out


@pytest.mark.parametrize("path", PATHS)
def test_intent_stage(path: str) -> None:
    """Slots, ids and liveness exact (integers and flags); tracked states to :data:`KALMAN`;
    predictions to :data:`LSTM`, and the young tracks' constant-velocity forecasts to :data:`KALMAN`."""
    config = get_scenario("static")
    predictor = small_predictor()
    inputs = _measured_inputs(World(config, 3, seed=9, measure_all=True), 8)
    stage = IntentStage.for_scenario(config, predictor, 3)
    with _path(path):
        singles = [IntentStage.for_scenario(config, predictor, 1) for _ in range(3)]
    with _batched():
        refs = [IntentStage.for_scenario(config, predictor, 1) for _ in range(3)] if path == "scalar" else []
    assert all(s._one_world == (path == "scalar") for s in singles) and not any(r._one_world for r in refs)
    for x in inputs:
        out = stage(x)
        for i, single in enumerate(singles):
            one = single(x.take(np.array([i])))
            y, j = (refs[i](x.take(np.array([i]))), 0) if refs else (out, i)  # one world batched, or row i
            _assert_equal(path, one.predicted_m[0], y.predicted_m[j], "predicted_m", **LSTM)
            _assert_equal(path, one.hostile_valid[0], y.hostile_valid[j], "hostile_valid")
            _assert_equal(path, one.hostile_id[0], y.hostile_id[j], "hostile_id")
            _assert_equal(path, one.hostile_pos_m[0], y.hostile_pos_m[j], "hostile_pos_m", **KALMAN)
            _assert_equal(path, one.hostile_vel_m_s[0], y.hostile_vel_m_s[j], "hostile_vel_m_s", **KALMAN)
            young = y.hostile_valid[j] & ~single.ready[0]
            _assert_equal(path, one.predicted_m[0, young], y.predicted_m[j, young], "young forecast", **KALMAN)
    assert stage.ready.all(), "the LSTM never ran on full windows"


# --------------------------------------------------------------------------------------------
# _OneWorldPredictions (agents/ensemble.py)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", PATHS)
def test_past_prediction_scoring(path: str) -> None:
    """The same distances bit for bit, through a reset and a decision off the one-step time grid:
    each is ``sqrt(dn * dn + de * de)`` of the same floats on both paths (``np.add.reduce`` over two
    elements is that one addition); which predictions count is integer and flag logic."""
    from icsrl_mav.methods import make_method

    config = get_scenario("contested")
    n = 3
    batch = make_method("ics", config, seed=0)  # the reference of path "batched"
    singles = [make_method("ics", config, seed=0) for _ in range(n)]
    refs = [make_method("ics", config, seed=0) for _ in range(n)]  # the reference of path "scalar"
    world = World(config, n, seed=6)
    rng = np.random.default_rng(1)
    start = rng.uniform(0, 8000, (n, config.n_hostiles, 2))
    vel = rng.normal(0, 15, (n, config.n_hostiles, 2))
    lead_s = np.arange(1, 11) * config.dt_s
    compared = 0
    for step in range(40):
        x = world.decision_input()
        if step == 17:  # world 2's clock jumps half a step: no past prediction of it matches now
            x = dataclasses.replace(x, t_s=x.t_s + np.array([0.0, 0.0, 0.5]))
        if step == 25:  # world 1 starts a new episode: nothing from before counts
            batch._age[1] = singles[1]._age[0] = refs[1]._age[0] = 0  # what reset(mask) does to a row's age
        measured = rng.random(x.hostile_valid.shape) < 0.7  # hostiles flying straight, some measured
        truth = start + x.t_s[:, None, None] * vel
        x = dataclasses.replace(
            x,
            hostile_valid=measured,
            hostile_pos_m=np.where(measured[..., None], truth + rng.normal(0, 5, truth.shape), 0.0),
            hostile_vel_m_s=np.where(measured[..., None], vel, 0.0),
        )
        live = measured | (rng.random(measured.shape) < 0.2)
        predicted = x.hostile_pos_m[:, :, None] + lead_s[:, None] * (
            x.hostile_vel_m_s[:, :, None] + rng.normal(0, 1, (n, x.k, 10, 2))
        )
        aug = dataclasses.replace(x, hostile_valid=live, predicted_m=predicted, lead_s=lead_s)
        before = [len(p._errors) for p in (batch, *singles, *refs)]
        batch._score_past_predictions(x, aug)
        for group, block in ((singles, _path(path)), (refs, _batched())):
            with block:  # the first call builds the row's record of past predictions on this path
                for i, one in enumerate(group):
                    one._score_past_predictions(x.take(np.array([i])), aug.take(np.array([i])))

        def new(policies: list, counts: list[int]) -> list[np.ndarray]:
            return [e for one, b in zip(policies, counts, strict=True) for e in one._errors[b:]]

        got = new(singles, before[1 : n + 1])
        if path == "scalar":  # world by world, in the order scored
            want = new(refs, before[n + 1 :])
            _assert_equal(path, np.concatenate(got or [[]]), np.concatenate(want or [[]]), f"step {step}")
        else:  # the batch scores all worlds at once: compare the sorted distances
            want = batch._errors[before[0] :]
            _assert_equal(path, np.sort(np.concatenate(got or [[]])), np.sort(np.concatenate(want or [[]])), f"{step}")
        compared += sum(e.size for e in want)
        world.step(np.zeros((n, 2)))
    assert compared > 100
    assert all(
        type(one._past).__name__ == ("_OneWorldPredictions" if path == "scalar" else "_PastPredictions")
        for one in singles
    )
    assert not any(type(r._past).__name__ == "_OneWorldPredictions" for r in refs)
    metrics = [one.intent_metrics() for one in singles]
    assert sum(m["predictions"] for m in metrics) == batch.intent_metrics()["predictions"]
    _assert_equal(
        path,
        np.sort(np.concatenate([e for one in singles for e in one._final_errors])),
        np.sort(np.concatenate(batch._final_errors)),
        "final errors",
    )
    for one, ref in zip(singles, refs, strict=True):
        assert one.intent_metrics() == ref.intent_metrics()


def test_scalar_path_is_one_world_without_the_switch() -> None:
    """``scalar_path`` is true for one world only, and never under the switch (or ``batched_only``)."""
    assert one_world.scalar_path(1) == SCALAR and not one_world.scalar_path(2)
    with one_world.batched_only():
        assert not one_world.scalar_path(1)
    with one_world.batched_only(False):
        assert one_world.scalar_path(1) and not one_world.scalar_path(3)
    assert one_world.scalar_path(1) == SCALAR
