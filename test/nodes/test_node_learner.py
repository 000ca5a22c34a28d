"""learner_node as a process: local rollouts with exact resume, and issue 9 tests 3 and 4, the
full loop in topic mode (sim + controller + planner + learner) for one and two stacks."""

import json

import pytest
import torch
from std_msgs.msg import UInt8MultiArray

from nodes_stack import node_cmd, wait_ready
from trpl_ros.sim.mp3_wiring import build_trainer
from trpl_ros.learning.checkpoint import load_checkpoint
from trpl_ros.learning.mp3_config import load_mp3_config
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.nodes.contract import endpoint
from trpl_ros.nodes.planner_node import payload_version
from trpl_ros.nodes.episode_record import RecordError, decode_episode

pytestmark = pytest.mark.ros

HORIZON = 20
# Box pushing, 20 steps of 20 ms replanned every 10: 2 segments per episode, 2 episodes per update.
TOPIC_OVERRIDES = [f"task.overrides={{horizon: {HORIZON}}}", "task.replan_every=10", "task.num_workers=0",
                   "trainer.samples_per_iteration=4", "algorithm.epochs=2", "algorithm.value_epochs=2",
                   "trainer.tensorboard=false", "trainer.progress_bar=false", "trainer.checkpoint_every=1"]
LOCAL_OVERRIDES = ["trainer.samples_per_iteration=4", "trainer.eval_every=0", "algorithm.epochs=5",
                   "trainer.tensorboard=false", "trainer.progress_bar=false", "trainer.checkpoint_every=1"]


def metrics_of(msgs):
    return [json.loads(m.data) for m in msgs]


def decoded(msgs):
    out = []
    for m in msgs:
        try:
            out.append(decode_episode(bytes(m.data))[1])
        except RecordError:
            pass  # the test's own garbage
    return out


@pytest.mark.timeout(120)
def test_local_rollouts_publish_each_policy_and_resume_exactly(spawn, python, probe, tmp_path, repo_root):
    config = str(repo_root / "config/experiments/mp3bb_reach.yaml")
    p = probe()
    policies = p.record("learner/policy")
    versions = lambda: [payload_version(bytes(m.data)) for m in policies]  # noqa: E731
    out = tmp_path / "run"
    # exit_min_readers=1: the probe. A learner lives about 1.5 s, and discovery here takes 0.2 to
    # 3 s: without it the learner can exit before it ever matched the probe (nothing to wait for).
    first = spawn("learner1", *node_cmd(python, "learner_node", config=config, overrides=LOCAL_OVERRIDES,
                                        out_dir=str(out), iterations=2, exit_min_readers=1))
    assert p.spin_until(lambda: first.proc.poll() is not None, 60.0), first.log()
    assert first.proc.returncode == 0 and "iteration 2/2" in first.log(), first.log()
    assert "without full delivery" not in first.log(), first.log()
    # The learner exited only after the probe acked version 2; the probe may still be dispatching.
    assert p.spin_until(lambda: 2 in versions(), 10.0), versions()
    of_first = versions()
    resumed = spawn("learner2", *node_cmd(python, "learner_node", config=config, overrides=LOCAL_OVERRIDES,
                                          out_dir=str(out), iterations=3, resume="auto", exit_min_readers=1))
    assert p.spin_until(lambda: resumed.proc.poll() is not None, 60.0), resumed.log()
    assert resumed.proc.returncode == 0 and "iteration 3/3" in resumed.log(), resumed.log()
    assert "without full delivery" not in resumed.log(), resumed.log()
    assert p.spin_until(lambda: 3 in versions(), 10.0), versions()
    of_resumed = versions()[len(of_first):]

    # The uninterrupted run in-process, as `train` runs it.
    cfg = load_mp3_config(config, LOCAL_OVERRIDES + [f"trainer.out_dir={tmp_path / 'ref'}", "trainer.iterations=3"])
    ref = build_trainer(cfg, default_callbacks=False)
    for _ in range(3):
        ref.train_iteration()
    tensors, meta = load_checkpoint(out / "checkpoints" / "latest.safetensors")
    assert meta["iteration"] == 3
    for key, value in ref.state_tensors()[0].items():
        assert torch.equal(tensors[key], value), key
    ref.close()
    # Each process publishes every version it reaches (the first 0, 1, 2; the resumed one 2, 3).
    # transient_local, depth 1: a reader that matches late gets only the latest at that time, so
    # earlier ones may be skipped, but each process's last version always arrives, in order.
    assert of_first[-1] == 2 and set(of_first) <= {0, 1, 2} and of_first == sorted(set(of_first)), of_first
    assert of_resumed[-1] == 3 and set(of_resumed) <= {2, 3} and of_resumed == sorted(set(of_resumed)), of_resumed
    last = load_skill(bytes(policies[-1].data)).policy.state_dict()
    assert all(torch.equal(v, tensors[f"policy/{k}"]) for k, v in last.items())


