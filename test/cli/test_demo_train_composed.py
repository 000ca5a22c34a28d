"""Training through composed stacks (issue 16 item 5): learner_node in topic mode, each stack a
sim_node with the control law in its loop plus a planner_node, no controller_node."""

import csv
import json
import subprocess
import sys

import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.timeout(150)]


def test_the_demo_trains_from_composed_stacks_and_the_learner_counts_their_episodes(tmp_path, ros_env, repo_root):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "trpl_ros.cli.demo", "--iterations", "2", "--episodes", "1", "--out", str(out),
           "--no-video", "--train-rollouts", "topic", "--train-control", "composed",
           "--set", "trainer.samples_per_iteration=8", "--set", "trainer.eval_episodes=2"]
    done = subprocess.run(cmd, env=ros_env, cwd=repo_root, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]

    summary = json.loads((out / "summary.json").read_text())
    assert summary["trained_by"] == "learner_node (topic rollouts, 1 composed stacks)"
    assert summary["training_iterations"] == 2
    # The training stack: a composed sim waiting for the planner's segments, no controller_node.
    params = yaml.safe_load((out / "train_nodes.yaml").read_text())
    assert sorted(params) == ["/learner_node", "/planner_node", "/sim_node"]
    sim = params["/sim_node"]["ros__parameters"]
    assert sim["control"] == "composed" and sim["require_trajectory"] is True and sim["mode"] == "lockstep"
    assert sim["planner_feed"] == "segment"  # the planner hears once per segment
    assert sim["executor"] == "events"  # the faster executor (bit-identical: test_node_segment_feed)
    # Every episode of both iterations came over /learner/episodes: reach has one 150-step segment
    # per episode, 8 per iteration.
    with open(out / "train" / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert [int(float(r["env_steps"])) for r in rows] == [8 * 150, 16 * 150]
    learner_log = (out / "logs" / "learner_node.log").read_text()
    assert "rollouts topic" in learner_log and "episodes accepted" in learner_log
