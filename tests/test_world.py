"""World: kinematics (Eq. 5-6), reward terms on hand-derived cases, exposure events, episode ends."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.scenario import ScenarioConfig, get_scenario
from icsrl_mav.world import (
    OUT_OF_AREA,
    RUNNING,
    SHOT_DOWN,
    SUCCESS,
    TIMEOUT,
    RewardWeights,
    World,
)

FAR = np.array([9_500.0, 9_500.0])  # a corner far from every test position


def quiet_world(config: ScenarioConfig | None = None, n: int = 1) -> World:
    """A world with the friendly at (5 km, 1 km) heading north at cruise, target 6 km north,
    and every hostile parked in the far corner, noise off."""
    config = (config or get_scenario("static")).replace(pos_noise_m=0.0, vel_noise_m_s=0.0)
    world = World(config, n, seed=0)
    world.pos[:] = [1_000.0, 5_000.0]
    world.heading[:] = 0.0
    world.speed[:] = config.cruise_speed_m_s
    world.target[:] = [7_000.0, 5_000.0]
    world.prev_dist[:] = 6_000.0
    world.set_hostiles(np.broadcast_to(FAR, (n, config.n_hostiles, 2)), np.zeros((n, config.n_hostiles)))
    return world


def test_straight_flight_follows_eq5_and_earns_lambda_times_progress() -> None:
    world = quiet_world()
    terms = world.step(np.zeros((1, 2)))
    np.testing.assert_allclose(world.pos[0], [1_025.0, 5_000.0])
    assert terms.progress_m[0] == pytest.approx(25.0)
    assert RewardWeights().total(terms)[0] == pytest.approx(0.01 * 25.0)
    assert terms.threat[0] == terms.goal[0] == terms.out[0] == terms.fail[0] == 0.0


def test_turn_is_semi_implicit_euler_with_the_new_heading() -> None:
    world = quiet_world()
    world.step(np.array([[1.0, 0.1]]))
    v = 25.0 + 1.0
    np.testing.assert_allclose(world.heading[0], 0.1)
    np.testing.assert_allclose(world.pos[0], [1_000.0 + v * math.cos(0.1), 5_000.0 + v * math.sin(0.1)])


def test_commands_beyond_the_limits_are_clipped() -> None:
    c = get_scenario("static")
    world = quiet_world()
    world.step(np.array([[100.0, 10.0]]))
    assert world.speed[0] == pytest.approx(c.cruise_speed_m_s + c.a_max_m_s2)
    assert world.heading[0] == pytest.approx(c.w_max_rad_s)
    for _ in range(30):
        world.step(np.array([[100.0, 0.0]]))
    assert world.speed[0] == pytest.approx(c.v_max_m_s)
    heading_before = world.heading[0]
    world.step(np.array([[0.0, 10.0]]))  # at v_max the lateral-acceleration limit binds
    assert world.heading[0] - heading_before == pytest.approx(c.lat_acc_max_m_s2 / c.v_max_m_s)
    for _ in range(30):
        world.step(np.array([[-100.0, 0.0]]))
    assert world.speed[0] == pytest.approx(c.v_min_m_s)


def test_bad_runtime_input_is_rejected_with_the_world_index_and_changes_nothing() -> None:
    world = quiet_world(n=3)
    before = world.pos.copy(), world.h_pos, world.t_s.copy()
    with pytest.raises(InputError, match=r"world\(s\) \[1\]"):
        world.step(np.array([[0.0, 0.0], [np.nan, 0.0], [0.0, 0.0]]))
    with pytest.raises(InputError, match="shape"):
        world.step(np.zeros((2, 2)))
    with pytest.raises(InputError, match="non-finite friendly state"):
        world.step_external(np.full((3, 2), np.inf), np.zeros(3), np.zeros(3), 1.0)
    with pytest.raises(InputError, match="dt_s must be positive"):
        world.step_external(world.pos, world.speed, world.heading, 0.0)
    for was, now in zip(before, (world.pos, world.h_pos, world.t_s), strict=True):
        np.testing.assert_array_equal(was, now)


def test_threat_term_inside_detection_radius_only() -> None:
    world = quiet_world()
    hostiles = np.broadcast_to(FAR, (1, 5, 2)).copy()
    hostiles[0, 0] = [1_025.0 + 1_000.0, 5_000.0]  # 1 km ahead after the friendly's step
    world.set_hostiles(hostiles, np.full((1, 5), math.pi))
    assert world.step(np.zeros((1, 2))).threat[0] == 1.0

    world = quiet_world()
    hostiles[0, 0] = [1_025.0, 5_000.0 + 1_600.0 + 20.0]  # 1.6 km abeam, heading away (east)
    world.set_hostiles(hostiles, np.full((1, 5), math.pi / 2))
    assert world.step(np.zeros((1, 2))).threat[0] == 0.0


def test_entering_the_target_radius_pays_c_dest_and_ends_in_success() -> None:
    world = quiet_world()
    world.pos[:] = [7_000.0 - 1_010.0, 5_000.0]
    world.prev_dist[:] = 1_010.0
    terms = world.step(np.zeros((1, 2)))
    assert terms.goal[0] == 1.0
    assert world.outcome[0] == SUCCESS
    assert RewardWeights().total(terms)[0] == pytest.approx(0.01 * 25.0 + 100.0)


def test_leaving_the_area_costs_c_out_and_ends_the_episode() -> None:
    world = quiet_world()
    world.pos[:] = [10.0, 5_000.0]
    world.heading[:] = math.pi  # south
    world.prev_dist[:] = 6_990.0
    terms = world.step(np.zeros((1, 2)))
    assert terms.out[0] == 1.0
    assert world.outcome[0] == OUT_OF_AREA
    assert RewardWeights().total(terms)[0] == pytest.approx(-0.01 * 25.0 - 100.0)


def test_time_under_attack_beyond_t_safe_fails_and_costs_c_fail() -> None:
    c = get_scenario("static")
    world = quiet_world()
    hostiles = np.broadcast_to(FAR, (1, 5, 2)).copy()
    hostiles[0, 0] = [1_400.0, 5_000.0]  # 400 m ahead: inside the attack radius
    world.set_hostiles(hostiles, np.full((1, 5), math.pi))
    world.attack_time_s[:] = c.t_safe_s - 0.5
    terms = world.step(np.zeros((1, 2)))
    assert terms.fail[0] == 1.0 and terms.threat[0] == 1.0
    assert world.outcome[0] == SHOT_DOWN
    assert RewardWeights().total(terms)[0] == pytest.approx(0.01 * 25.0 - 1.0 - 100.0)


def test_time_limit_truncates() -> None:
    world = quiet_world(get_scenario("static").replace(time_limit_s=5.0))
    for _ in range(4):
        world.step(np.zeros((1, 2)))
        assert world.outcome[0] == RUNNING
    world.step(np.zeros((1, 2)))
    assert world.outcome[0] == TIMEOUT


def test_exposure_events_count_entries_not_steps() -> None:
    world = quiet_world()
    cluster = np.array([5_000.0, 5_000.0])
    world.set_hostiles(np.broadcast_to(cluster, (1, 5, 2)), np.zeros((1, 5)))
    pattern = [False, True, True, False, True, False, False, True]
    for inside in pattern:
        centre = world.h_pos[0].mean(axis=0)
        offset = 500.0 if inside else 3_000.0
        world.step_external((centre + np.array([0.0, offset]))[None, :], np.array([25.0]), np.array([0.0]), 1.0)
        assert bool(world.prev_exposed[0]) == inside
    assert world.exposure_events[0] == 3
    assert world.exposure_time_s[0] == pytest.approx(4.0)


def test_hostiles_beyond_sensor_range_are_masked_and_slots_are_nearest_first() -> None:
    world = quiet_world()
    hostiles = np.broadcast_to(FAR, (1, 5, 2)).copy()
    hostiles[0, 3] = [1_000.0 + 1_800.0, 5_000.0]  # 1.8 km: visible
    hostiles[0, 1] = [1_000.0, 5_000.0 - 1_200.0]  # 1.2 km: visible, nearer
    hostiles[0, 4] = [1_000.0 + 2_100.0, 5_000.0]  # 2.1 km: beyond the sensor
    world.set_hostiles(hostiles, np.zeros((1, 5)))
    block = world.layout.hostile_block(world.observe())[0]
    assert block[:, 0].tolist() == [1.0, 1.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(block[0, 1:3], [0.0, -1_200.0 / 2_000.0], atol=1e-6)
    np.testing.assert_allclose(block[1, 1:3], [1_800.0 / 2_000.0, 0.0], atol=1e-6)
    assert (block[2:] == 0).all()
    assert np.isnan(world.meas_pos[0, 4]).all() and not np.isnan(world.meas_pos[0, 1]).any()


def test_measurement_noise_has_the_configured_spread() -> None:
    config = get_scenario("static").replace(pos_noise_m=10.0, vel_noise_m_s=0.5)
    world = World(config, 2_000, seed=1, measure_all=True)
    err = world.meas_pos - world.h_pos
    verr = world.meas_vel - world.hostile_velocity()
    assert np.std(err) == pytest.approx(10.0, rel=0.05)
    assert np.std(verr) == pytest.approx(0.5, rel=0.05)


def test_same_seed_same_trajectories_different_seed_differs() -> None:
    config = get_scenario("dynamic")
    cmds = np.random.default_rng(7).uniform(-1, 1, (60, 16, 2)) * [2.0, 0.2]

    def run(seed: int) -> np.ndarray:
        world = World(config, 16, seed=seed)
        out = []
        for c in cmds:
            world.step(c)
            out.append(np.concatenate([world.pos.ravel(), world.h_pos.ravel(), world.target.ravel()]))
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.allclose(run(3), run(4))


def test_hostile_that_detects_the_friendly_closes_in() -> None:
    world = quiet_world()
    hostiles = np.broadcast_to(FAR, (1, 5, 2)).copy()
    hostiles[0, 0] = [1_000.0, 5_000.0 + 1_400.0]  # abeam, heading away east
    world.set_hostiles(hostiles, np.full((1, 5), math.pi / 2))
    gaps = []
    for _ in range(80):  # turn-around (~13 s at 0.25 rad/s), then closing at 15 m/s
        world.step_external(world.pos.copy(), np.array([0.0]), np.array([0.0]), 1.0)  # friendly hovers
        gaps.append(np.linalg.norm(world.h_pos[0, 0] - world.pos[0]))
    assert gaps[-1] < 800.0 < gaps[0], f"hostile did not intercept: gaps {gaps[0]:.0f} -> {gaps[-1]:.0f} m"


def test_dynamic_target_relocates_without_rewarding_the_jump() -> None:
    config = get_scenario("dynamic").replace(relocate_mean_interval_s=5.0)
    world = World(config, 64, seed=2)
    start = world.target.copy()
    for _ in range(20):
        terms = world.step(np.zeros((64, 2)))
        assert np.all(np.abs(terms.progress_m) <= config.v_max_m_s * config.dt_s + 1e-6)
    moved = np.linalg.norm(world.target - start, axis=1) > 1.0
    assert moved.mean() > 0.9
    assert np.all(np.linalg.norm(world.target - world.centre, axis=1) <= config.relocate_radius_m + 1e-6)


def test_bad_config_names_the_field() -> None:
    with pytest.raises(ConfigError, match="v_min"):
        ScenarioConfig(v_min_m_s=40.0)
    with pytest.raises(ConfigError, match="no field"):
        get_scenario("static").replace(warp_speed=9)
    with pytest.raises(ConfigError, match="unknown scenario"):
        get_scenario("windy")


def test_importing_the_world_imports_neither_gymnasium_nor_torch() -> None:
    code = "import sys, icsrl_mav.world; print(sorted({m.split('.')[0] for m in sys.modules} & {'gymnasium', 'torch'}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", f"import icsrl_mav.world pulled in {out.strip()}"


def test_the_package_re_exports_every_name_callers_use() -> None:
    import icsrl_mav.world as world

    used = {"World", "RewardTerms", "RewardWeights", "EpisodeStats", "OUTCOMES", "RUNNING", "SUCCESS", "SHOT_DOWN"}
    used |= {"OUT_OF_AREA", "TIMEOUT", "PATROL", "INTERCEPT", "SEARCH", "TWO_PI", "wrap_angle", "clip_command"}
    used |= {"step_friendly", "lead_pursuit_aim", "ObservationLayout", "DecisionInput"}
    assert used <= set(world.__all__)
    assert all(hasattr(world, name) for name in world.__all__)
