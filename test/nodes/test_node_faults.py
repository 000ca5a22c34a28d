"""Fault injection at the topic level (issue 20, item 2): ``kill -9`` of a node mid-episode.

Each test prints its figure (``FIGURE ...``; run with ``-s`` to see it)."""

from __future__ import annotations

import time

import pytest
from std_srvs.srv import SetBool, Trigger

from nodes_stack import make_checkpoint, node_cmd, wait_ready
from trpl_ros.nodes import convert
from trpl_ros.nodes.contract import joint_names
from trpl_ros.nodes.episode_record import decode_episode
from trpl_ros.sim.tasks import make_task

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

TASK = "box_pushing_dense"
HORIZON = 60          # 3 segments of 25, 25, 10 steps
STALL_S = 2.0
SEED = 5


def _step_until(p, sim, k_target, timeout_s=30.0):
    """With the sim paused, advance it one step at a time (sim/step) until step ``k_target``."""
    deadline = time.monotonic() + timeout_s
    k = 0
    while k < k_target:
        assert time.monotonic() < deadline, sim.log()
        reply = p.call("sim/step", Trigger.Request())
        if reply.success:
            k += 1
        else:
            p.spin_for(0.02)  # no command for the current state yet
    return k


def test_planner_killed_mid_episode_ends_it_unscored_and_a_new_planner_runs_the_next(
        spawn, python, probe, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    make_checkpoint(ckpt, repo_root, TASK, HORIZON)
    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides=overrides, auto_start=False,
                                 stall_s=STALL_S))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task=TASK, task_overrides=overrides,
                                   require_trajectory=True))
    p = probe()
    records = p.record("learner/episodes")
    states = p.record("joint_states")
    wait_ready(sim, ctrl)
    p.call("sim/pause", SetBool.Request(data=True))
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=2, seed=SEED))
    wait_ready(planner)
    _step_until(p, sim, 10)  # mid-episode: inside the first segment, the second not yet planned
    planner.proc.kill()
    planner.proc.wait()
    t_kill = time.monotonic()
    p.call("sim/pause", SetBool.Request(data=False))  # runs on to step 25, where a new segment is due
    assert sim.wait_for_log("stalled", STALL_S + 10.0), sim.log()
    t_ended = time.monotonic()
    assert "episode 0 stalled: no joint_commands for step 25" in sim.log(), sim.log()
    assert "episode 0 over" not in sim.log()
    p.spin_for(1.0)
    assert records == []  # no partial record of the killed planner's episode
    last = convert.read_joint_state(states[-1], "joint_states", joint_names())
    assert (last.episode, last.stamp_ns // make_task(TASK).control_dt_ns) == (0, 25)

    t_restart = time.monotonic()
    planner2 = spawn("planner2", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1,
                                           seed=SEED))
    assert p.spin_until(lambda: len(records) == 1, 60.0), planner2.log() + sim.log()
    t_done = time.monotonic()
    _, meta = decode_episode(bytes(records[0].data))
    assert meta["steps"] == HORIZON and not meta["diverged"]
    assert "episode 1 over after 60 steps" in sim.log(), sim.log()
    assert sim.alive() and ctrl.alive()
    print(f"\nFIGURE planner kill -9: episode ended {t_ended - t_kill:.2f} s after the kill "
          f"(stall_s {STALL_S}); restarted planner's episode record {t_done - t_restart:.2f} s after its start")
