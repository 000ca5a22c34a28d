"""Issue 22 item 3's 5-link variant: the five-joint reacher of sim.reacher5 (thesis B.2.1).

The model must be what the docstring says (5 limited-but-one hinges, 0.21 m of reach, gear 200
motors), goals in the upper half disc, and both rewards the thesis' formulas step for step; the
MP wrapper must run MP3-BB episodes on it from its config.
"""

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import trpl_ros.sim  # noqa: F401  (registers the ids)
from trpl_ros.learning.mp3_config import load_mp3_config
from trpl_ros.learning.mp3_skill import WeightSpaceMP
from trpl_ros.sim.mp_wrapper import GymMPEpisodes
from trpl_ros.sim.reacher5 import LINK_M, NUM_LINKS, reacher_mjcf

REPO = Path(__file__).resolve().parents[2]


def test_the_mjcf_has_five_motored_hinges_and_the_two_link_reach():
    model = mujoco.MjModel.from_xml_string(reacher_mjcf())
    hinge, slide = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
    assert list(model.jnt_type) == [hinge] * 5 + [slide] * 2
    assert list(model.jnt_limited) == [0, 1, 1, 1, 1, 1, 1]
    np.testing.assert_allclose(model.jnt_range[1:5], [[-3, 3]] * 4)
    assert model.nu == 5 and list(model.actuator_trnid[:, 0]) == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(model.actuator_gear[:, 0], 200.0)
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-1, 1]] * 5)
    np.testing.assert_allclose(model.dof_armature[:5], 1.0)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # q = 0: the arm lies straight along x
    tip = data.body("fingertip").xpos
    np.testing.assert_allclose(tip, [NUM_LINKS * LINK_M, 0.0, 0.01], atol=1e-12)
    assert NUM_LINKS * LINK_M == pytest.approx(0.21)


def test_goals_lie_in_the_upper_half_disc_and_observations_are_as_documented():
    env = gym.make("trpl_ros/Reacher5-v0")
    goals = []
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        u = env.unwrapped
        assert obs.shape == (20,)
        q = u.data.qpos[:5]
        np.testing.assert_allclose(obs[:10], np.concatenate([np.cos(q), np.sin(q)]))
        np.testing.assert_allclose(obs[10:12], u.get_body_com("target")[:2])
        np.testing.assert_allclose(obs[17:20], u.get_body_com("fingertip") - u.get_body_com("target"))
        goals.append(obs[10:12])
    goals = np.array(goals)
    assert np.all(goals[:, 1] >= 0) and np.all(np.linalg.norm(goals, axis=1) < 0.2)
    assert goals[:, 0].min() < -0.1 and goals[:, 0].max() > 0.1  # both quadrants are drawn
    env.close()


def test_dense_and_sparse_rewards_follow_the_thesis_formulas():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (50, 5)).astype(np.float32)
    dense, sparse = gym.make("trpl_ros/Reacher5-v0"), gym.make("trpl_ros/Reacher5Sparse-v0")
    dense.reset(seed=3)
    obs, _ = sparse.reset(seed=3)
    assert obs.shape == (21,) and obs[-1] == 0.0
    for t, a in enumerate(actions):
        _, rd, term_d, trunc_d, info = dense.step(a)
        obs, rs, term_s, trunc_s, _ = sparse.step(a)
        tau = float(np.sum(np.square(a.astype(float))))
        d = dense.unwrapped.distance()
        assert d == pytest.approx(np.linalg.norm(obs[17:20]))  # same resets, same actions, same state
        assert rd == pytest.approx(-tau - d) and info["distance"] == d
        assert obs[-1] == pytest.approx((t + 1) / 50)
        if t < 49:
            assert rs == pytest.approx(-tau) and not (term_s or trunc_s or term_d or trunc_d)
        else:
            qd = sparse.unwrapped.data.qvel[:5]
            assert rs == pytest.approx(-tau - 200 * d - 10 * float(np.sum(qd ** 2)))
            assert trunc_s and trunc_d and not term_s
    with pytest.raises(ValueError, match="reward: expected one of"):
        gym.make("trpl_ros/Reacher5-v0", reward="sparse_sum")


def test_mp3bb_episodes_run_on_it_from_the_config():
    cfg = load_mp3_config(str(REPO / "config/experiments/mp3bb_reacher5.yaml"))
    with GymMPEpisodes.from_config(cfg) as episodes:
        task = episodes.task
        assert (task.horizon, task.num_dof, task.context_obs_dim) == (50, 5, 2)
        mp = WeightSpaceMP(cfg.mp, task.duration_s, task.control_dt_s, task.num_dof)
        assert mp.num_params == 5  # goal-only ProDMP: one goal per joint
        goal = np.array([[0.5, -0.4, 0.3, 0.2, -0.1]] * 3)
        trace = episodes.trace(lambda obs: goal, mp, 3, seed=0)
        env = episodes._envs[0]
        # the PD controller drives the five joints to the (relative) goal by the end
        np.testing.assert_allclose(trace.q[0, -1] - trace.q[0, 0], goal[0], atol=0.05)
        assert trace.batch.returns.shape == (3,) and np.all(trace.batch.returns < 0)
        np.testing.assert_allclose(trace.batch.returns, trace.dense_rewards.sum(axis=1))
        assert env.unwrapped.distance() > 0
