"""learner_node with weight-space Vlearn (issue 11) on episodes from topics: records of older
policy versions are learned from (off-policy), not dropped as the on-policy learner drops them."""

import json

import pytest
import torch

from nodes_stack import node_cmd, wait_ready
from trpl_ros.learning.checkpoint import load_checkpoint
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.learning.trainers.mp3_vlearn import MP3VlearnTrainer, load_mp3_vlearn_config
from trpl_ros.nodes.learner_node import TopicEpisodes
from trpl_ros.nodes.planner_node import payload_version

pytestmark = pytest.mark.ros

HORIZON, K = 20, 10  # 2 segments per episode
EPISODES_PER_UPDATE = 2
OVERRIDES = [f"task.overrides={{horizon: {HORIZON}}}", f"task.replan_every={K}", "task.num_workers=0",
             f"trainer.samples_per_iteration={2 * EPISODES_PER_UPDATE}", "algorithm.updates_per_epoch=4",
             "algorithm.batch_size=8", "policy.hidden=[32, 32]", "value.hidden=[32, 32]",
             "trainer.tensorboard=false", "trainer.progress_bar=false", "trainer.checkpoint_every=1"]


@pytest.mark.timeout(120)
def test_topic_mode_vlearn_learns_from_episodes_of_an_old_policy_version(spawn, python, probe, tmp_path, repo_root):
    config = str(repo_root / "config/experiments/mp3_vlearn_box_pushing_dense.yaml")
    # A planner that never reloads: it runs the version-0 policy from a file for the whole test,
    # so from the learner's first update on, every record it sends is off-policy.
    cfg = load_mp3_vlearn_config(config, OVERRIDES + [f"trainer.out_dir={tmp_path / 'v0'}"])
    v0 = MP3VlearnTrainer(cfg, TopicEpisodes, default_callbacks=False)
    v0_path = v0.save(tmp_path / "v0.safetensors")
    assert load_skill(str(v0_path)).policy.trunk[1].__class__ is torch.nn.LayerNorm

    p = probe()
    metrics_msgs = p.record("learner/metrics")
    policies = p.record("learner/policy")
    learner = spawn("learner", *node_cmd(python, "learner_node", config=config, overrides=OVERRIDES,
                                         rollouts="topic", out_dir=str(tmp_path / "run"), iterations=3,
                                         on_done="stay"))
    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task="box_pushing_dense", task_overrides=overrides,
                                 auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task="box_pushing_dense", task_overrides=overrides,
                                   require_trajectory=True))
    wait_ready(learner, sim, ctrl, timeout_s=60.0)
    assert "vlearn, off-policy" in learner.log(), learner.log()
    planner = spawn("planner", *node_cmd(python, "planner_node", episodes=0, seed=3,
                                         policy_checkpoint=str(v0_path)))
    done = lambda: any(json.loads(m.data)["iteration"] == 3 for m in metrics_msgs)  # noqa: E731
    assert p.spin_until(done, 80.0), learner.log() + planner.log()
    p.spin_for(0.3)

    metrics = [json.loads(m.data) for m in metrics_msgs]
    assert [m["learner/version"] for m in metrics] == [1, 2, 3]
    final = metrics[-1]
    # Iterations 2 and 3 ran on version-0 episodes only: at least 2 x 2 off-policy records, none stale.
    assert final["learner/episodes_stale"] == 0 and final["learner/episodes_ahead"] == 0
    assert final["learner/episodes_off_policy"] >= 2 * EPISODES_PER_UPDATE
    assert final["learner/episodes_accepted"] == 3 * EPISODES_PER_UPDATE + final["learner/episodes_pending"]
    # Every consumed segment is in the replay buffer: 3 updates x 2 episodes x 2 segments.
    assert [m["buffer/size"] for m in metrics] == [4.0, 8.0, 12.0]
    assert all(isinstance(m["losses/critic"], float) for m in metrics)  # finite (non-finite -> null)
    assert "replay buffer 12" in learner.log()
    assert "policy version 0 loaded from checkpoint" in planner.log()
    # What the learner published and saved is a planner skill of version 3 (with its LayerNorm),
    # and the checkpoint resumes as a Vlearn run (agent, optimizers and the 12-row buffer).
    assert payload_version(bytes(policies[-1].data)) == 3
    published = load_skill(bytes(policies[-1].data)).policy.state_dict()
    latest = tmp_path / "run/checkpoints/latest.safetensors"
    tensors, meta = load_checkpoint(latest)
    assert meta["algorithm"] == "mp3_vlearn" and meta["iteration"] == 3
    assert all(torch.equal(v, tensors[f"policy/{k}"]) for k, v in published.items())
    resumed = MP3VlearnTrainer.from_checkpoint(latest, TopicEpisodes, default_callbacks=False)
    assert resumed.iteration == 3 and len(resumed.buffer) == 12
    assert not torch.equal(resumed.policy.mean_head.weight, v0.policy.mean_head.weight)  # it learned
    assert learner.alive() and sim.alive() and ctrl.alive() and planner.alive()
