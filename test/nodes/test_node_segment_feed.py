"""sim_node ``planner_feed: segment`` (issue 16 item 5): a composed lockstep sim tells the planner
only what it needs, the state and observation where it waits for a segment and the rewards of
each segment in one ``task/rewards``, and the episode stays the in-process one to the last bit."""

import json

import numpy as np
import pytest
import torch
from std_srvs.srv import Trigger

from nodes_stack import make_checkpoint, node_cmd, wait_ready
from trpl_ros.learning.algorithms.mp3 import SegmentSampler
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.nodes.episode_record import decode_episode
from trpl_ros.nodes.task_codec import OBSERVATION, REWARDS
from trpl_ros.sim.mp3_wiring import rollout_config
from trpl_ros.sim.rollout import RolloutPool

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
TASK = "box_pushing_dense"
HORIZON = 60
SEED = 7
DT_NS = 20_000_000  # box pushing's control step, 0.02 s


@pytest.mark.parametrize("diagnostics, executor", [(False, "single"), (False, "events"), (True, "single")],
                         ids=["stretches", "stretches_events", "step_by_step"])
def test_a_segment_fed_composed_episode_equals_the_in_process_rollout(spawn, python, probe, tmp_path, repo_root,
                                                                      diagnostics, executor):
    # Without per-step diagnostics the sim runs each segment as one stretch (advance_tracking +
    # one score); with them step by step. Both must give the in-process episode, and so must the
    # events executor the training stacks run the sim with (cli/demo_train.py).
    ckpt = tmp_path / "policy.safetensors"
    cfg = make_checkpoint(ckpt, repo_root, TASK, HORIZON)
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides={"horizon": HORIZON}, auto_start=False,
                                 control="composed", require_trajectory=True, planner_feed="segment",
                                 publish_diagnostics=diagnostics, log_episodes=diagnostics, executor=executor))
    p = probe()
    records = p.record("learner/episodes")
    got = {name: p.record(name) for name in ("joint_states", "task/observation", "task/reward", "task/rewards")}
    wait_ready(sim)
    p.wait_publishers(*got)
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1, seed=SEED,
                                         log_episodes=diagnostics))
    assert p.spin_until(lambda: len(records) == 1, 60.0), planner.log() + sim.log()
    tensors, meta = decode_episode(bytes(records[0].data))

    skill = load_skill(ckpt)
    sampler = SegmentSampler(skill.policy, HORIZON, skill.replan_every, skill.meta["append_phase"],
                             torch.Generator().manual_seed(SEED))
    with RolloutPool(rollout_config(cfg), num_workers=0) as pool:
        ref = pool.run(sampler, skill.mp, 1, SEED)

    assert meta["steps"] == HORIZON and not meta["diverged"]
    assert tensors["segment_steps"].tolist() == [s.step_index for s in ref.segments] == [0, 25, 50]
    np.testing.assert_array_equal(tensors["obs"].numpy(), torch.cat([r["obs"] for r in sampler.records]).numpy())
    np.testing.assert_array_equal(tensors["segment_returns"].numpy(), np.array([s.returns[0] for s in ref.segments]))
    assert meta["episode_return"] == ref.returns[0]
    assert meta["final_position_error_m"] == ref.final_position_error_m[0]

    # What crossed the topics: the states and observations of the three replanning steps only,
    # three reward messages of 25, 25 and 10 steps (the last with the final errors), no task/reward.
    p.spin_for(0.3)
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got["joint_states"]] == \
        [k * DT_NS for k in (0, 25, 50)]
    assert [OBSERVATION.decode(m, "")[1].step for m in got["task/observation"]] == [0, 25, 50]
    batches = [REWARDS.decode(m, "")[1] for m in got["task/rewards"]]
    assert [[r.step for r in b] for b in batches] == [list(range(0, 25)), list(range(25, 50)), list(range(50, 60))]
    assert [r.ends_episode for b in batches for r in b] == [False] * 59 + [True]
    assert batches[-1][-1].final_position_error_m == meta["final_position_error_m"]
    assert sum(r.reward for b in batches for r in b) == pytest.approx(meta["episode_return"], rel=1e-12, abs=0)
    assert got["task/reward"] == []
    assert planner.wait_for_log("all 1 episodes done", 10.0) and sim.alive()
    reply = p.call("/sim_node/stats", Trigger.Request(), srv_type=Trigger)
    stats = json.loads(reply.message)
    assert stats["steps"] == HORIZON and stats["stretches"] == (0 if diagnostics else 3), stats
    # log_episodes (off with the stretches here, as in training stacks): the per-episode lines only.
    assert ("episode 0 over after 60 steps" in sim.log()) == diagnostics, sim.log()
    assert ("episode 0 (sim episode 0) done: return" in planner.log()) == diagnostics, planner.log()


def test_segment_feed_without_a_composed_lockstep_tracker_is_one_error_line(spawn, python):
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, planner_feed="segment"))
    assert sim.proc.wait(timeout=30) == 2
    assert "planner_feed: segment needs control: composed, mode: lockstep and require_trajectory: true" in sim.log()
    assert "Traceback" not in sim.log()
