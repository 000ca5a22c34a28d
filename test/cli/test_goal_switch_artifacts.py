"""The demo's goal-switch figures without ROS: which goals an episode's observations show
(``goal_segments``), whether they are the ones the switching task draws for the reset seed
(``goal_switch_check``), and the top-view and joint plots of such an episode.

The episode is run in-process on ``box_pushing_goal_switch`` (built-in switch at step 20) and,
as the topic path does it, on ``box_pushing_dense`` with the switched goal set at step 20.
"""

import dataclasses

import numpy as np
import pinocchio
import pytest

from trpl_ros.cli import artifacts as art
from trpl_ros.cli.recording import EpisodeTrace
from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import make_task

SEED = (1000, 2)
HORIZON = 40  # switch at round(0.2 * 40) = 8


def _episode(task_name, switch_goal=None):
    """An in-process episode holding the start pose (gravity compensation only) as an EpisodeTrace."""
    task = make_task(task_name, horizon=HORIZON)
    sim = PandaSim(task)
    sim.reset(rng=np.random.default_rng(SEED))
    if switch_goal is not None:
        sim.set_goal(switch_goal.pos, switch_goal.quat, 8)
    data = sim.pin_model.createData()
    q, qd, tau, obs, rewards = [], [], [], [], []
    while not sim.done:
        qk, qdk = sim.state()
        obs.append(sim.observation())
        q.append(qk)
        qd.append(qdk)
        tau.append(pinocchio.computeGeneralizedGravity(sim.pin_model, data, qk).copy())
        rewards.append(sim.step(tau[-1]).reward)
    times = np.arange(0, HORIZON + 1, 10, dtype=np.int64) * task.control_dt_ns
    segs = tuple((times[i:i + 2], np.zeros((2, 7)), np.zeros((2, 7))) for i in range(len(times) - 1))
    q = np.array(q)
    trace = EpisodeTrace("/", SEED[1], task.control_dt_ns, q, np.array(qd), np.array(tau), q, np.array(qd),
                         np.array(rewards), np.array(obs), sim.context_observation(), segs, False, False,
                         float(np.sum(rewards)))
    return task, sim, trace


def test_goal_segments_and_the_drawn_switch_of_a_topic_episode_equal_the_built_in_one(tmp_path):
    switching, _, builtin = _episode("box_pushing_goal_switch")
    _, schedule = switching.draw_episode(np.random.default_rng(SEED))
    assert schedule.switch_steps == (0, 8)
    dense, sim, topic = _episode("box_pushing_dense", switch_goal=schedule.goals[1])

    for trace in (builtin, topic):
        seen = art.goal_segments(switching.name, trace.observations)
        assert [k for k, _, _ in seen] == [0, 8]
        for (k, pos, quat), goal in zip(seen, schedule.goals):
            np.testing.assert_array_equal(pos, goal.pos)
            np.testing.assert_array_equal(quat, goal.quat)
        assert art.goal_switch_check(switching, trace, SEED[0]) == {
            "switch_steps": [8], "expected_steps": [8], "goals_as_drawn": True}
    np.testing.assert_array_equal(topic.rewards, builtin.rewards)
    # The base task draws no switch: the same episode is not "as drawn" for it, and a switch one
    # step late is not as drawn for the switching task.
    assert not art.goal_switch_check(dense, topic, SEED[0])["goals_as_drawn"]
    _, _, late = _episode("box_pushing_dense", switch_goal=None)
    obs = late.observations.copy()
    obs[9:, 21:28] = np.concatenate([schedule.goals[1].pos, schedule.goals[1].quat])
    shifted = dataclasses.replace(late, observations=obs)
    assert art.goal_switch_check(switching, shifted, SEED[0])["switch_steps"] == [9]
    assert not art.goal_switch_check(switching, shifted, SEED[0])["goals_as_drawn"]

    # The figures of that episode: both plots write readable PNGs.
    from PIL import Image

    final = sim.readings()
    box = np.vstack([art.box_poses(topic.observations), np.concatenate([final.box_pos, final.box_quat])[None]])
    tip = np.zeros((HORIZON + 1, 3)) + [0.4, 0.3, 0.15]
    top = art.plot_top_view(box, tip, art.goal_segments(switching.name, topic.observations), tmp_path / "top.png",
                            replan=art.replan_steps(topic), title="t")
    times = np.arange(HORIZON + 1) * switching.control_dt_s
    joints = art.plot_joints(times, topic.q_des, np.vstack([topic.q, topic.q[-1:]]), tmp_path / "joints.png",
                             replan_times_s=np.array(art.replan_steps(topic)) * switching.control_dt_s,
                             switch_times_s=[8 * switching.control_dt_s], title="t")
    for path in (top, joints):
        with Image.open(path) as img:
            assert min(img.size) >= 600, (path, img.size)
    assert art.replan_steps(topic) == [0, 10, 20, 30]
    with pytest.raises(ValueError, match="box_pose, tip"):
        art.plot_top_view(box[:-1], tip, [], tmp_path / "bad.png")
