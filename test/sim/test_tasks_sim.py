"""PandaSim with the tasks: start states, step = advance + score, goal switching, divergence,
and the integer-nanosecond time base."""

import math

import numpy as np
import pytest

from trpl_ros.control import GAINS_THESIS_50HZ, PDGravityController
from trpl_ros.sim import timing
from trpl_ros.sim.robot import ROD_DOWN_ROT
from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import box_pushing, make_task


def test_box_pushing_starts_with_the_rod_down_15_cm_above_the_box():
    sim = PandaSim(make_task("box_pushing_dense"), seed=0)
    sim.reset()
    r = sim.readings()
    assert np.allclose(r.rod_tip_pos, box_pushing.BOX_START_POS + [0, 0, 0.15], atol=1e-6)
    assert np.allclose(r.rod_rot, ROD_DOWN_ROT, atol=1e-5)
    assert np.array_equal(r.box_pos, box_pushing.BOX_START_POS)
    assert np.array_equal(r.qd, np.zeros(7))


def test_same_seed_same_context_and_observation():
    a, b = PandaSim(make_task("box_pushing_dense"), seed=5), PandaSim(make_task("box_pushing_dense"), seed=5)
    assert np.array_equal(a.reset(), b.reset())
    assert np.array_equal(a.context, b.context)
    assert a.context_observation().shape == (4,)


def _chirp_torques(task, steps):
    """Gravity-compensated PD torques towards a moving target, as a fixed sequence."""
    sim = PandaSim(task)
    controller = PDGravityController(sim.pin_model, *GAINS_THESIS_50HZ)
    sim.reset(context=[0.5, -0.2, 1.0])
    q0, _ = sim.state()
    taus = []
    for k in range(steps):
        q, qd = sim.state()
        target = q0 + 0.3 * math.sin(0.2 * k)
        tau = controller.torque(q, qd, target, np.zeros(7))
        taus.append(tau)
        sim.step(tau)
    return taus


def test_step_equals_advance_then_score_bit_for_bit():
    task = make_task("box_pushing_temporal_sparse", horizon=30)
    taus = _chirp_torques(task, 30)
    one, two = PandaSim(task), PandaSim(task)
    one.reset(context=[0.5, -0.2, 1.0])
    two.reset(context=[0.5, -0.2, 1.0])
    stepped = [one.step(tau).reward for tau in taus]
    for tau in taus:
        two.advance(tau)
    scored = two.score(0, 12)[0].tolist() + two.score(12, 30)[0].tolist()
    assert stepped == scored
    assert one.episode_metrics() == two.episode_metrics()
    assert math.isclose(one.episode_metrics().episode_return, sum(stepped), rel_tol=1e-12)


def test_energy_counts_the_torque_minus_gravity():
    task = make_task("reach_dense", horizon=3)
    sim = PandaSim(task)
    sim.reset(context=[0.45, 0.0, 0.3])
    controller = PDGravityController(sim.pin_model, *GAINS_THESIS_50HZ)
    extra = np.array([1.0, -2.0, 0.5, 0.0, 0.3, 0.0, -0.1])
    out = sim.step(controller.gravity(sim.state()[0]) + extra)
    assert np.allclose(out.info["tau_policy"], extra, atol=1e-12)
    assert math.isclose(out.info["reward_terms"]["energy"], -2e-4 * float(extra @ extra), rel_tol=1e-12)


def test_goal_switch_shows_and_scores_the_new_goal_from_step_20():
    task = make_task("box_pushing_goal_switch")
    sim = PandaSim(task)
    sim.reset(context=[0.5, -0.3, 0.5], rng=np.random.default_rng(7))
    first, second = sim.goal_schedule.goals
    controller = PDGravityController(sim.pin_model, *GAINS_THESIS_50HZ)
    q0, _ = sim.state()
    while sim.step_index < 21:
        k = sim.step_index
        obs = sim.observation()
        goal = first if k < 20 else second
        assert np.array_equal(obs[21:24], goal.pos) and np.array_equal(obs[24:28], goal.quat)
        out = sim.step(controller.torque(*sim.state(), q0, np.zeros(7)))
        box = sim.readings().box_pos
        assert math.isclose(out.info["reward_terms"]["goal"], -3.5 * np.linalg.norm(box - goal.pos), rel_tol=1e-12)
    assert np.array_equal(sim.data.mocap_pos[0], second.pos)


def test_a_nan_state_ends_the_episode_flagged_and_the_sim_recovers_on_reset():
    task = make_task("reach_dense", horizon=10)
    sim = PandaSim(task)
    sim.reset(context=[0.45, 0.0, 0.3])
    controller = PDGravityController(sim.pin_model, *GAINS_THESIS_50HZ)
    q0, _ = sim.state()
    sim.step(controller.torque(*sim.state(), q0, np.zeros(7)))
    sim.data.qvel[3] = np.nan  # the physics blew up (as an unstable integration would)
    out = sim.step(controller.gravity(q0))
    assert out.info["diverged"] and out.terminated and not out.truncated
    assert out.reward == task.diverged_reward
    assert out.info["metrics"].diverged and not out.info["success"]
    with pytest.raises(RuntimeError, match="reset"):
        sim.step(controller.gravity(q0))
    sim.reset(context=[0.45, 0.0, 0.3])
    for _ in range(10):
        out = sim.step(controller.torque(*sim.state(), q0, np.zeros(7)))
        assert not out.info["diverged"]
    assert out.truncated and np.allclose(sim.state()[0], q0, atol=1e-9)


def test_step_rejects_a_wrong_torque_shape():
    sim = PandaSim(make_task("reach_dense"))
    sim.reset()
    with pytest.raises(ValueError, match=r"tau_total: expected shape \[7\]"):
        sim.step(np.zeros(6))


def test_step_times_are_the_correctly_rounded_nanosecond_times():
    task = make_task("box_pushing_dense")
    assert task.control_dt_ns == 20_000_000 and task.substeps == 10
    for k in (0, 1, 3, 7, 49, 99, 100):
        assert task.step_time_s(k) == timing.ns_to_s(k * 20_000_000) == (k * 20_000_000) / 1e9
    assert timing.join_ns(*timing.split_ns(3_020_000_001)) == 3_020_000_001
    assert timing.s_to_ns(0.02) == 20_000_000
    with pytest.raises(ValueError, match="time_ns"):
        timing.ns_to_s(0.5)
    with pytest.raises(ValueError, match="nanosec"):
        timing.join_ns(1, 10**9)
