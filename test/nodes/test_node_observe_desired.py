"""A replanning skill that observes its conditioning state (``task.observe_desired``, issue 15):
planner_node must build the policy input the in-process rollout built, [obs, q_b, qd_b, phase],
so one lockstep episode through sim_node + controller_node + planner_node equals the in-process
rollout of the same episode (as in test_node_central.py, 1e-9 relative)."""

import numpy as np
import pytest
import torch

from nodes_stack import node_cmd, wait_ready
from trpl_ros.sim.mp3_wiring import rollout_config
from trpl_ros.learning.algorithms.mp3 import SegmentSampler
from trpl_ros.learning.mp3_config import load_mp3_config
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.learning.trainers.mp3 import MP3Trainer
from trpl_ros.nodes.episode_record import decode_episode
from trpl_ros.sim.rollout import RolloutPool

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
HORIZON = 60
SEED = 11


def test_planner_appends_the_conditioning_state_as_the_rollout_does(spawn, python, probe, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    cfg = load_mp3_config(repo_root / "config/experiments/mp3_box_pushing_dense.yaml", [
        "task.num_workers=0", f"task.overrides={{horizon: {HORIZON}}}", "task.observe_desired=true",
        "trainer.tensorboard=false", "trainer.progress_bar=false", f"trainer.out_dir={tmp_path}", "seed=5",
        "trainer.samples_per_iteration=6"])
    trainer = MP3Trainer(cfg, lambda c: RolloutPool(rollout_config(c), num_workers=0), default_callbacks=False)
    try:
        trainer.save(ckpt)
        task_obs_dim = trainer.rollouts.task.obs_dim
    finally:
        trainer.close()
    skill = load_skill(ckpt)
    assert skill.meta["observe_desired"] and skill.policy.obs_dim == task_obs_dim + 14 + 1

    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task="box_pushing_dense", task_overrides=overrides,
                                 auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task="box_pushing_dense", task_overrides=overrides,
                                   require_trajectory=True))
    p = probe()
    records = p.record("learner/episodes")
    wait_ready(sim, ctrl)
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1, seed=SEED))
    assert p.spin_until(lambda: len(records) == 1, 60.0), planner.log() + sim.log()
    tensors, meta = decode_episode(bytes(records[0].data))

    sampler = SegmentSampler(skill.policy, HORIZON, skill.replan_every, skill.meta["append_phase"],
                             torch.Generator().manual_seed(SEED))
    with RolloutPool(rollout_config(cfg), num_workers=0) as pool:
        ref = pool.run(sampler, skill.mp, 1, SEED)
    inputs = torch.cat([r["obs"] for r in sampler.records]).numpy()
    # the desired state the 2nd and 3rd segments start from is in the input, and it is not the
    # measured one (which sits at the start of each task observation's joint block)
    q_b = inputs[1:, task_obs_dim:task_obs_dim + 7]
    assert np.abs(q_b - inputs[1:, :7]).max() > 1e-4
    np.testing.assert_array_equal(tensors["obs"].numpy(), inputs)
    np.testing.assert_array_equal(tensors["actions"].numpy(), torch.cat([r["actions"] for r in sampler.records]).numpy())
    np.testing.assert_allclose(tensors["segment_returns"].numpy(), np.array([s.returns[0] for s in ref.segments]),
                               rtol=1e-9, atol=0)
    assert meta["episode_return"] == pytest.approx(ref.returns[0], rel=1e-9, abs=0)
    assert planner.wait_for_log("all 1 episodes done", 10.0)
