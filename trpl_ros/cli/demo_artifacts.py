"""The demo's artifacts: learning curve, joint and rod-tip figures, top views, the MuJoCo GIF,
the rosbag2 bag and the per-episode table (step 3 of ``trpl_ros.cli.demo``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from trpl_ros.cli.demo_nodes import REPO_ROOT, TOPIC_GOAL_BASE_TASK



SHOWN_EPISODES = 4
"""Box pushing: top views of the first this many evaluation episodes."""


def write_artifacts(run_dir: Path, checkpoint: Path, traces: dict, rows: list[dict], eval_seed: int,
                    namespaces: list[str], video: bool, notes: list[str], goal_from_topic: bool = False) -> dict:
    """Figures, bag, video, per-episode table; returns the summary figures."""
    from trpl_ros.cli import artifacts as art
    from trpl_ros.cli.recording import write_bag
    from trpl_ros.learning.checkpoint import read_meta
    from trpl_ros.robot.kinematics import load_pinocchio_model
    from trpl_ros.sim.tasks import make_task

    skill = read_meta(checkpoint)["skill"]
    task = make_task(skill["task"], **skill["task_overrides"])
    boxed = task.name.startswith("box_pushing")
    pin_model = load_pinocchio_model()
    figures, flat, tips, goals, finals, boxes = [], [], [], [], [], []
    mismatch = 0.0
    for s, ns in enumerate(namespaces):
        for trace in traces[ns]:
            # The skill's task: for a goal switch over task/goal this replays the built-in switch,
            # so a difference here would show a published goal other than the built-in one.
            replay = art.replay_final_state(task, trace, eval_seed + s)
            check = art.goal_switch_check(task, trace, eval_seed + s)
            mismatch = max(mismatch, abs(replay["episode_return"] - trace.episode_return)
                           / max(1.0, abs(trace.episode_return)), replay["max_abs_q_diff_rad"])
            q_all = np.vstack([trace.q, replay["final_q"][None]])
            tips.append(art.rod_tip_path(pin_model, q_all))
            goals.append(art.goal_positions(task.name, trace.observations))
            boxes.append(np.vstack([art.box_poses(trace.observations), replay["final_box_pose"][None]])
                         if boxed else None)
            finals.append(q_all)
            flat.append(trace)
            figures.append({"stack": ns, "episode": trace.index, "success": trace.success, "diverged": trace.diverged,
                            "episode_return": trace.episode_return, "energy": art.policy_energy(pin_model, trace),
                            "final_position_error_m": replay["final_position_error_m"],
                            "final_rotation_error_rad": replay["final_rotation_error_rad"], "steps": trace.steps,
                            "goal_switch_steps": check["switch_steps"], "goals_as_drawn": check["goals_as_drawn"]})
    k = skill.get("replan_every")
    method = "MP3-BB" if k is None else f"MP3 (replanning every {k} steps)"
    summary = {"method": method, "task": task.name, **art.summarize(figures), "stacks": len(namespaces)}
    switching = bool(getattr(task, "goal_switch", False))
    if switching:
        on_time = sum(f["goals_as_drawn"] for f in figures)
        summary["goal_switch"] = (f"task/goal from goal_switch_node (a separate process), for step {task.switch_step}"
                                  if goal_from_topic else f"built into the sim's task (step {task.switch_step})")
        summary["episodes_with_the_drawn_switch"] = f"{on_time}/{len(figures)}"
        notes.append(f"Goal switch: {summary['goal_switch']}; the sim ran "
                     f"{TOPIC_GOAL_BASE_TASK[task.name] if goal_from_topic else task.name}. In {on_time} of "
                     f"{len(figures)} episodes the observed goals (old until step {task.switch_step - 1}, new from "
                     f"step {task.switch_step}) are exactly those {task.name} draws in-process for the same reset "
                     "seed, so the episodes are comparable with the built-in switch.")
    notes.append(f"Final errors come from replaying each episode's recorded joint_commands in an in-process "
                 f"PandaSim reset like the sim node (no topic carries the state after the last step); "
                 f"largest replay-vs-node difference (return, relative; joint positions, rad): {mismatch:.2g}"
                 f"{f' (the replay runs {task.name} with its built-in switch)' if switching and goal_from_topic else ''}.")
    summary["replay_max_difference"] = mismatch
    files = {"checkpoint": checkpoint.name}
    first, dt_s = flat[0], task.control_dt_s

    def title_of(i):
        tr = flat[i]
        return (f"{task.name}: episode {tr.index} of stack {tr.source} ({'success' if tr.success else 'failure'}, "
                f"final error {figures[i]['final_position_error_m'] * 100:.1f} cm)")

    times_s = np.arange(first.steps + 1) * dt_s
    starts_s = np.array(art.replan_steps(first)) * dt_s
    art.plot_joints(times_s, first.q_des, finals[0], run_dir / "joints.png", replan_times_s=starts_s,
                    switch_times_s=np.array(figures[0]["goal_switch_steps"]) * dt_s, title=title_of(0))
    files["desired vs executed joints"] = "joints.png"
    art.plot_rod_tip_path(tips[0], goals[0], run_dir / "rod_tip_path.png",
                          box=art.box_positions(task.name, first.observations), title=title_of(0))
    files["rod-tip path with the goal"] = "rod_tip_path.png"
    if boxed:
        for i, tr in enumerate(flat[:SHOWN_EPISODES]):
            stack = "" if tr.source == "/" else tr.source.strip("/") + "_"
            name = f"top_view_{stack}ep{tr.index}.png"
            art.plot_top_view(boxes[i], tips[i], art.goal_segments(task.name, tr.observations), run_dir / name,
                              replan=art.replan_steps(tr), title=title_of(i))
            files[f"top view, episode {tr.index}{f' of {tr.source}' if stack else ''}"] = name
    if rows:
        art.plot_learning_curve(rows, run_dir / "learning_curve.png", title=f"{method} on {task.name}")
        files["learning curve"] = "learning_curve.png"
        (run_dir / "learning_curve.json").write_text(json.dumps(rows))
    bag = write_bag(run_dir / "episodes_bag", flat, sim_episodes=[t.index for t in flat], rod_tips=tips, goals=goals,
                    goal_quats=[t.observations[:, art.GOAL_QUAT_SLICE] for t in flat] if boxed else None,
                    boxes=boxes if boxed else None)
    files["evaluation episodes (rosbag2, MCAP)"] = str(bag.relative_to(run_dir))
    if video:
        # In a child process: the GL backend must be chosen before MuJoCo is imported, and a GL
        # failure must not take the demo down.
        frames = run_dir / "episode_frames.npz"
        np.savez(frames, q=finals[0], goal=goals[0], **({} if not boxed else {
            "box_pose": boxes[0], "goal_quat": first.observations[:, art.GOAL_QUAT_SLICE]}))
        done = subprocess.run([sys.executable, "-m", "trpl_ros.cli.artifacts", "video", str(frames), task.name,
                               json.dumps(skill["task_overrides"]), str(run_dir / "episode.gif")],
                              env=_gl_env(), capture_output=True, text=True, timeout=300)
        frames.unlink()
        lines = (done.stdout.strip() or done.stderr.strip() or f"exit code {done.returncode}").splitlines()
        gif, why = (run_dir / "episode.gif", "") if done.returncode == 0 else (None, lines[-1])
        if gif is None:
            notes.append(f"Video skipped ({why}).")
        else:
            files["episode video (MuJoCo offscreen)"] = gif.name
    (run_dir / "episodes.json").write_text(json.dumps(figures, indent=1))
    files["per-episode figures"] = "episodes.json"
    summary["_files"] = files
    return summary



def _gl_env() -> dict:
    """Environment for headless offscreen rendering: MuJoCo's default (GLFW) needs a display;
    prefer EGL, then OSMesa, when their libraries exist."""
    import ctypes.util

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    if "MUJOCO_GL" in env or env.get("DISPLAY"):
        return env
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            env["MUJOCO_GL"] = backend
            env.setdefault("PYOPENGL_PLATFORM", backend)
            break
    return env
