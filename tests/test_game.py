"""Game theory: the LP equilibrium against nashpy and known games; the matrix-game planner."""

from __future__ import annotations

import nashpy
import numpy as np
import pytest
from test_pso import CONFIG, _situation

from icsrl_mav.baselines.game import (
    RESPONSES,
    GameParams,
    GameTheoryPolicy,
    manoeuvres,
    payoff_matrices,
    solve_zero_sum,
)
from icsrl_mav.baselines.lookahead import CostWeights, planner_view
from icsrl_mav.errors import ConfigError, InputError
from icsrl_mav.world import World


@pytest.mark.parametrize("seed", range(12))
def test_lp_equilibrium_matches_nashpy_on_random_games(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows, cols = int(rng.integers(2, 7)), int(rng.integers(2, 6))
    a = rng.normal(size=(rows, cols))
    x, y, value = solve_zero_sum(a)
    equilibria = list(nashpy.Game(a).vertex_enumeration())
    assert equilibria, "nashpy found no equilibrium"
    for x_n, y_n in equilibria:
        # Random games are non-degenerate: the equilibrium is unique.
        np.testing.assert_allclose(x, x_n, atol=1e-7)
        np.testing.assert_allclose(y, y_n, atol=1e-7)
        assert value == pytest.approx(float(x_n @ a @ y_n), abs=1e-8)
    # Equilibrium conditions: x guarantees the value against every column, y concedes no more.
    assert (x @ a >= value - 1e-8).all()
    assert (a @ y <= value + 1e-8).all()


def test_known_games() -> None:
    x, y, v = solve_zero_sum(np.array([[1.0, -1.0], [-1.0, 1.0]]))  # matching pennies
    np.testing.assert_allclose(x, [0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(y, [0.5, 0.5], atol=1e-9)
    assert v == pytest.approx(0.0, abs=1e-9)
    rps = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]]) + 5.0  # shifted rock-paper-scissors
    x, _, v = solve_zero_sum(rps)
    np.testing.assert_allclose(x, [1 / 3] * 3, atol=1e-9)
    assert v == pytest.approx(5.0)
    x, y, v = solve_zero_sum(np.array([[3.0, 1.0], [4.0, 2.0]]))  # saddle point at (1, 1)
    np.testing.assert_allclose(x, [0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(y, [0.0, 1.0], atol=1e-9)
    assert v == pytest.approx(2.0)


def test_bad_matrices_are_rejected() -> None:
    with pytest.raises(InputError):
        solve_zero_sum(np.array([[1.0, np.nan]]))
    with pytest.raises(InputError):
        solve_zero_sum(np.zeros((0, 3)))


def test_saddle_shortcut_agrees_with_the_lp() -> None:
    rng = np.random.default_rng(7)
    games = rng.normal(size=(40, 5, 3))
    games[:10] = games[:10, :, :1]  # identical columns: pure saddle points
    policy = GameTheoryPolicy(CONFIG, seed=0)
    strategies = policy.strategies(games)
    for game, x in zip(games, strategies, strict=True):
        x_lp, _, value = solve_zero_sum(game)
        assert float((x @ game).min()) == pytest.approx(value, abs=1e-7)
        assert float((x_lp @ game).min()) == pytest.approx(value, abs=1e-7)
    assert policy.lp_solves <= 30


def test_payoffs_without_hostiles_are_column_independent_and_favour_the_target() -> None:
    params = GameParams()
    state = planner_view(_situation(CONFIG, None))
    payoff = payoff_matrices(CONFIG, params, state)
    offsets, speeds = manoeuvres(CONFIG, params)
    assert payoff.shape == (1, offsets.size, len(RESPONSES))
    np.testing.assert_array_equal(payoff[..., 0], payoff[..., 1])
    best = int(payoff[0, :, 0].argmax())
    assert offsets[best] == 0.0
    assert speeds[best] == max(speeds)  # path_weight < 1: progress pays, so the faster row wins
    flat = payoff_matrices(CONFIG, GameParams(cost=CostWeights(path_weight=1.0)), state)[0, :, 0]
    # With the paper's plain path length, speed on the straight line is (almost) free.
    assert abs(flat[0] - flat[1]) < 0.05 * abs(payoff[0, 0, 0] - payoff[0, 1, 0])


def test_hostile_ahead_makes_the_friendly_turn_away() -> None:
    x = _situation(CONFIG, (1_300.0, 0.0), hostile_vel=(-CONFIG.hostile_speed_m_s, 0.0))
    payoff = payoff_matrices(CONFIG, GameParams(), planner_view(x))
    offsets, _ = manoeuvres(CONFIG, GameParams())
    worst_case = payoff[0].min(axis=1)
    assert abs(offsets[int(worst_case.argmax())]) >= np.deg2rad(60)
    # Pursuit and cut-off are worse for the friendly than the hostile holding its course.
    straight_row = int(np.flatnonzero(offsets == 0.0)[0])
    hold, pursue, cut = (RESPONSES.index(r) for r in ("hold", "pursue", "cut_off"))
    assert payoff[0, straight_row, pursue] <= payoff[0, straight_row, hold]
    assert payoff[0, straight_row, cut] <= payoff[0, straight_row, hold]
    cmd = GameTheoryPolicy(CONFIG, seed=0, params=GameParams(sample=False)).decide(x).command
    assert abs(cmd[0, 1]) == pytest.approx(CONFIG.w_max_rad_s)


def test_policy_is_deterministic_for_a_seed() -> None:
    def fly(seed: int) -> np.ndarray:
        world, policy = World(CONFIG, 8, seed=4), GameTheoryPolicy(CONFIG, seed=seed)
        commands = []
        for _ in range(60):
            cmd = policy.decide(world.decision_input()).command
            commands.append(cmd)
            world.step(cmd)
        return np.array(commands)

    np.testing.assert_array_equal(fly(1), fly(1))


def test_parameters_are_checked() -> None:
    with pytest.raises(ConfigError, match="lookahead"):
        GameParams(lookahead_steps=0)
    with pytest.raises(ConfigError, match="GameParams"):
        GameTheoryPolicy(CONFIG, params={"lookahead_steps": 3})  # type: ignore[arg-type]
    offsets, speeds = [0, 45], [35]
    policy = GameTheoryPolicy(CONFIG, params=GameParams(heading_offsets_deg=offsets, speeds_m_s=speeds))  # type: ignore[arg-type]
    assert policy.params.heading_offsets_deg == (0.0, 45.0)


@pytest.mark.slow
def test_game_beats_the_straight_line_clearly() -> None:
    from icsrl_mav.baselines.simple import StraightLinePolicy
    from icsrl_mav.evaluate import run_episodes

    gt = run_episodes(lambda cfg, s: GameTheoryPolicy(cfg, seed=s), CONFIG, 100, 0).summary()
    straight = run_episodes(lambda cfg, s: StraightLinePolicy(cfg, seed=s), CONFIG, 100, 0).summary()
    assert gt["success_rate"] >= straight["success_rate"] + 0.4, (gt["success_rate"], straight["success_rate"])
    assert gt["aec"] < straight["aec"]
