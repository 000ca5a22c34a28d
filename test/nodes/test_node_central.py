"""Issue 9 test 2, the central test: one box-pushing MP3 episode through sim_node +
controller_node + planner_node in lockstep equals the in-process rollout of the same episode,
for the dense task and for the goal-switch task (issue 15: the built-in switch at 20 % of the
episode is the same ``PandaSim.set_goal`` event in both paths, and the replanning policy sees the
new goal at its next replanning step).

Both paths run the same functions on the same float64 values (times as integer ns, the same
seeded generators, the same reductions), so the tolerance is 1e-9 relative; in practice the
numbers are bit-identical.
"""

import numpy as np
import pytest
import torch

from nodes_stack import make_checkpoint, node_cmd, wait_ready
from trpl_ros.sim.mp3_wiring import rollout_config
from trpl_ros.learning.algorithms.mp3 import SegmentSampler
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.nodes.episode_record import decode_episode
from trpl_ros.sim.rollout import RolloutPool

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
HORIZON = 60
SEED = 7
GOAL = slice(21, 24)  # goal position in a box-pushing observation (q, qd, box pos, box quat, goal ...)


@pytest.mark.parametrize("task", ["box_pushing_dense", "box_pushing_goal_switch"])
def test_lockstep_episode_through_the_nodes_equals_the_in_process_rollout(spawn, python, probe, tmp_path, repo_root,
                                                                          task):
    ckpt = tmp_path / "policy.safetensors"
    cfg = make_checkpoint(ckpt, repo_root, task, HORIZON)
    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task=task, task_overrides=overrides, auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task=task, task_overrides=overrides,
                                   require_trajectory=True))
    p = probe()
    records = p.record("learner/episodes")
    wait_ready(sim, ctrl)
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1, seed=SEED))
    assert p.spin_until(lambda: len(records) == 1, 60.0), planner.log() + sim.log()
    tensors, meta = decode_episode(bytes(records[0].data))

    # The same episode in-process: same checkpoint, same seeds, the training rollout path.
    skill = load_skill(ckpt)
    sampler = SegmentSampler(skill.policy, HORIZON, skill.replan_every, skill.meta["append_phase"],
                             torch.Generator().manual_seed(SEED))
    with RolloutPool(rollout_config(cfg), num_workers=0) as pool:
        ref = pool.run(sampler, skill.mp, 1, SEED)

    assert meta["steps"] == HORIZON and not meta["diverged"]
    assert [s.step_index for s in ref.segments] == tensors["segment_steps"].tolist() == [0, 25, 50]
    np.testing.assert_array_equal(tensors["obs"].numpy(), torch.cat([r["obs"] for r in sampler.records]).numpy())
    np.testing.assert_array_equal(tensors["actions"].numpy(), np.concatenate([r["actions"] for r in
                                                                              [rec for rec in sampler.records]]))
    np.testing.assert_allclose(tensors["segment_returns"].numpy(),
                               np.array([s.returns[0] for s in ref.segments]), rtol=1e-9, atol=0)
    assert meta["episode_return"] == pytest.approx(ref.returns[0], rel=1e-9, abs=0)
    assert meta["final_position_error_m"] == pytest.approx(ref.final_position_error_m[0], rel=1e-9, abs=0)
    assert meta["final_rotation_error_rad"] == pytest.approx(ref.final_rotation_error_rad[0], rel=1e-9, abs=0)
    # The sampled weights moved the arm: the episode is not a trivial hold.
    assert np.abs(tensors["actions"].numpy()).max() > 0.1
    goals = tensors["obs"].numpy()[:, GOAL]
    if task == "box_pushing_goal_switch":  # switch at step 12: the replanning at 25 sees the new goal
        assert not np.array_equal(goals[0], goals[1]) and np.array_equal(goals[1], goals[2])
    else:
        assert np.array_equal(goals[0], goals[1]) and np.array_equal(goals[1], goals[2])
    assert planner.wait_for_log("all 1 episodes done", 10.0)
    assert sim.alive() and ctrl.alive()
