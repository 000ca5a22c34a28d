"""Score an MP3 goal-switch skill through the node suite, the switch arriving over ``task/goal``.

    python -m trpl_ros.cli.goal_switch_eval CHECKPOINT [--episodes 20] [--seed 1000] [--out DIR]

``evaluate_goal_switch_skill`` runs sim_node (the base task, ``box_pushing_dense``: no switch of
its own), controller_node and planner_node in lockstep (deterministic planner, the demo's
evaluation path ``trpl_ros.cli.demo_nodes.evaluate_through_nodes``), plus goal_switch_node, a separate
process that publishes the skill task's switch on ``task/goal`` for step 20 of every episode,
drawn exactly as the built-in switch of ``box_pushing_goal_switch`` draws it for the same reset
seed. The success rate is the sim's success flag at each episode's last step (the new goal).

Every episode is checked three ways: the observed goal changes at the switch step only
(``switch_steps == [20]``), the old and new goals are those ``box_pushing_goal_switch`` draws
in-process for the seed words [seed, i] (``goals_as_drawn``), and replaying the recorded torques
in-process on ``box_pushing_goal_switch`` (its built-in switch) gives the node's return and joint
positions (``replay_max_difference``, 0 when the topic path equals the built-in switch).

Outside ``scripts/ros_sandbox.sh`` the command re-executes itself inside it; the function itself
expects to be called inside (the tests are).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from trpl_ros.cli.demo_nodes import REPO_ROOT, WARMUP_EPISODES, evaluate_through_nodes

SHIPPED_SKILL = Path(__file__).resolve().parents[1] / "skills" / "mp3_box_pushing_goal_switch.safetensors"
"""Where the shipped MP3 replanning skill for ``box_pushing_goal_switch`` lives (when it exists)."""


@dataclasses.dataclass(frozen=True)
class GoalSwitchEvaluation:
    """What ``evaluate_goal_switch_skill`` measured.

    Attributes
    ----------
    success_rate : float
        Successful episodes / episodes (the sim's flag against the goal in force at the end).
    episodes : list of dict
        Per episode: ``episode`` (planner index i, reset seed [seed, i]), ``success``,
        ``episode_return``, ``steps``, ``final_position_error_m``, ``final_rotation_error_rad``,
        ``switch_steps`` (steps at which the observed goal changed), ``goals_as_drawn``.
    replay_max_difference : float
        Largest difference between the node episodes and their in-process replay on the skill's
        task with its built-in switch (return relative; joint positions rad).
    traces : list of EpisodeTrace
        The recorded episodes (``trpl_ros.cli.recording``).
    wall_s : float
        Wall time of the node run, s.
    run_dir : Path
        Parameters (``eval_nodes.yaml``) and node logs (``logs/``).
    """

    success_rate: float
    episodes: list
    replay_max_difference: float
    traces: list
    wall_s: float
    run_dir: Path

    @property
    def switch_steps(self) -> list:
        return [e["switch_steps"] for e in self.episodes]


def evaluate_goal_switch_skill(checkpoint: str | Path, episodes: int = 20, run_dir: str | Path | None = None,
                               seed: int = 1000, timeout_s: float = 900.0) -> GoalSwitchEvaluation:
    """Run ``episodes`` scored episodes of an MP3 goal-switch skill through the nodes in lockstep,
    the new goal delivered on ``task/goal`` by goal_switch_node (a separate process) for the
    task's switch step (20 of 100). The planner's two warm-up episodes come first (unscored).

    Parameters
    ----------
    checkpoint : path of an MP3 checkpoint whose skill task is ``box_pushing_goal_switch``
    episodes : scored episodes; episode i resets with seed words [seed, i], i = 2 .. episodes + 1
    run_dir : where parameters and node logs go (a temporary folder when None)
    seed : the evaluation seed (the demo's ``eval_seed``)
    timeout_s : for the whole node run
    """
    import rclpy

    from trpl_ros.cli import artifacts as art
    from trpl_ros.learning.checkpoint import read_meta
    from trpl_ros.sim.tasks import make_task

    checkpoint = Path(checkpoint).resolve()
    skill = read_meta(checkpoint)["skill"]
    task = make_task(skill["task"], **skill["task_overrides"])
    if not getattr(task, "goal_switch", False):
        raise ValueError(f"checkpoint: the skill's task is {task.name!r}; expected a goal-switching task "
                         "(box_pushing_goal_switch)")
    run_dir = Path(run_dir) if run_dir is not None else Path(tempfile.mkdtemp(prefix="goal_switch_eval-"))
    run_dir.mkdir(parents=True, exist_ok=True)
    owns_context = not rclpy.ok()
    if owns_context:
        rclpy.init(args=[])
    try:
        traces, wall_s = evaluate_through_nodes(checkpoint, ["/"], [int(episodes)], int(seed), run_dir, timeout_s,
                                                goal_from_topic=True)
    finally:
        if owns_context:
            rclpy.try_shutdown()
    rows, mismatch = [], 0.0
    for trace in traces["/"]:
        replay = art.replay_final_state(task, trace, seed)
        check = art.goal_switch_check(task, trace, seed)
        mismatch = max(mismatch, abs(replay["episode_return"] - trace.episode_return)
                       / max(1.0, abs(trace.episode_return)), replay["max_abs_q_diff_rad"])
        rows.append({"episode": trace.index, "success": bool(trace.success), "episode_return": trace.episode_return,
                     "steps": trace.steps, "final_position_error_m": replay["final_position_error_m"],
                     "final_rotation_error_rad": replay["final_rotation_error_rad"],
                     "switch_steps": check["switch_steps"], "goals_as_drawn": check["goals_as_drawn"]})
    rate = float(np.mean([r["success"] for r in rows])) if rows else float("nan")
    return GoalSwitchEvaluation(rate, rows, mismatch, traces["/"], wall_s, run_dir)


def _main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(prog="goal_switch_eval", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--out", type=Path, help="parameters and node logs (default: a temporary folder)")
    args = ap.parse_args(argv)
    if os.environ.get("TRPL_IN_SANDBOX") != "1":
        return subprocess.call([str(REPO_ROOT / "scripts" / "ros_sandbox.sh"), sys.executable, "-m",
                                "trpl_ros.cli.goal_switch_eval", *argv])
    t0 = time.perf_counter()
    try:
        result = evaluate_goal_switch_skill(args.checkpoint, args.episodes, args.out, args.seed)
    except (ValueError, RuntimeError) as err:
        print(f"goal_switch_eval: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps({"checkpoint": str(args.checkpoint), "episodes": len(result.episodes),
                      "warmup_episodes": WARMUP_EPISODES, "success_rate": result.success_rate,
                      "switch_steps": sorted({tuple(s) for s in result.switch_steps}),
                      "goals_as_drawn": sum(e["goals_as_drawn"] for e in result.episodes),
                      "replay_max_difference": result.replay_max_difference,
                      "node_wall_s": round(result.wall_s, 1), "wall_s": round(time.perf_counter() - t0, 1),
                      "run_dir": str(result.run_dir)}))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
