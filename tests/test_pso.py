"""PSO: the generic swarm optimiser on known costs, and the receding-horizon planner."""

from __future__ import annotations

import numpy as np
import pytest

from icsrl_mav.baselines.lookahead import planner_view
from icsrl_mav.baselines.pso import PSOParams, PSOPolicy, SwarmParams, minimize_swarm, plan_cost
from icsrl_mav.errors import ConfigError
from icsrl_mav.observation import DecisionInput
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


def _situation(
    config: ScenarioConfig, hostile_rel_m: tuple[float, float] | None, hostile_vel=(0.0, 0.0)
) -> DecisionInput:
    """Friendly at (5 km, 2 km) heading north at cruise speed; target 3 km due north; at most one
    hostile, in slot 2 (slots are stable ids, so a planner must not assume the first is used)."""
    k = config.n_hostiles
    valid = np.zeros((1, k), dtype=bool)
    h_pos, h_vel = np.zeros((1, k, 2)), np.zeros((1, k, 2))
    if hostile_rel_m is not None:
        valid[0, 2] = True
        h_pos[0, 2] = np.array([5_000.0, 2_000.0]) + hostile_rel_m
        h_vel[0, 2] = hostile_vel
    v = config.cruise_speed_m_s
    return DecisionInput(
        t_s=np.zeros(1),
        pos_m=np.array([[5_000.0, 2_000.0]]),
        vel_m_s=np.array([[v, 0.0]]),
        speed_m_s=np.array([v]),
        heading_rad=np.zeros(1),
        target_m=np.array([[8_000.0, 2_000.0]]),
        attack_time_s=np.zeros(1),
        hostile_id=np.arange(k)[None, :],
        hostile_valid=valid,
        hostile_pos_m=h_pos,
        hostile_vel_m_s=h_vel,
    ).validate()


def test_planner_view_packs_valid_hostiles_nearest_first() -> None:
    world = World(CONFIG, 64, seed=5)
    for _ in range(150):
        world.step(np.zeros((64, 2)))
    x = world.decision_input()
    view = planner_view(x)
    assert view.visible.sum() == x.hostile_valid.sum() > 0
    for i in range(64):
        m = int(x.hostile_valid[i].sum())
        assert view.visible[i, :m].all() and not view.visible[i, m:].any()
        d = np.linalg.norm(view.hostile_pos_m[i, :m] - x.pos_m[i], axis=1)
        assert (np.diff(d) >= 0).all()
        want = np.linalg.norm(x.hostile_pos_m[i][x.hostile_valid[i]] - x.pos_m[i], axis=1)
        np.testing.assert_array_equal(d, np.sort(want))


def test_free_space_plan_heads_for_the_target_at_full_speed() -> None:
    policy = PSOPolicy(CONFIG, seed=0)
    cmd = policy.decide(_situation(CONFIG, None)).command
    assert cmd[0, 0] > 0.5 * CONFIG.a_max_m_s2  # speeds up
    assert abs(cmd[0, 1]) < 0.02  # target dead ahead: (almost) no turn


def test_plan_avoids_a_hostile_on_the_direct_line() -> None:
    params = PSOParams()
    x = _situation(CONFIG, (1_300.0, 0.0), hostile_vel=(-CONFIG.hostile_speed_m_s, 0.0))
    plan = PSOPolicy(CONFIG, seed=0).decide(x).info["plan"]
    state = planner_view(x)
    straight = np.tile([1.0, 0.0], params.horizon_blocks)[None, None, :]
    planned_cost = plan_cost(CONFIG, params, state, plan[:, None, :])[0, 0]
    straight_cost = plan_cost(CONFIG, params, state, straight)[0, 0]
    assert planned_cost < 0.5 * straight_cost
    assert abs(plan[0, 1]) > 0.5  # the first block turns hard, one way or the other


def test_policy_is_deterministic_for_a_seed_and_replans_per_block() -> None:
    world_a, world_b = World(CONFIG, 8, seed=11), World(CONFIG, 8, seed=11)
    pol_a, pol_b = PSOPolicy(CONFIG, seed=3), PSOPolicy(CONFIG, seed=3)
    pol_a.reset(None)
    pol_b.reset(None)
    for _ in range(30):
        cmd_a = pol_a.decide(world_a.decision_input()).command
        cmd_b = pol_b.decide(world_b.decision_input()).command
        np.testing.assert_array_equal(cmd_a, cmd_b)
        world_a.step(cmd_a)
        world_b.step(cmd_b)
    assert world_a.steps[0] == 30


def test_reset_mask_forces_a_replan_of_those_rows_only() -> None:
    world = World(CONFIG, 3, seed=2)
    policy = PSOPolicy(CONFIG, seed=0)
    assert policy.decide(world.decision_input()).info["replanned"].all()
    world.step(np.zeros((3, 2)))
    assert not policy.decide(world.decision_input()).info["replanned"].any()  # mid-block: no replan
    policy.reset(np.array([False, True, False]))
    world.step(np.zeros((3, 2)))
    assert policy.decide(world.decision_input()).info["replanned"].tolist() == [False, True, False]


def test_parameters_are_typed_and_checked() -> None:
    with pytest.raises(ConfigError, match="PSOParams"):
        PSOPolicy(CONFIG, params={"particles": 3})  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        PSOParams(horizon_blocks=0)
    assert PSOPolicy(CONFIG, params=PSOParams(block_steps=2)).params.block_steps == 2


@pytest.mark.slow
def test_pso_beats_the_straight_line_clearly() -> None:
    from icsrl_mav.baselines.simple import StraightLinePolicy
    from icsrl_mav.evaluate import run_episodes

    pso = run_episodes(lambda cfg, s: PSOPolicy(cfg, seed=s), CONFIG, 100, 0).summary()
    straight = run_episodes(lambda cfg, s: StraightLinePolicy(cfg, seed=s), CONFIG, 100, 0).summary()
    assert pso["success_rate"] >= straight["success_rate"] + 0.4, (pso["success_rate"], straight["success_rate"])
    assert pso["aec"] < straight["aec"]
