"""Issue 15 item 4b: an MP3 replanning skill scored through sim_node + controller_node +
planner_node in lockstep, the goal switch delivered on ``task/goal`` by goal_switch_node (a
separate process) for step 20, not by the sim's own task (``evaluate_goal_switch_skill``).

The always-on test runs 2 episodes of an untrained skill and checks the delivery path: every
observation before step 20 shows the old goal, every one from step 20 the new one, both equal to
what box_pushing_goal_switch draws in-process for the reset seed [seed, i] (so the topic path and
the built-in switch are comparable), the planner replans at 0, 25, 50, 75 (so the first plan
that sees the new goal is the one at 25), and the in-process replay with the built-in switch
reproduces the node episode (return and joint positions, 1e-9: the project's central tolerance).

The shipped-skill test needs the trained skill at ``SHIPPED_SKILL``; it is skipped until that
file exists.
"""

import json

import numpy as np
import pytest

from nodes_stack import make_checkpoint
from trpl_ros.cli.goal_switch_eval import SHIPPED_SKILL, evaluate_goal_switch_skill
from trpl_ros.sim.tasks import make_task

pytestmark = [pytest.mark.ros]
TASK = "box_pushing_goal_switch"
SEED = 1000
SWITCH_STEP = 20
GOAL = slice(21, 28)  # goal position [3] and quaternion [4] in a box-pushing observation


def _goal_node_stats(run_dir):
    log = (run_dir / "logs" / "goal_switch_node.log").read_text()
    line = next(l for l in log.splitlines() if l.startswith("goal_switch_node stats:"))
    return json.loads(line[len("goal_switch_node stats:"):])


@pytest.mark.timeout(180)
def test_untrained_skill_sees_the_topic_goal_from_step_20_as_the_built_in_switch_draws_it(
        ros_env, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    make_checkpoint(ckpt, repo_root, TASK, horizon=100, samples_per_iteration=8)
    result = evaluate_goal_switch_skill(ckpt, episodes=2, run_dir=tmp_path / "run", seed=SEED, timeout_s=150)

    task = make_task(TASK, horizon=100)
    assert task.switch_step == SWITCH_STEP
    assert [e["episode"] for e in result.episodes] == [2, 3]
    for e, trace in zip(result.episodes, result.traces):
        assert e["steps"] == 100 and trace.steps == 100, e
        _, schedule = task.draw_episode(np.random.default_rng([SEED, trace.index]))
        old, new = (np.concatenate([g.pos, g.quat]) for g in schedule.goals)
        assert not np.array_equal(old, new)
        seen = trace.observations[:, GOAL]
        np.testing.assert_array_equal(seen[:SWITCH_STEP], np.broadcast_to(old, (SWITCH_STEP, 7)))
        np.testing.assert_array_equal(seen[SWITCH_STEP:], np.broadcast_to(new, (100 - SWITCH_STEP, 7)))
        assert e["switch_steps"] == [SWITCH_STEP] and e["goals_as_drawn"], e
        starts = [int(seg[0][0]) // trace.control_dt_ns for seg in trace.segments]
        assert starts == [0, 25, 50, 75]
    assert result.replay_max_difference <= 1e-9
    assert result.success_rate == np.mean([e["success"] for e in result.episodes])
    stats = _goal_node_stats(result.run_dir)  # the warm-up episodes got their goals too
    assert stats["goals_published"] == 4 and stats["on_time"] == 4 and stats["late"] == 0, stats
    params = (result.run_dir / "eval_nodes.yaml").read_text()
    assert "task: box_pushing_dense" in params  # the sim has no switch of its own


@pytest.mark.timeout(600)
@pytest.mark.skipif(not SHIPPED_SKILL.is_file(),
                    reason=f"no shipped goal-switch skill at {SHIPPED_SKILL.relative_to(SHIPPED_SKILL.parents[2])} "
                           "(added once MP3 training on box_pushing_goal_switch reaches it)")
def test_shipped_skill_solves_the_goal_switch_delivered_over_the_topic(ros_env, tmp_path):
    result = evaluate_goal_switch_skill(SHIPPED_SKILL, episodes=20, run_dir=tmp_path / "run", seed=SEED,
                                        timeout_s=540)
    assert len(result.episodes) == 20
    assert all(e["switch_steps"] == [SWITCH_STEP] and e["goals_as_drawn"] for e in result.episodes), result.episodes
    assert result.success_rate >= 0.7, result.episodes
