"""PSO: the generic swarm optimiser on known costs, and the receding-horizon planner."""

from __future__ import annotations

import numpy as np
import pytest

from icsrl_mav.baselines.lookahead import decode_observation
from icsrl_mav.baselines.pso import PSOParams, PSOPolicy, SwarmParams, minimize_swarm, plan_cost
from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import ScenarioConfig, get_scenario
from icsrl_mav.world import World

CONFIG = get_scenario("static")


def _quadratic(centres: np.ndarray, scales: np.ndarray):
    """Convex cost per problem b: sum_d scales[b, d] (x_d - centres[b, d])^2."""

    def cost(x: np.ndarray) -> np.ndarray:
        return (scales[:, None, :] * (x - centres[:, None, :]) ** 2).sum(axis=-1)

    return cost


def test_swarm_finds_the_minimum_of_separate_convex_problems() -> None:
    rng = np.random.default_rng(1)
    batch, dims = 6, 4
    centres = rng.uniform(-0.8, 0.8, (batch, dims))
    scales = rng.uniform(0.5, 5.0, (batch, dims))
    params = SwarmParams(particles=30, iterations=80)
    best, best_cost = minimize_swarm(
        _quadratic(centres, scales), -np.ones(dims), np.ones(dims), batch, np.random.default_rng(0), params
    )
    np.testing.assert_allclose(best, centres, atol=1e-3)
    assert best_cost.max() < 1e-5


def test_swarm_respects_the_box_and_finds_a_boundary_optimum() -> None:
    # Unconstrained minimum at (2, -3) lies outside [-1, 1]^2: the constrained one is the corner (1, -1).
    centres = np.array([[2.0, -3.0]])
    best, _ = minimize_swarm(
        _quadratic(centres, np.ones((1, 2))),
        -np.ones(2),
        np.ones(2),
        1,
        np.random.default_rng(3),
        SwarmParams(particles=20, iterations=40),
    )
    np.testing.assert_allclose(best, [[1.0, -1.0]], atol=1e-9)


def test_swarm_keeps_a_seed_that_is_already_optimal() -> None:
    centres = np.array([[0.3, -0.2, 0.1]])
    best, best_cost = minimize_swarm(
        _quadratic(centres, np.ones((1, 3))),
        -np.ones(3),
        np.ones(3),
        1,
        np.random.default_rng(0),
        SwarmParams(particles=8, iterations=0),
        seeds=centres[:, None, :],
    )
    np.testing.assert_array_equal(best, centres)
    assert best_cost[0] == 0.0


def test_swarm_rejects_too_many_seeds() -> None:
    with pytest.raises(ConfigError):
        minimize_swarm(
            lambda x: x.sum(-1), -np.ones(1), np.ones(1), 1, np.random.default_rng(0), SwarmParams(particles=2),
            seeds=np.zeros((1, 2, 1)),
        )  # fmt: skip


def _observation(
    config: ScenarioConfig, hostile_rel_m: tuple[float, float] | None, hostile_vel=(0.0, 0.0)
) -> np.ndarray:
    """Friendly at (5 km, 2 km) heading north at cruise speed; target 3 km due north."""
    layout = ObservationLayout.for_scenario(config)
    obs = np.zeros((1, layout.size), dtype=np.float32)
    obs[0, layout.index("own_north")] = 5_000.0 / config.area_m
    obs[0, layout.index("own_east")] = 2_000.0 / config.area_m
    obs[0, layout.index("speed")] = config.cruise_speed_m_s / config.v_max_m_s
    obs[0, layout.index("cos_heading")] = 1.0
    obs[0, layout.index("target_rel_north")] = 3_000.0 / config.area_m
    obs[0, layout.index("target_range")] = 3_000.0 / config.area_m
    obs[0, layout.index("cos_target_bearing")] = 1.0
    if hostile_rel_m is not None:
        obs[0, layout.index("hostile0.visible")] = 1.0
        obs[0, layout.index("hostile0.rel_north")] = hostile_rel_m[0] / config.sensor_range_m
        obs[0, layout.index("hostile0.rel_east")] = hostile_rel_m[1] / config.sensor_range_m
        obs[0, layout.index("hostile0.vel_north")] = hostile_vel[0] / config.hostile_speed_m_s
        obs[0, layout.index("hostile0.vel_east")] = hostile_vel[1] / config.hostile_speed_m_s
        obs[0, layout.index("hostile0.range")] = np.hypot(*hostile_rel_m) / config.sensor_range_m
    return obs


