"""MP rollouts: determinism across worker counts, planning, holding still, failures, penalties."""

import math

import numpy as np
import pytest

from trpl_ros.learning.mp import ProDMP
from trpl_ros.sim.planning import plan_segment, segment_length
from trpl_ros.robot.models import load_models
from trpl_ros.sim.rollout import RolloutConfig, RolloutPool
from trpl_ros.sim.tasks import box_pushing, make_task, rewards

CONFIG = RolloutConfig(task="box_pushing_dense", replan_every=25)
TASK = make_task("box_pushing_dense")
MP = ProDMP(num_dof=7, num_basis=3, tau=2.0, alpha=25.0, dt=0.02)
START_Q = box_pushing.BoxPushing().start_q(load_models("box_pushing")[1])


def _hold_weights(n):
    """ProDMP parameters with zero weights and the goal at the start configuration."""
    w = np.zeros((n, 7, MP.num_basis + 1))
    w[:, :, -1] = START_Q
    return w.reshape(n, -1)


def _policy(obs):
    """Deterministic weights that move the arm differently per observation."""
    a = np.random.default_rng(0).normal(scale=0.05, size=(obs.shape[1], MP.num_params))
    return _hold_weights(obs.shape[0]) + np.tanh(obs @ a)


@pytest.fixture(scope="module")
def pools():
    with RolloutPool(CONFIG, num_workers=0) as local, RolloutPool(CONFIG, num_workers=1) as one, \
            RolloutPool(CONFIG, num_workers=2) as two:
        yield {0: local, 1: one, 2: two}


def _same(a, b):
    assert np.array_equal(a.returns, b.returns)
    assert np.array_equal(a.contexts, b.contexts)
    assert np.array_equal(a.energy, b.energy)
    assert np.array_equal(a.final_position_error_m, b.final_position_error_m)
    for sa, sb in zip(a.segments, b.segments):
        assert np.array_equal(sa.observations, sb.observations) and np.array_equal(sa.returns, sb.returns)


def test_same_seed_same_episodes_for_0_1_and_2_workers(pools):
    runs = {n: pools[n].run(_policy, MP, 5, seed=11) for n in (0, 1, 2)}
    _same(runs[0], runs[1])
    _same(runs[0], runs[2])
    _same(runs[2], pools[2].run(_policy, MP, 5, seed=11))
    other = pools[2].run(_policy, MP, 5, seed=12)
    assert not np.array_equal(other.contexts, runs[0].contexts)
    batch = runs[0]
    assert [s.step_index for s in batch.segments] == [0, 25, 50, 75]
    assert np.all(batch.lengths == 100) and not batch.diverged.any()
    total = sum(s.returns for s in batch.segments)
    assert np.allclose(total, batch.returns, rtol=1e-12, atol=0)


def test_holding_the_start_pose_keeps_the_box_still(pools):
    batch = pools[2].run(lambda obs: _hold_weights(obs.shape[0]), MP, 3, seed=4)
    for segment in batch.segments:
        obs = segment.observations
        assert np.abs(obs[:, :7] - START_Q).max() < 1e-6  # q
        assert np.abs(obs[:, 14:16] - box_pushing.BOX_START_POS[:2]).max() < 1e-5  # box x, y
    for context, pos_err, rot_err in zip(batch.contexts, batch.final_position_error_m, batch.final_rotation_error_rad):
        goal_pos = np.array([context[0], context[1], 0.0])
        assert abs(pos_err - np.linalg.norm(box_pushing.BOX_START_POS - goal_pos)) < 1e-4
        expected_rot = float(rewards.rotation_distance(box_pushing.BOX_START_QUAT, rewards.yaw_quaternion(context[2])))
        assert abs(rot_err - expected_rot) < 1e-4
    assert np.all(batch.energy < 1e-6)


def test_a_failing_episode_is_flagged_and_the_workers_keep_serving(pools):
    def policy(obs):
        weights = _policy(obs)
        if obs.shape[0] == 4:  # the first planning step: episode 0 gets overflowing weights
            weights[0] = 1.7e308
        return weights

    batch = pools[2].run(policy, MP, 4, seed=21)
    assert batch.diverged[0] and 0 in batch.errors and not batch.success[0]
    assert batch.returns[0] == TASK.diverged_reward and batch.lengths[0] == 0
    assert not batch.diverged[1:].any() and np.all(batch.lengths[1:] == 100)
    assert [s.episodes.tolist() for s in batch.segments] == [[0, 1, 2, 3]] + [[1, 2, 3]] * 3
    fresh = pools[0].run(policy, MP, 4, seed=21)
    assert np.array_equal(fresh.returns, batch.returns)
    _same(pools[2].run(_policy, MP, 3, seed=2), pools[0].run(_policy, MP, 3, seed=2))


