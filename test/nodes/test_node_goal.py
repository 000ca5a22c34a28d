"""Issue 15 item 4: a goal change is a topic-level event. A goal published on ``task/goal`` by a
process outside the stack moves the box target mid-episode exactly as ``PandaSim.set_goal`` does
in-process, and bad goals are refused, counted, and change nothing.

Lockstep determinism: the goal carries the step it holds from in header.stamp, and the probe
publishes it while the sim is paused at t_0, so it is in force from step 20 whatever the DDS
timing; the in-process reference sets the same goal while at step 19 (the node's "next control
step" rule), and both episodes agree to 1e-9 (bit for bit in practice).
"""

import json
import math

import numpy as np
import pytest
import torch
from std_srvs.srv import SetBool, Trigger

from nodes_stack import make_checkpoint, node_cmd, wait_ready
from trpl_ros.sim.mp3_wiring import rollout_config
from trpl_ros.control import PDGravityController
from trpl_ros.learning.algorithms.mp3 import SegmentSampler
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.nodes import convert
from trpl_ros.nodes.contract import endpoint
from trpl_ros.nodes.episode_record import decode_episode
from trpl_ros.nodes.task_codec import OBSERVATION, REWARD
from trpl_ros.sim.planning import observation_with_desired, plan_segment, segment_length
from trpl_ros.robot import WORLD_FRAME
from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import make_task
from trpl_ros.sim.tasks.rewards import yaw_quaternion

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
TASK = "box_pushing_dense"
HORIZON = 60
SEED = 7
GOAL_STEP = 20
GOAL_POS = np.array([0.35, -0.1, 0.0])
GOAL_QUAT = yaw_quaternion(2.0)
GOAL = slice(21, 24)   # goal position in a box-pushing observation
GOAL_Q = slice(24, 28)  # goal quaternion


def observed_goals(messages, episode):
    """{k: (goal position [3], goal quaternion [4])} of the recorded task/observation of ``episode``."""
    out = {}
    for m in messages:
        ep, obs = OBSERVATION.decode(m, "")
        if ep == episode:
            out[obs.step] = (obs.observation[GOAL], obs.observation[GOAL_Q])
    return out


def in_process_episode(skill, cfg, goal_step):
    """The planner's episode run in-process step by step (``PandaSim.step``, the nodes' loop):
    episode 0's generator, the planner's weight generator, and, when ``goal_step`` is given, the
    goal set while the state at t_{goal_step - 1} is current."""
    m = skill.meta
    task = make_task(TASK, horizon=HORIZON)
    sim = PandaSim(task)
    sim.reset(rng=np.random.default_rng([SEED, 0]))
    controller = PDGravityController(sim.pin_model, *rollout_config(cfg).gains(task))
    sampler = SegmentSampler(skill.policy, HORIZON, skill.replan_every, m["append_phase"],
                             torch.Generator().manual_seed(SEED))
    q_b, qd_b = sim.state()
    rewards, starts, k = [], [], 0
    while k < HORIZON:
        x = observation_with_desired(sim.observation()[None], q_b[None], qd_b[None], bool(m.get("observe_desired")))
        steps = segment_length(k, skill.replan_every, HORIZON)
        seg = plan_segment(skill.mp, sampler(x), k, q_b[None], qd_b[None], task, steps)
        desired = seg.sampler(0)
        for j in range(k, k + steps):
            if goal_step is not None and j == goal_step - 1:
                sim.set_goal(GOAL_POS, GOAL_QUAT, goal_step)
            rewards.append(sim.step(controller.torque(*sim.state(), *desired.sample(task.step_time_s(j)))).reward)
        q_b, qd_b = seg.positions[0, -1], seg.velocities[0, -1]
        starts.append(k)
        k += steps
    rewards = np.array(rewards)
    seg_returns = np.array([rewards[a:b].sum() for a, b in zip(starts, starts[1:] + [HORIZON])])
    return sampler, rewards, seg_returns, sim.episode_metrics()


