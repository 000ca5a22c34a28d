"""Issue 21: an episode whose segment cannot be executed is the same through the nodes as
in-process.

A segment whose desired trajectory has non-finite knots (overflowing MP weights) cannot be
tracked. In-process the worker ends the episode there and gives the segment the task's
``diverged_reward``; the planner node used to publish it anyway, the controller refused it, and
the episode stalled without a record. Both now end the episode at that segment and reduce the
rewards with ``sim.returns.segment_returns``: same segments, same returns, bit for bit.

The overflow is injected where both paths take their weights, the ``SegmentSampler``: from its
second call on (the first replanning step) it returns 1.7e308 for every weight, which the
ProDMP turns into infinite velocities (a float32 policy cannot produce such weights itself).
"""

import numpy as np
import pytest
import torch

from nodes_stack import make_checkpoint, node_cmd, ros_args, wait_ready
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.nodes.episode_record import decode_episode
from trpl_ros.sim.mp3_wiring import rollout_config
from trpl_ros.sim.rollout import RolloutPool

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
TASK = "box_pushing_dense"
HORIZON = 60
SEED = 7
REPLAN = 25

OVERFLOWING_SAMPLER = '''
from trpl_ros.learning.algorithms.mp3 import SegmentSampler


class OverflowingSampler(SegmentSampler):
    """A SegmentSampler whose weights overflow from its second call on (records unchanged)."""

    def __call__(self, obs):
        weights = super().__call__(obs)
        if len(self.records) > 1:
            weights[:] = 1.7e308
        return weights
'''

PLANNER = OVERFLOWING_SAMPLER + '''
from trpl_ros.nodes import planner_node

planner_node.SegmentSampler = OverflowingSampler
raise SystemExit(planner_node.main())
'''


def test_a_segment_that_cannot_run_ends_the_episode_as_in_process(spawn, python, probe, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    cfg = make_checkpoint(ckpt, repo_root, TASK, HORIZON)
    overrides = {"horizon": HORIZON}
    scope = {}
    exec(OVERFLOWING_SAMPLER, scope)

    skill = load_skill(ckpt)
    sampler = scope["OverflowingSampler"](skill.policy, HORIZON, skill.replan_every, skill.meta["append_phase"],
                                          torch.Generator().manual_seed(SEED))
    with RolloutPool(rollout_config(cfg), num_workers=0) as pool:
        ref = pool.run(sampler, skill.mp, 1, SEED)
    assert ref.diverged[0] and 0 in ref.errors and ref.lengths[0] == REPLAN
    assert [s.step_index for s in ref.segments] == [0, REPLAN]
    assert ref.segments[-1].returns[0] == -1000.0  # box pushing's diverged_reward; no step of it ran

    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides=overrides, auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task=TASK, task_overrides=overrides,
                                   require_trajectory=True))
    p = probe()
    records = p.record("learner/episodes")
    wait_ready(sim, ctrl)
    script = tmp_path / "overflowing_planner.py"
    script.write_text(PLANNER)
    planner = spawn("planner", python, str(script),
                    *ros_args(policy_checkpoint=str(ckpt), episodes=1, seed=SEED))
    assert p.spin_until(lambda: len(records) == 1, 60.0), planner.log() + sim.log()
    tensors, meta = decode_episode(bytes(records[0].data))

    assert meta["diverged"] and not meta["success"] and meta["steps"] == ref.lengths[0]
    assert tensors["segment_steps"].tolist() == [s.step_index for s in ref.segments]
    np.testing.assert_array_equal(tensors["segment_returns"].numpy(), np.array([s.returns[0] for s in ref.segments]))
    assert meta["episode_return"] == ref.returns[0]
    np.testing.assert_array_equal(tensors["obs"].numpy(), torch.cat([r["obs"] for r in sampler.records]).numpy())
    np.testing.assert_array_equal(tensors["actions"].numpy(), torch.cat([r["actions"] for r in sampler.records]).numpy())
    assert planner.wait_for_log("cannot be executed", 5.0)
    assert sim.alive() and ctrl.alive()
