"""DecisionInput.validate and the intent columns of ObservationLayout.encode: the errors name what was wrong."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from icsrl_mav.errors import InputError
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import World


def test_validate_names_the_non_finite_field_and_its_rows() -> None:
    x = World(get_scenario("static"), 4, seed=0).decision_input()
    assert x.validate() is x
    for name in ("t_s", "pos_m", "speed_m_s", "hostile_vel_m_s", "attack_time_s"):
        value = getattr(x, name).astype(float)
        value.reshape(4, -1)[[1, 3], 0] = [np.nan, np.inf]
        with pytest.raises(InputError, match=rf"pipeline\.{name}: non-finite value in row\(s\) \[1, 3\]"):
            dataclasses.replace(x, **{name: value}).validate("pipeline")
    with pytest.raises(InputError, match=r"x\.target_m: expected shape \(4, 2\), got \(4, 3\)"):
        dataclasses.replace(x, target_m=np.zeros((4, 3))).validate("x")
    # hostile ids and flags are not floats: never checked for finiteness
    assert dataclasses.replace(x, hostile_id=x.hostile_id * 0 - 1).validate() is not None


def test_encode_finds_each_intent_lead_or_names_the_missing_one() -> None:
    config = get_scenario("static")
    layout = ObservationLayout.for_scenario(config, intent_leads=(1, 3))
    x = World(config, 2, seed=1, measure_all=True).decision_input()
    valid = np.ones_like(x.hostile_valid)
    lead_s = np.arange(1, 6) * config.dt_s
    predicted = x.hostile_pos_m[:, :, None, :] + lead_s[None, None, :, None] * np.array([1.0, -2.0])
    aug = dataclasses.replace(x, hostile_valid=valid, predicted_m=predicted, lead_s=lead_s)
    obs = layout.encode(aug)
    block = layout.hostile_block(obs)
    first = np.argmin(np.linalg.norm(x.hostile_pos_m[0] - x.pos_m[0], axis=1))  # slot 0 holds the nearest
    want = (predicted[0, first, [0, 2]] - x.pos_m[0]) / layout.sensor_range_m
    np.testing.assert_allclose(block[0, 0, 6:10], want.reshape(-1).astype(np.float32), rtol=1e-6)
    with pytest.raises(InputError, match=r"no prediction at lead 3"):
        layout.encode(dataclasses.replace(aug, predicted_m=predicted[:, :, :2], lead_s=lead_s[:2]))
    for rows in (aug, aug.take(np.array([0]))):  # the batched and the one-row encode name the same faults
        with pytest.raises(InputError, match=r"needs intent predictions"):
            layout.encode(dataclasses.replace(rows, predicted_m=None, lead_s=None))
        with pytest.raises(InputError, match=r"no prediction at lead 3"):
            layout.encode(dataclasses.replace(rows, predicted_m=rows.predicted_m[:, :, :2], lead_s=lead_s[:2]))


@pytest.mark.parametrize("intent_leads", [(), (5, 10)])
def test_encode_of_one_row_equals_its_row_of_the_batch_bit_for_bit(intent_leads: tuple[int, ...]) -> None:
    """Live flight encodes one row on Python floats (``_encode_one``), evaluation many rows in NumPy:
    the same bits, over real episodes (hostiles entering and leaving range, ties in range included)."""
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
            one = layout.encode(x.take(np.array([i])))
            assert one.dtype == np.float32 and one.shape == (1, layout.size)
            np.testing.assert_array_equal(one[0], batch[i], err_msg=f"step {step}, row {i}")
        rows_with_hostiles += int((x.hostile_valid.sum(axis=1) > 1).sum())
        world.step(rng.uniform(-1.0, 1.0, (x.n, 2)) * [config.a_max_m_s2, config.w_max_rad_s])
    assert rows_with_hostiles > 500, "too few rows saw a hostile: the slot part was hardly compared"