def test_a_goal_published_mid_episode_moves_the_target_as_set_goal_does_in_process(
        spawn, python, probe, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    cfg = make_checkpoint(ckpt, repo_root, TASK, HORIZON)
    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides=overrides, auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task=TASK, task_overrides=overrides,
                                   require_trajectory=True))
    p = probe()
    records = p.record("learner/episodes")
    observations = p.record("task/observation")
    wait_ready(sim, ctrl)
    p.call("sim/pause", SetBool.Request(data=True))
    p.advertise("task/goal")
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1, seed=SEED))
    assert p.spin_until(lambda: 0 in observed_goals(observations, 0), 30.0), planner.log() + sim.log()
    dt_ns = make_task(TASK).control_dt_ns
    p.publish("task/goal", convert.make_goal_pose(GOAL_POS, GOAL_QUAT, WORLD_FRAME, GOAL_STEP * dt_ns))
    assert sim.wait_for_log(f"in force from step {GOAL_STEP}", 10.0), sim.log()
    p.call("sim/pause", SetBool.Request(data=False))
    assert p.spin_until(lambda: len(records) == 1, 60.0), planner.log() + sim.log()
    tensors, meta = decode_episode(bytes(records[0].data))

    # What the sim recorded: the first goal until step 19, the published one from step 20 on.
    goals = observed_goals(observations, 0)
    assert sorted(goals) == list(range(HORIZON))
    first = goals[0]
    for k, (pos, quat) in goals.items():
        want = first if k < GOAL_STEP else (GOAL_POS, GOAL_QUAT)
        assert np.array_equal(pos, want[0]) and np.array_equal(quat, want[1]), k
    assert not np.array_equal(first[0], GOAL_POS)

    skill = load_skill(ckpt)
    sampler, step_rewards, seg_returns, metrics = in_process_episode(skill, cfg, GOAL_STEP)
    assert meta["steps"] == HORIZON and not meta["diverged"] and tensors["segment_steps"].tolist() == [0, 25, 50]
    np.testing.assert_array_equal(tensors["obs"].numpy(), torch.cat([r["obs"] for r in sampler.records]).numpy())
    np.testing.assert_array_equal(tensors["actions"].numpy(), torch.cat([r["actions"] for r in sampler.records]).numpy())
    np.testing.assert_allclose(tensors["segment_returns"].numpy(), seg_returns, rtol=1e-9, atol=0)
    assert meta["episode_return"] == pytest.approx(metrics.episode_return, rel=1e-9, abs=0)
    assert meta["final_position_error_m"] == pytest.approx(metrics.final_position_error_m, rel=1e-9, abs=0)
    assert meta["final_rotation_error_rad"] == pytest.approx(metrics.final_rotation_error_rad, rel=1e-9, abs=0)
    # The goal mattered: without it the same episode scores the same until step 19, then not.
    _, unmoved, _, _ = in_process_episode(skill, cfg, None)
    assert np.array_equal(unmoved[:GOAL_STEP], step_rewards[:GOAL_STEP])
    assert np.all(unmoved[GOAL_STEP:] != step_rewards[GOAL_STEP:])
    assert sim.alive() and ctrl.alive()


def test_bad_goals_are_refused_counted_and_change_nothing(spawn, python, probe):
    horizon = 30
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides={"horizon": horizon},
                                 auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task=TASK))
    wait_ready(sim, ctrl)
    p = probe()
    observations = p.record("task/observation")
    rewards = p.record("task/reward")
    p.call("sim/pause", SetBool.Request(data=True))
    episode = convert.parse_episode(p.call("sim/reset", Trigger.Request()).message, "sim/reset", "")
    p.advertise("task/goal")
    dt_ns = make_task(TASK).control_dt_ns

    def goal(pos=GOAL_POS, quat=GOAL_QUAT, frame=WORLD_FRAME, stamp_ns=0):
        return convert.make_goal_pose(pos, quat, frame, stamp_ns)

    bad = [
        (goal(pos=[math.nan, 0.0, 0.0]), "task/goal: non-finite pose values (NaN/inf) in ['position.x']; goal ignored"),
        (goal(quat=[math.inf, 0.0, 0.0, 0.0]), "non-finite pose values (NaN/inf) in ['orientation.w']"),
        (goal(frame="map"), "task/goal: expected header.frame_id 'world' (the sim's world frame), got 'map'"),
        (goal(frame=""), "expected header.frame_id 'world' (the sim's world frame), got ''"),
        (goal(pos=[1.2, 0.0, 0.0]), "x = 1.2 m outside the task's goal range [0.3, 0.6] m"),
        (goal(pos=[0.4, 0.0, 0.2]), "z = 0.2 m, expected 0"),
        (goal(quat=[0.0, 1.0, 0.0, 0.0]), "expected a turn about z only"),
        (goal(stamp_ns=horizon * dt_ns), f"task/goal: would hold from step {horizon} (header.stamp "
                                         f"{horizon * dt_ns} ns, current step 0), but episode {episode} ends after "
                                         f"step {horizon - 1}; goal ignored"),
    ]
    for msg, line in bad:
        p.publish("task/goal", msg)
        assert sim.wait_for_log(line, 10.0), f"missing {line!r}:\n{sim.log()}"
    for _ in range(5):  # a burst of the same bad goal: counted, said once
        p.publish("task/goal", bad[0][0])
    p.spin_for(0.3)

    p.call("sim/pause", SetBool.Request(data=False))
    assert p.spin_until(lambda: any(REWARD.decode(m, "")[1].truncated for m in rewards), 30.0), sim.log()
    goals = observed_goals(observations, episode)
    assert sorted(goals) == list(range(horizon))
    first = goals[0]
    assert all(np.array_equal(g[0], first[0]) and np.array_equal(g[1], first[1]) for g in goals.values())
    # After the episode's end a good goal is refused too: no episode to move.
    p.publish("task/goal", goal())
    assert sim.wait_for_log("task/goal: no episode running (sim/reset starts one); goal ignored", 10.0), sim.log()

    sim.stop()  # the stats line is printed at shutdown
    log = sim.log_path.read_text()
    stats = json.loads(next(l for l in log.splitlines() if l.startswith("sim_node stats:"))[len("sim_node stats:"):])
    assert stats["goals_refused"] == len(bad) + 5 + 1 and stats["goals_applied"] == 0
    for _, line in bad:
        assert log.count(line) == 1, f"{line!r} logged {log.count(line)} times"
    assert endpoint("task/goal").fields["header.frame_id"]["value"] == WORLD_FRAME  # the schema says what the sim checks
    assert ctrl.alive()