def test_decode_observation_recovers_physical_units() -> None:
    world = World(CONFIG, 4, seed=5)
    for _ in range(40):
        world.step(np.zeros((4, 2)))
    state = decode_observation(world.observe(), CONFIG)
    np.testing.assert_allclose(state.pos_m, world.pos, atol=0.01)
    np.testing.assert_allclose(state.speed_m_s, world.speed, atol=1e-4)
    np.testing.assert_allclose(np.cos(state.heading_rad - world.heading), 1.0, atol=1e-6)
    np.testing.assert_allclose(state.target_m, world.target, atol=0.02)


def test_free_space_plan_heads_for_the_target_at_full_speed() -> None:
    policy = PSOPolicy(CONFIG, seed=0)
    cmd = policy(_observation(CONFIG, None))
    assert cmd[0, 0] > 0.5 * CONFIG.a_max_m_s2  # speeds up
    assert abs(cmd[0, 1]) < 0.02  # target dead ahead: (almost) no turn


def test_plan_avoids_a_hostile_on_the_direct_line() -> None:
    params = PSOParams()
    obs = _observation(CONFIG, (1_300.0, 0.0), hostile_vel=(-CONFIG.hostile_speed_m_s, 0.0))
    policy = PSOPolicy(CONFIG, seed=0)
    policy(obs)
    assert policy._plans is not None
    state = decode_observation(obs, CONFIG)
    straight = np.tile([1.0, 0.0], params.horizon_blocks)[None, None, :]
    planned_cost = plan_cost(CONFIG, params, state, policy._plans[:, None, :])[0, 0]
    straight_cost = plan_cost(CONFIG, params, state, straight)[0, 0]
    assert planned_cost < 0.5 * straight_cost
    assert abs(policy._plans[0, 1]) > 0.5  # the first block turns hard, one way or the other


def test_policy_is_deterministic_for_a_seed_and_replans_per_block() -> None:
    world_a, world_b = World(CONFIG, 8, seed=11), World(CONFIG, 8, seed=11)
    pol_a, pol_b = PSOPolicy(CONFIG, seed=3), PSOPolicy(CONFIG, seed=3)
    pol_a.reset(None)
    pol_b.reset(None)
    for _ in range(30):
        cmd_a, cmd_b = pol_a(world_a.observe()), pol_b(world_b.observe())
        np.testing.assert_array_equal(cmd_a, cmd_b)
        world_a.step(cmd_a)
        world_b.step(cmd_b)
    assert world_a.steps[0] == 30


def test_reset_mask_forces_a_replan_of_those_rows_only() -> None:
    world = World(CONFIG, 3, seed=2)
    policy = PSOPolicy(CONFIG, seed=0)
    policy(world.observe())
    assert policy._phase is not None
    assert (policy._phase == 1).all()
    policy.reset(np.array([False, True, False]))
    assert policy._phase.tolist() == [1, 0, 1]


def test_unknown_parameter_is_an_error() -> None:
    with pytest.raises(ConfigError, match="particle_count"):
        PSOPolicy(CONFIG, particle_count=3)
    with pytest.raises(ConfigError):
        PSOPolicy(CONFIG, horizon_blocks=0)


@pytest.mark.slow
def test_pso_beats_the_straight_line_clearly() -> None:
    from icsrl_mav.baselines.simple import StraightLinePolicy
    from icsrl_mav.evaluate import run_episodes

    pso = run_episodes(lambda cfg, s: PSOPolicy(cfg, seed=s), CONFIG, 100, 0).summary()
    straight = run_episodes(lambda cfg, s: StraightLinePolicy(cfg, seed=s), CONFIG, 100, 0).summary()
    assert pso["success_rate"] >= straight["success_rate"] + 0.4, (pso["success_rate"], straight["success_rate"])
    assert pso["aec"] < straight["aec"]
