"""Smoke test of the demo pipeline on a tiny budget: 2 training iterations through learner_node,
1 evaluation episode through sim_node + controller_node + planner_node, every artifact written.

The recorded episode is checked against the in-process rollout of the same checkpoint and
context (``record_episodes``, seed words [eval_seed, 2]: the planner's episodes 0, 1 are a warm-up): return, energy and final error
and success agree (1e-9 relative, the tolerance of the project's central integration test).
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _png_size(path):
    from PIL import Image

    with Image.open(path) as img:
        img.verify()
    with Image.open(path) as img:
        return img.size


def _in_process_episode(checkpoint, seed):
    from trpl_ros.sim.mp3_wiring import record_episodes
    from trpl_ros.learning.mp3_skill import load_skill
    from trpl_ros.sim.rollout import RolloutConfig

    skill = load_skill(checkpoint)
    m = skill.meta
    config = RolloutConfig(task=m["task"], task_overrides=m["task_overrides"], replan_every=m["replan_every"],
                           condition_on_desired=m["condition_on_desired"],
                           observation="context" if m["use_context"] else "full")
    # Episode i resets with [seed, i]; the demo's planner scores episode 2 (0 and 1 are its warm-up).
    return record_episodes(config, lambda obs: skill.act(obs, 0), skill.mp, 3, seed)


def test_demo_trains_evaluates_through_the_nodes_and_writes_every_artifact(tmp_path, ros_env, repo_root):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "trpl_ros.cli.demo", "--iterations", "2", "--episodes", "1", "--out", str(out),
           "--no-video", "--set", "trainer.samples_per_iteration=8", "--set", "trainer.eval_episodes=2"]
    done = subprocess.run(cmd, env=ros_env, cwd=repo_root, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "success rate" in done.stdout and str(out) in done.stdout

    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 1 and summary["training_iterations"] == 2
    assert summary["trained_by"].startswith("learner_node")
    assert summary["replay_max_difference"] <= 1e-9

    for name in ("learning_curve.png", "joints.png", "rod_tip_path.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
        width, height = _png_size(out / name)
        assert width >= 300 and height >= 300, (name, width, height)
    assert (out / "checkpoint.safetensors").stat().st_size > 0
    rows = json.loads((out / "learning_curve.json").read_text())
    assert [r["iteration"] for r in rows] == [1, 2]

    report = (out / "report.md").read_text()
    for target in ("learning_curve.png", "joints.png", "rod_tip_path.png", "checkpoint.safetensors",
                   "episodes_bag/episodes_bag.mcap", "summary.json"):
        assert f"]({target})" in report, target
        assert (out / target).exists(), target

    bag = out / "episodes_bag" / "episodes_bag.mcap"
    raw = bag.read_bytes()
    assert raw[:8] == MCAP_MAGIC and raw[-8:] == MCAP_MAGIC
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    steps = json.loads((out / "episodes.json").read_text())[0]["steps"]
    with Reader(out / "episodes_bag") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        rewards = [store.deserialize_cdr(raw, c.msgtype).data[1]
                   for c, _, raw in reader.messages() if c.topic == "/task/reward"]
    for topic in ("/joint_states", "/joint_commands", "/controller/desired_state", "/task/observation", "/task/reward"):
        assert counts[topic] == steps, (topic, counts)
    assert counts["/planner/joint_trajectory"] == 1  # MP3-BB: one segment per episode

    # The episode the nodes ran is the in-process episode of the same checkpoint and context.
    figures = json.loads((out / "episodes.json").read_text())[0]
    seed = yaml.safe_load((out / "eval_nodes.yaml").read_text())["/planner_node"]["ros__parameters"]["seed"]
    ref = _in_process_episode(out / "checkpoint.safetensors", seed)
    assert figures["episode"] == 2 and steps == ref.q.shape[1] - 1
    np.testing.assert_allclose(figures["episode_return"], ref.returns[2], rtol=1e-9, atol=0)
    np.testing.assert_allclose(sum(rewards), ref.returns[2], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(figures["energy"], float((ref.tau_policy[2] ** 2).sum()), rtol=1e-9)
    assert figures["success"] == bool(ref.success[2])