def stack(spawn, python, ns, seed, task_overrides, with_planner=True):
    tag = ns.strip("/")
    sim = spawn(f"sim{tag}", *node_cmd(python, "sim_node", task="box_pushing_dense", task_overrides=task_overrides,
                                      auto_start=False, __ns=ns or "/"))
    ctrl = spawn(f"ctrl{tag}", *node_cmd(python, "controller_node", task="box_pushing_dense",
                                        task_overrides=task_overrides, require_trajectory=True, __ns=ns or "/"))
    if not with_planner:
        return sim, ctrl
    planner = spawn(f"planner{tag}", *node_cmd(python, "planner_node", episodes=0, seed=seed, __ns=ns or "/"))
    return sim, ctrl, planner


def wait_for_records(p, record_msgs, final, timeout_s=10.0):
    """The probe's own copy of every record the learner had heard of when it sent ``final``
    (the probe's delivery can trail the learner's)."""
    def complete():
        got = decoded(record_msgs)
        return all(sum(r["source"] == s and r["sequence"] <= n for r in got) >= n + 1
                   for s, n in final["learner/last_sequence"].items())
    p.spin_until(complete, timeout_s)
    return decoded(record_msgs)


def assert_every_record_accounted(final, records):
    """No record lost or counted twice: per source the probe saw 0..last once each, and the
    learner put each of them in exactly one bucket."""
    last = final["learner/last_sequence"]
    for source, n in last.items():
        seqs = sorted(r["sequence"] for r in records if r["source"] == source and r["sequence"] <= n)
        assert seqs == list(range(n + 1)), (source, seqs)
    assert final["learner/episodes_lost"] == 0 and final["learner/episodes_duplicate"] == 0
    assert final["learner/episodes_before_start"] == 0 and final["learner/episodes_ahead"] == 0
    buckets = sum(final[f"learner/episodes_{k}"] for k in ("stale", "evaluation")) + final["learner/episodes_pending"]
    consumed = final["iteration"] * final["charts/episodes"]
    assert consumed + buckets == sum(n + 1 for n in last.values())
    assert final["learner/episodes_accepted"] == consumed + final["learner/episodes_pending"]


