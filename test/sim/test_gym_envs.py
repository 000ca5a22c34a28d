"""The step-based Gymnasium environments: registration, check_env, vectorization, scaling."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import trpl_ros.sim
from trpl_ros.sim.gym_envs import TORQUE_SCALE_NM


@pytest.mark.parametrize("env_id", sorted(trpl_ros.sim.ENV_IDS))
def test_check_env_passes(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (28,) if "BoxPushing" in env_id else obs.shape in ((20,), (21,))


def test_zero_action_holds_the_start_pose_and_costs_no_energy():
    env = gym.make("trpl_ros/PandaBoxPushingDense-v0").unwrapped
    obs, _ = env.reset(seed=1)
    q0 = obs[:7].copy()
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.zeros(7, np.float32))
        assert abs(info["reward_terms"]["energy"]) < 1e-20
    assert np.abs(obs[:7] - q0).max() < 1e-9 and not terminated and not truncated


def test_actions_are_10_nm_torques_on_top_of_gravity():
    env = gym.make("trpl_ros/PandaReachDense-v0").unwrapped
    env.reset(seed=2)
    action = np.array([0.5, -1.0, 0.2, 0.0, 0.1, -0.3, 1.0], np.float32)
    _, _, _, _, info = env.step(action)
    assert np.allclose(info["tau_policy"], TORQUE_SCALE_NM * action.astype(float), atol=1e-12)
    expected_energy = -2e-4 * float(((TORQUE_SCALE_NM * action.astype(float)) ** 2).sum())
    assert math.isclose(info["reward_terms"]["energy"], expected_energy, rel_tol=1e-9)
    _, _, _, _, info = env.step(np.full(7, 3.0, np.float32))  # clipped to [-1, 1]
    assert np.allclose(info["tau_policy"], TORQUE_SCALE_NM, atol=1e-12)


def test_episodes_truncate_at_the_horizon_with_is_success_and_vectorize():
    envs = gym.make_vec("trpl_ros/PandaReachSparse-v0", num_envs=2)
    obs, _ = envs.reset(seed=[3, 4])
    assert obs.shape == (2, 21) and not np.array_equal(obs[0], obs[1])
    for k in range(150):
        obs, reward, terminated, truncated, info = envs.step(np.zeros((2, 7), np.float32))
        assert truncated.all() == (k == 149) and not terminated.any()
    assert "is_success" in info and not info["is_success"].any()
    envs.close()


def test_context_option_fixes_the_goal_and_bad_actions_raise():
    env = gym.make("trpl_ros/PandaReachDense-v0").unwrapped
    obs, info = env.reset(seed=0, options={"context": [0.5, 0.1, 0.3]})
    assert np.array_equal(obs[17:20], [0.5, 0.1, 0.3]) and np.array_equal(info["context"], [0.5, 0.1, 0.3])
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(6))
