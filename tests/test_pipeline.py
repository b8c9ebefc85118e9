"""The live pipeline builds the same DecisionInput as the world, and decides the same, without sockets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from icsrl_mav.errors import InputError
from icsrl_mav.methods import make_method
from icsrl_mav.pipeline import (
    CommandIntegrator,
    DecisionPipeline,
    HostileMeasurement,
    HostileSlots,
    MissionState,
    OwnState,
    PipelineConfig,
)
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import World
from icsrl_mav.world.kinematics import step_friendly

ICAO_BASE = 0xC1C500


def local_reports(world: World, origin: np.ndarray, t_s: float, scale: float = 1.0):
    x = world.decision_input()
    p = (x.pos_m[0] - origin) * scale
    v = x.vel_m_s[0] * scale
    own = OwnState(t_s, float(p[0]), float(p[1]), float(v[0]), float(v[1]), float(x.heading_rad[0]))
    hostiles = [
        HostileMeasurement(
            ICAO_BASE + k,
            t_s,
            float((x.hostile_pos_m[0, k, 0] - origin[0]) * scale),
            float((x.hostile_pos_m[0, k, 1] - origin[1]) * scale),
            float(x.hostile_vel_m_s[0, k, 0] * scale),
            float(x.hostile_vel_m_s[0, k, 1] * scale),
        )
        for k in np.flatnonzero(x.hostile_valid[0])
    ]
    tgt = (x.target_m[0] - origin) * scale
    mission = MissionState(float(tgt[0]), float(tgt[1]), float(x.t_s[0]), float(x.attack_time_s[0]))
    return x, own, hostiles, mission


@pytest.mark.parametrize("method", ["straight", "pso", "gt"])
def test_pipeline_input_and_decisions_equal_the_worlds_over_an_episode(method: str) -> None:
    config = get_scenario("static")
    world = World(config, n=1, seed=np.random.SeedSequence([3, 0]))
    origin = world.pos[0].copy()
    in_process = make_method(method, config, seed=3)
    in_process.reset(None)
    pipeline = DecisionPipeline(
        PipelineConfig(config, tuple(origin), icao_base=ICAO_BASE), make_method(method, config, seed=3)
    )
    pipeline.start(0.0)
    hostile_steps = 0
    for step in range(120):
        t_s = step * config.dt_s
        x, own, hostiles, mission = local_reports(world, origin, t_s)
        assert pipeline.step_at(t_s) == step
        record = pipeline.decide(t_s, own, hostiles, mission)
        y = record.x
        hostile_steps += bool(hostiles)
        np.testing.assert_array_equal(y.hostile_valid, x.hostile_valid)
        for name in ("t_s", "pos_m", "vel_m_s", "speed_m_s", "heading_rad", "target_m", "attack_time_s"):
            np.testing.assert_allclose(getattr(y, name), getattr(x, name), rtol=0, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(y.hostile_pos_m, x.hostile_pos_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(y.hostile_vel_m_s, x.hostile_vel_m_s, rtol=0, atol=1e-12)
        expected = in_process.decide(x)
        np.testing.assert_allclose(record.decision.command, expected.command, rtol=0, atol=1e-6, err_msg=f"step {step}")
        json.dumps(record.to_json())  # every record is a log line
        world.step(expected.command)
        if world.done[0]:
            break
    assert hostile_steps > 0, "the episode never saw a hostile: the test proves nothing about slots"


def test_a_mission_at_scale_k_sees_the_full_scale_world() -> None:
    config = get_scenario("static")
    world = World(config, n=1, seed=5)
    origin = world.pos[0].copy()
    full = DecisionPipeline(PipelineConfig(config, tuple(origin), icao_base=ICAO_BASE), make_method("straight", config))
    small = DecisionPipeline(
        PipelineConfig(config, tuple(origin), scale=0.4, icao_base=ICAO_BASE), make_method("straight", config)
    )
    _, own, hostiles, mission = local_reports(world, origin, 0.0)
    _, own_k, hostiles_k, mission_k = local_reports(world, origin, 0.0, scale=0.4)
    a = full.decide(0.0, own, hostiles, mission)
    b = small.decide(0.0, own_k, hostiles_k, mission_k)
    np.testing.assert_allclose(b.x.pos_m, a.x.pos_m, atol=1e-9)
    np.testing.assert_allclose(b.x.speed_m_s, a.x.speed_m_s, atol=1e-12)
    np.testing.assert_allclose(b.decision.command, a.decision.command, atol=1e-9)
    assert b.to_json()["scale"] == 0.4


def test_stale_future_and_non_finite_reports_are_not_measurements_of_the_step() -> None:
    config = get_scenario("static")
    pipeline = DecisionPipeline(PipelineConfig(config), make_method("straight", config))
    own = OwnState(10.0, 0.0, 0.0, 25.0, 0.0)
    reports = [
        HostileMeasurement(1, 10.0, 500.0, 0.0, -15.0, 0.0),  # fresh
        HostileMeasurement(2, 8.5, 600.0, 0.0, 0.0, 15.0),  # 1.5 s old > one step
        HostileMeasurement(3, 10.5, 700.0, 0.0, 0.0, 0.0),  # from the future
        HostileMeasurement(4, 10.0, math.nan, 0.0, 0.0, 0.0),
        HostileMeasurement(5, 9.5, 800.0, 100.0, 10.0, -4.0),  # late but inside the step: moved to t
    ]
    record = pipeline.decide(10.0, own, reports, MissionState(5000.0, 0.0, 10.0))
    used = {h["icao"]: h for h in record.hostiles}
    rejected = {r["icao"]: r["reason"] for r in record.rejected}
    assert set(used) == {1, 5} and set(rejected) == {2, 3, 4}, (used, rejected)
    assert rejected[2].startswith("stale") and rejected[3].startswith("from the future") and rejected[4] == "non-finite"
    slot5 = used[5]["slot"]
    np.testing.assert_allclose(record.x.hostile_pos_m[0, slot5], [805.0, 98.0])  # 0.5 s at (10, -4) m/s
    assert int(record.x.hostile_valid.sum()) == 2


def test_an_icao_keeps_its_slot_and_a_silent_one_is_reused_only_when_old() -> None:
    slots = HostileSlots(2)
    assert slots.slot(0xAA, 0.0) == 0 and slots.slot(0xBB, 0.0) == 1
    assert slots.slot(0xAA, 5.0) == 0
    assert slots.slot(0xCC, 10.0) is None  # both taken, neither silent for 30 s
    assert slots.slot(0xCC, 40.0) == 1  # 0xBB silent since t = 0: its slot goes to 0xCC
    fixed = HostileSlots(3, icao_base=100)
    assert fixed.slot(102, 0.0) == 2 and fixed.slot(7, 0.0) == 0 and fixed.slot(100, 0.0) == 1


def test_non_finite_own_state_decides_nothing() -> None:
    config = get_scenario("static")
    pipeline = DecisionPipeline(PipelineConfig(config), make_method("straight", config))
    with pytest.raises(InputError, match="non-finite own state"):
        pipeline.decide(1.0, OwnState(1.0, math.inf, 0.0, 0.0, 0.0), [], MissionState(0.0, 0.0, 1.0))
    with pytest.raises(InputError, match=r"pipeline\.target_m: non-finite"):
        pipeline.decide(1.0, OwnState(1.0, 0.0, 0.0, 20.0, 0.0), [], MissionState(math.nan, 0.0, 1.0))
    with pytest.raises(InputError, match=r"pipeline\.attack_time_s: non-finite"):
        pipeline.decide(2.0, OwnState(2.0, 0.0, 0.0, 20.0, 0.0), [], MissionState(0.0, 0.0, 2.0, math.inf))


def test_a_report_that_overflows_in_the_change_of_frame_is_rejected_as_non_finite() -> None:
    config = get_scenario("static")
    pipeline = DecisionPipeline(PipelineConfig(config, scale=0.5), make_method("straight", config))
    reports = [
        HostileMeasurement(1, 1.0, 1.5e308, 0.0, 0.0, 0.0),  # finite, but twice it (scale 0.5) is not
        HostileMeasurement(2, math.nan, 100.0, 0.0, 0.0, 0.0),  # no time: not a measurement of any step
        HostileMeasurement(3, 1.0, 100.0, 0.0, 0.0, 0.0),
    ]
    record = pipeline.decide(1.0, OwnState(1.0, 0.0, 0.0, 10.0, 0.0), reports, MissionState(0.0, 0.0, 1.0))
    assert {r["icao"]: r["reason"] for r in record.rejected} == {1: "non-finite", 2: "non-finite"}
    assert [h["icao"] for h in record.hostiles] == [3]
    assert np.isfinite(record.x.hostile_pos_m).all() and record.x.validate() is record.x


def test_decisions_fall_on_whole_steps_of_vehicle_time() -> None:
    config = get_scenario("static")
    pipeline = DecisionPipeline(PipelineConfig(config), make_method("straight", config))
    pipeline.start(12.3)
    assert pipeline.step_at(12.3) == 0
    pipeline.last_step = 0
    assert pipeline.step_at(13.2) is None
    assert pipeline.step_at(13.2999995) == 1  # a millisecond clock a hair early still counts
    assert pipeline.decision_time(4) == pytest.approx(16.3)


def test_the_integrator_flies_the_scenarios_kinematics_and_never_below_v_min() -> None:
    config = get_scenario("static")
    integrator = CommandIntegrator(config, scale=0.5)
    integrator.start(5.0, 0.3)  # a hovering vehicle starts at v_min
    assert integrator.speed_m_s == config.v_min_m_s
    integrator.command(0.0, 1.5, 0.1)
    _, speed, heading = step_friendly(config, np.zeros(2), np.array(config.v_min_m_s), np.array(0.3), 1.5, 0.1)
    sp = integrator.setpoint(0.5)
    assert sp.vn_m_s == pytest.approx(0.5 * speed * math.cos(heading), abs=1e-12)
    assert sp.ve_m_s == pytest.approx(0.5 * speed * math.sin(heading), abs=1e-12)
    assert sp.yaw_rate_rad_s == pytest.approx(0.1)
    for step in range(1, 30):
        integrator.command(float(step), -config.a_max_m_s2, 0.0)
    sp = integrator.setpoint(30.0)
    assert math.hypot(sp.vn_m_s, sp.ve_m_s) == pytest.approx(0.5 * config.v_min_m_s)


def test_the_pipeline_imports_no_pymavlink_and_the_edge_no_torch() -> None:
    import subprocess
    import sys

    code = (
        "import sys; import icsrl_mav.pipeline; assert 'pymavlink' not in sys.modules, 'pipeline imports pymavlink'; "
        "import icsrl_mav.runtime, icsrl_mav.link.replay, icsrl_mav.link.autopilot; "
        "bad = [m for m in ('torch', 'icsrl_mav.agents') if m in sys.modules]; assert not bad, bad"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


@pytest.mark.one_world
def test_the_pipeline_has_an_intent_method_build_its_stage_before_the_first_decision() -> None:
    """``prepare(1)`` at construction: the first live decision neither builds the tracker and ring nor
    waits for ONNX Runtime's first runs; a new pipeline (``reset(None)``) starts the same stage afresh."""
    config = get_scenario("static")
    method = make_method("ics", config)
    pipeline = DecisionPipeline(PipelineConfig(config), method)
    stage = method.stage
    assert stage is not None and stage.n == 1
    window = stage.predictor.layout.window_steps
    assert stage.predictor._network.bound >= {(window, b) for b in range(1, config.n_hostiles + 1)}
    own = OwnState(0.0, 0.0, 0.0, 20.0, 0.0)
    pipeline.decide(0.0, own, [HostileMeasurement(7, 0.0, 800.0, 0.0, -10.0, 0.0)], MissionState(6000.0, 0.0, 0.0))
    assert method.stage is stage and stage.tracker.live.sum() == 1
    DecisionPipeline(PipelineConfig(config), method)
    assert method.stage is stage and not stage.tracker.live.any() and np.isnan(stage.tracker.t_s).all()