@pytest.mark.timeout(90)
def test_full_loop_in_topic_mode_advances_policy_versions_and_consumes_every_episode(
        spawn, python, probe, tmp_path, repo_root):
    config = str(repo_root / "config/experiments/mp3_box_pushing_dense.yaml")
    p = probe()
    metrics_msgs = p.record("learner/metrics")
    record_msgs = p.record("learner/episodes")
    learner = spawn("learner", *node_cmd(python, "learner_node", config=config, overrides=TOPIC_OVERRIDES,
                                         rollouts="topic", out_dir=str(tmp_path / "run"), iterations=3,
                                         on_done="stay"))
    sim, ctrl = stack(spawn, python, "", 1, {"horizon": HORIZON}, with_planner=False)
    wait_ready(learner, sim, ctrl, timeout_s=60.0)
    # Garbage bytes on the episode topic: one line, the learner stays up and counts it.
    garbage = p.node.create_publisher(UInt8MultiArray, "learner/episodes", endpoint("learner/episodes").qos.profile())
    assert p.spin_until(lambda: garbage.get_subscription_count() >= 2, 15.0)  # the learner and the probe
    garbage.publish(UInt8MultiArray(data=b"\x07not a safetensors record"))
    assert learner.wait_for_log("not an episode record", 10.0), learner.log()
    planner = spawn("planner", *node_cmd(python, "planner_node", episodes=0, seed=1))
    assert p.spin_until(lambda: any(m["iteration"] == 3 for m in metrics_of(metrics_msgs)), 60.0), \
        learner.log() + planner.log()
    assert planner.wait_for_log("policy version 3 loaded from learner/policy", 10.0), planner.log()
    p.spin_for(0.3)

    metrics = metrics_of(metrics_msgs)
    final = next(m for m in metrics if m["iteration"] == 3)
    assert [m["learner/version"] for m in metrics] == [1, 2, 3]
    assert final["learner/episodes_rejected"] == 1 and learner.log().count("not an episode record") == 1
    records = wait_for_records(p, record_msgs, final)
    assert_every_record_accounted(final, records)
    # Versions advance at the planner: its records carry 0, 1, 2, ... in sequence order.
    in_order = [r["policy_version"] for r in sorted(records, key=lambda r: r["sequence"])]
    assert in_order == sorted(in_order) and {0, 1, 2} <= set(in_order)
    for v in (1, 2, 3):
        assert f"policy version {v} loaded from learner/policy" in planner.log()
    # The checkpoint is the planner's format and the train CLI's (iteration 3).
    assert load_skill(str(tmp_path / "run/checkpoints/latest.safetensors")).meta["horizon"] == HORIZON
    assert load_checkpoint(tmp_path / "run/checkpoints/latest.safetensors")[1]["iteration"] == 3
    assert learner.alive() and sim.alive() and ctrl.alive() and planner.alive()


@pytest.mark.timeout(120)
def test_two_namespaced_stacks_feed_one_learner(spawn, python, probe, tmp_path, repo_root):
    config = str(repo_root / "config/experiments/mp3_box_pushing_dense.yaml")
    p = probe()
    metrics_msgs = p.record("learner/metrics")
    record_msgs = p.record("learner/episodes")
    learner = spawn("learner", *node_cmd(python, "learner_node", config=config, overrides=TOPIC_OVERRIDES,
                                         rollouts="topic", out_dir=str(tmp_path / "run"), iterations=50,
                                         on_done="stay"))
    nodes = [learner]
    for i, ns in enumerate(("/env0", "/env1")):
        nodes += stack(spawn, python, ns, i, {"horizon": HORIZON})  # own seeds: different episodes
    wait_ready(*nodes, timeout_s=80.0)

    def both_fed():
        got = metrics_of(metrics_msgs)
        return bool(got) and got[-1]["iteration"] >= 2 and all(
            got[-1]["learner/accepted_by_source"].get(ns, 0) > 0 for ns in ("/env0", "/env1"))

    assert p.spin_until(both_fed, 60.0), learner.log()
    p.spin_for(0.3)
    final = metrics_of(metrics_msgs)[-1]
    assert set(final["learner/last_sequence"]) == {"/env0", "/env1"}
    assert_every_record_accounted(final, wait_for_records(p, record_msgs, final))
    assert all(n.alive() for n in nodes)


@pytest.mark.timeout(60)
def test_exit_waits_for_readers_at_most_the_bound_and_says_so(spawn, python, tmp_path, repo_root):
    """exit_min_readers that never match: the learner still exits (code 0) after
    exit_delivery_timeout_s, with one warning line naming what was not delivered."""
    config = str(repo_root / "config/experiments/mp3bb_reach.yaml")
    learner = spawn("learner", *node_cmd(python, "learner_node", config=config, overrides=LOCAL_OVERRIDES,
                                         out_dir=str(tmp_path / "run"), iterations=1, exit_min_readers=3,
                                         exit_delivery_timeout_s=1.0))
    assert learner.proc.wait(45.0) == 0, learner.log()
    log = learner.log()
    assert log.count("without full delivery") == 1, log
    assert "of exit_min_readers 3 readers" in log, log