def test_invalid_trajectories_are_not_executed_and_pay_the_violation():
    config = RolloutConfig(task="reach_dense", invalid_trajectory="penalize", task_overrides={"horizon": 20})
    task = make_task("reach_dense", horizon=20)
    mp = ProDMP(num_dof=7, num_basis=2, tau=task.duration_s, alpha=25.0, dt=0.02)
    q0 = task.start_q(None)
    weights = np.zeros((2, 7, 3))
    weights[:, :, -1] = q0
    weights[1, 3, -1] = 0.2  # joint 4's goal above its upper limit (-0.0698 rad)
    weights = weights.reshape(2, -1)
    with RolloutPool(config, num_workers=0) as pool:
        batch = pool.run(lambda obs: weights, mp, 2, seed=0)
    assert batch.invalid.tolist() == [False, True]
    segment = plan_segment(mp, weights[1], 0, q0, np.zeros(7), task)
    over = np.maximum(segment.positions[:, 3] - (-0.0698), 0.0).sum()
    assert over > 0 and math.isclose(batch.returns[1], -over, rel_tol=1e-12)
    assert batch.lengths.tolist() == [20, 0] and not batch.success[1]


def test_mp3_bb_asks_the_policy_once_with_the_context_observation():
    calls = []

    def policy(obs):
        calls.append(obs.copy())
        return _hold_weights(obs.shape[0])

    config = RolloutConfig(task="box_pushing_dense", task_overrides={"horizon": 10})
    mp = ProDMP(num_dof=7, num_basis=3, tau=0.2, alpha=25.0, dt=0.02)
    with RolloutPool(config, num_workers=0) as pool:
        batch = pool.run(policy, mp, 3, seed=1)
    assert len(calls) == 1 and calls[0].shape == (3, 4) and len(batch.segments) == 1
    assert np.array_equal(calls[0][:, :2], batch.contexts[:, :2])


def test_plan_segment_knots_start_at_the_conditioning_state():
    rng = np.random.default_rng(0)
    weights = rng.normal(size=(3, MP.num_params))
    q_b, qd_b = rng.normal(scale=0.3, size=(3, 7)), rng.normal(scale=0.5, size=(3, 7))
    segment = plan_segment(MP, weights, 50, q_b, qd_b, TASK, num_steps=25)
    assert segment.times_ns.tolist() == [(50 + j) * 20_000_000 for j in range(26)]
    assert segment.times_s[0] == TASK.step_time_s(50) and segment.times_s[-1] == TASK.step_time_s(75)
    assert segment.positions.shape == (3, 26, 7)
    assert np.abs(segment.positions[:, 0] - q_b).max() < 1e-10
    assert np.abs(segment.velocities[:, 0] - qd_b).max() < 1e-9
    fine = plan_segment(MP, weights, 50, q_b, qd_b, TASK, num_steps=25, mp_dt_s=0.005)
    assert fine.times_ns.size == 101 and np.allclose(fine.positions[:, ::4], segment.positions, atol=1e-12)
    assert segment_length(90, 25, 100) == 10 and segment_length(0, None, 100) == 100
    with pytest.raises(ValueError, match="mp_dt_s"):
        plan_segment(MP, weights, 0, q_b, qd_b, TASK, mp_dt_s=0.003)
    with pytest.raises(ValueError, match="step_k"):
        plan_segment(MP, weights, 100, q_b, qd_b, TASK)


def test_bad_arguments_raise_value_errors():
    with pytest.raises(ValueError, match="invalid_trajectory"):
        RolloutConfig(invalid_trajectory="skip")
    with pytest.raises(ValueError, match="kp, kd"):
        RolloutConfig(task="reach_dense").gains(make_task("reach_dense", control_dt_s=0.004))
    with RolloutPool(RolloutConfig(task="reach_dense"), num_workers=0) as pool:
        with pytest.raises(ValueError, match="policy: expected weights"):
            pool.run(lambda obs: np.zeros((obs.shape[0], 3)), MP, 2, seed=0)
        with pytest.raises(ValueError, match="contexts"):
            pool.run(_policy, MP, 2, seed=0, contexts=np.zeros((3, 3)))


def test_the_workers_batched_sampling_equals_per_step_sampling_bit_for_bit():
    """The rollout samples a segment with sample_many; a node calls sample(t_k) per step."""
    rng = np.random.default_rng(1)
    segment = plan_segment(MP, rng.normal(size=MP.num_params), 25, START_Q, np.zeros(7), TASK,
                           num_steps=25, mp_dt_s=0.01)
    sampler = segment.sampler()
    times = [TASK.step_time_s(k) for k in range(25, 50)]
    many_q, many_qd = sampler.sample_many(times)
    for j, t in enumerate(times):
        q, qd = sampler.sample(t)
        assert np.array_equal(q, many_q[j]) and np.array_equal(qd, many_qd[j])
        assert np.array_equal(q, segment.positions[2 * j])  # control times are knots