def test_await_goal_holds_step_0_until_a_goal_is_applied_and_times_out_with_one_line(spawn, python, probe):
    """``await_goal_s`` (lockstep): the episode's first command is held until a goal is applied,
    whatever the wait; the first state goes out again for a late subscriber; with no goal the wait
    ends after ``await_goal_s`` with one line and ``goal_waits_timed_out``."""
    horizon, wait_s = 30, 2.0
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides={"horizon": horizon},
                                 auto_start=False, await_goal_s=wait_s, resend_after_s=0.2))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task=TASK))
    wait_ready(sim, ctrl)
    p = probe()
    observations = p.record("task/observation")
    rewards = p.record("task/reward")
    p.advertise("task/goal")
    dt_ns = make_task(TASK).control_dt_ns

    def steps_seen(episode):
        return [obs.step for m in observations for ep, obs in [OBSERVATION.decode(m, "")] if ep == episode]

    def ended(episode):
        return any(ep == episode and (reward.truncated or reward.success)
                   for m in rewards for ep, reward in [REWARD.decode(m, "")])

    first = convert.parse_episode(p.call("sim/reset", Trigger.Request()).message, "sim/reset", "")
    p.spin_for(1.0)  # the controller answers at once; the sim holds that answer
    seen = steps_seen(first)
    assert set(seen) == {0} and len(seen) >= 3 and not rewards, (seen, sim.log())  # resent, not stepped
    p.publish("task/goal", convert.make_goal_pose(GOAL_POS, GOAL_QUAT, WORLD_FRAME, GOAL_STEP * dt_ns))
    assert p.spin_until(lambda: ended(first), 30.0), sim.log()
    goals = observed_goals(observations, first)
    assert sorted(goals) == list(range(horizon))
    assert all(np.array_equal(goals[k][0], GOAL_POS) == (k >= GOAL_STEP) for k in goals)

    second = convert.parse_episode(p.call("sim/reset", Trigger.Request()).message, "sim/reset", "")
    p.spin_for(wait_s / 2)
    assert set(steps_seen(second)) == {0}, sim.log()
    line = (f"await_goal_s: no task/goal for episode {second} within {wait_s:g} s; episode {second} runs with "
            "its drawn goal")
    assert sim.wait_for_log(line, 10.0), sim.log()
    assert p.spin_until(lambda: ended(second), 30.0), sim.log()
    # The last observations travel on their own topic: the final reward can be taken first.
    assert p.spin_until(lambda: max(steps_seen(second)) == horizon - 1, 5.0), sorted(steps_seen(second))

    sim.stop()
    log = sim.log_path.read_text()
    stats = json.loads(next(l for l in log.splitlines() if l.startswith("sim_node stats:"))[len("sim_node stats:"):])
    assert stats["goal_waits"] == 2 and stats["goal_waits_timed_out"] == 1 and stats["goals_applied"] == 1, stats
    assert log.count(line) == 1
    assert ctrl.alive()
