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
