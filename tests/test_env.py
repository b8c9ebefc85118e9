"""Gymnasium contract: env checker, registration, native vector env, autoreset, determinism."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from icsrl_mav.env import InfiltrationVectorEnv, action_grid  # importing icsrl_mav.env registers the ids
from icsrl_mav.errors import InputError
from icsrl_mav.scenario import SCENARIOS, get_scenario

IDS = [f"icsrl/Infiltration-{name}-v0" for name in SCENARIOS]


def test_core_modules_import_neither_gymnasium_nor_torch() -> None:
    code = (
        "import sys, icsrl_mav.world, icsrl_mav.observation, icsrl_mav.methods, icsrl_mav.evaluate;"
        "print(sorted(m for m in ('gymnasium', 'torch') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_module_prefixed_id_registers_lazily_in_a_fresh_interpreter() -> None:
    code = (
        "import gymnasium as gym; env = gym.make('icsrl_mav.env:icsrl/Infiltration-contested-v0');"
        "print(env.unwrapped.config.sensor_range_m)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "1500.0"


@pytest.mark.parametrize("env_id", IDS)
def test_env_passes_gymnasium_env_checker(env_id: str) -> None:
    check_env(gym.make(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", IDS)
def test_make_vec_gives_native_or_sync_vector_env(env_id: str) -> None:
    native = gym.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point")
    sync = gym.make_vec(env_id, num_envs=4, vectorization_mode="sync")
    assert isinstance(native, InfiltrationVectorEnv)
    assert isinstance(sync, SyncVectorEnv)
    assert native.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert native.single_observation_space == sync.single_observation_space
    assert native.single_action_space == sync.single_action_space
    assert native.config.name == env_id.split("-")[1]


def test_action_grid_is_3_by_5_with_hold_at_index_7() -> None:
    c = get_scenario("static")
    grid = action_grid(c)
    assert grid.shape == (15, 2)
    np.testing.assert_allclose(grid[7], [0.0, 0.0])
    assert set(grid[:, 0]) == {-c.a_max_m_s2, 0.0, c.a_max_m_s2}
    assert np.isclose(grid[:, 1].max(), c.w_max_rad_s)


def rollout(env: gym.Env, seed: int, steps: int = 150) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(0).integers(0, 15, steps)
    out = [obs]
    for a in actions:
        obs, _, terminated, truncated, _ = env.step(int(a))
        out.append(obs)
        if terminated or truncated:
            break
    return np.array(out)


def test_single_env_same_seed_same_trajectory_different_seed_differs() -> None:
    env = gym.make(IDS[1])
    a, b, c = rollout(env, 11), rollout(env, 11), rollout(env, 12)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.allclose(a, c)


def test_vector_env_same_seed_same_batch() -> None:
    def run(seed: int) -> np.ndarray:
        vec = gym.make_vec(IDS[0], num_envs=8, vectorization_mode="vector_entry_point")
        obs, _ = vec.reset(seed=seed)
        acts = np.random.default_rng(1).integers(0, 15, (50, 8))
        seq = [obs]
        for a in acts:
            seq.append(vec.step(a)[0])
        return np.array(seq)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.allclose(run(5), run(6))


def test_vector_env_same_step_autoreset_reports_final_obs_and_starts_fresh() -> None:
    vec = gym.make_vec(IDS[0], num_envs=32, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    elapsed = vec.unwrapped.world.layout.index("elapsed")
    hold = np.full(32, 7)
    for _ in range(700):
        obs, rewards, terminated, truncated, infos = vec.step(hold)
        done = terminated | truncated
        if done.any():
            break
    assert done.any(), "no episode ended in 700 steps"
    assert (infos["_final_obs"] == done).all()
    assert (obs[done, elapsed] == 0.0).all(), "reset rows must hold a fresh episode's first observation"
    assert (infos["final_obs"][done, elapsed] > 0.0).all()
    assert set(infos["episode"]["outcome"][done]) <= {1, 2, 3, 4}
    assert np.isfinite(rewards).all()


def test_vector_env_rejects_bad_actions() -> None:
    vec = gym.make_vec(IDS[0], num_envs=2, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    with pytest.raises(InputError, match="actions"):
        vec.step(np.array([0, 15]))
    with pytest.raises(InputError, match="integer"):
        vec.step(np.array([0.5, 1.0]))


def test_single_env_step_after_end_needs_reset() -> None:
    env = gym.make(IDS[0], scenario=get_scenario("static").replace(time_limit_s=3.0)).unwrapped
    env.reset(seed=0)
    for _ in range(3):
        _, _, terminated, truncated, info = env.step(7)
    assert truncated and not terminated and info["outcome"] == "timeout"
    with pytest.raises(gym.error.ResetNeeded):
        env.step(7)


def test_vector_env_reports_raw_reward_terms_that_reproduce_the_reward() -> None:
    from icsrl_mav.world import RewardWeights

    vec = InfiltrationVectorEnv(8, "static")
    vec.reset(seed=3)
    other = RewardWeights(c_enemy=-5.0, lambda_dis=0.02)
    for _ in range(300):
        _, rewards, _, _, infos = vec.step(np.full(8, 7))
        terms = infos["reward_terms"]
        np.testing.assert_array_equal(rewards, RewardWeights().total(terms))
        assert other.total(terms).shape == (8,)
