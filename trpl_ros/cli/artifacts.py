"""What the demo leaves in its run folder, computed from recorded episodes (``EpisodeTrace``).

- per-episode figures (``episode_figures``): energy, final errors, rod-tip path;
- ``replay_final_state``: the state at t_T, which no topic carries (the sim goes idle after the
  last step), by replaying the recorded torques in an in-process ``PandaSim`` reset exactly as
  the sim node was (seed words [seed, i]); the replay's return must equal the node's;
- the figures: learning curve, desired vs executed joints (replanning instants and goal switches
  marked), rod-tip path in 3-D with the goal, and for box pushing a top view per shown episode
  (old and new goal, box and rod-tip paths, replanning instants on both);
- an optional MuJoCo offscreen video (GIF), skipped with a reason where no OpenGL exists;
- the markdown report that links everything.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio  # noqa: E402

from trpl_ros.cli.recording import EpisodeTrace  # noqa: E402
from trpl_ros.learning.plots import plot_desired_vs_executed  # noqa: E402
from trpl_ros.robot import TAU_MAX  # noqa: E402
from trpl_ros.robot.kinematics import rod_tip_position  # noqa: E402

# Where the goal (and the box) sit in each task family's full observation (docs/tasks.md):
# reach [20|21]: q, qd, rod tip, goal [, phase]; box pushing [28]: q, qd, box pos, box quat,
# goal pos, goal quat.
_GOAL_SLICE = {"reach": slice(17, 20), "box_pushing": slice(21, 24)}
GOAL_QUAT_SLICE = slice(24, 28)  # box pushing only
_BOX_SLICE = slice(14, 17)
_BOX_POSE_SLICE = slice(14, 21)  # box position [3] and quaternion (w, x, y, z) [4]
BOX_HALF_SIZE_M = 0.05
"""Half the box's side in the plane (the 0.1 x 0.1 m base plate of the box_pushing scene)."""


def _family(task_name: str) -> str:
    for family in _GOAL_SLICE:
        if task_name.startswith(family):
            return family
    raise ValueError(f"task_name: expected a reach_* or box_pushing_* task, got {task_name!r}")


def goal_positions(task_name: str, observations: np.ndarray) -> np.ndarray:
    """Goal position [T, 3] (m) in force at each step, from observations [T, obs_dim]."""
    return np.asarray(observations)[:, _GOAL_SLICE[_family(task_name)]]


def box_positions(task_name: str, observations: np.ndarray) -> np.ndarray | None:
    """Box position [T, 3] (m) at each step for box pushing, None for reach."""
    return np.asarray(observations)[:, _BOX_SLICE] if _family(task_name) == "box_pushing" else None


def box_poses(observations: np.ndarray) -> np.ndarray:
    """Box pose [T, 7] (position m, quaternion w, x, y, z) at each step of a box-pushing episode."""
    return np.asarray(observations)[:, _BOX_POSE_SLICE]


def goal_segments(task_name: str, observations: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray | None]]:
    """The goals an episode's observations [T, obs_dim] show, in order: (first step k, position
    [3] m, quaternion [4] or None for reach). A goal switch is an entry with k > 0."""
    obs = np.asarray(observations)
    pos = obs[:, _GOAL_SLICE[_family(task_name)]]
    quat = obs[:, GOAL_QUAT_SLICE] if _family(task_name) == "box_pushing" else None
    key = pos if quat is None else np.hstack([pos, quat])
    starts = [0] + [k for k in range(1, len(obs)) if not np.array_equal(key[k], key[k - 1])]
    return [(k, pos[k].copy(), None if quat is None else quat[k].copy()) for k in starts]


def replan_steps(trace: EpisodeTrace) -> list[int]:
    """Control steps k at which the planner started a segment (its replanning instants)."""
    return [int(seg[0][0]) // int(trace.control_dt_ns) for seg in trace.segments]


def goal_switch_check(task, trace: EpisodeTrace, seed: int) -> dict:
    """The goals episode ``trace`` showed against the ones ``task`` draws for it in-process.

    ``task``'s ``draw_episode`` from ``default_rng([seed, trace.index])`` (what ``PandaSim.reset``
    of ``task`` draws: for ``box_pushing_goal_switch`` the context and the built-in switch).
    Returns ``switch_steps`` (steps k > 0 at which the observed goal changed), ``expected_steps``
    and ``goals_as_drawn`` (every observed goal and its first step equal the drawn schedule's).
    """
    _, schedule = task.draw_episode(np.random.default_rng([int(seed), int(trace.index)]))
    seen = goal_segments(task.name, trace.observations)
    expected = [(k, g) for k, g in zip(schedule.switch_steps, schedule.goals) if k < trace.steps]
    same = len(seen) == len(expected) and all(
        k == ke and np.array_equal(pos, g.pos) and (quat is None or np.array_equal(quat, g.quat))
        for (k, pos, quat), (ke, g) in zip(seen, expected))
    return {"switch_steps": [k for k, _, _ in seen[1:]], "expected_steps": [k for k, _ in expected[1:]],
            "goals_as_drawn": bool(same)}


def rod_tip_path(pin_model, q: np.ndarray) -> np.ndarray:
    """Rod-tip positions [N, 3] (m) for joint positions q [N, 7] (rad), by Pinocchio FK."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 7:
        raise ValueError(f"q: expected shape [N, 7] (rad), got {list(q.shape)}")
    data = pin_model.createData()
    return np.array([rod_tip_position(pin_model, data, qk) for qk in q])


def policy_energy(pin_model, trace: EpisodeTrace) -> float:
    """Episode energy sum_k |tau_k - g(q_k)|^2 (N^2 m^2) of the recorded commands.

    tau_k is clipped to TAU_MAX first (what the actuators apply), g from Pinocchio at the
    measured q_k: the simulator's ``EpisodeMetrics.energy``.
    """
    data = pin_model.createData()
    total = 0.0
    for qk, tau in zip(trace.q, trace.tau):
        g = pinocchio.computeGeneralizedGravity(pin_model, data, qk)
        total += float(((np.clip(tau, -TAU_MAX, TAU_MAX) - g) ** 2).sum())
    return total


def replay_final_state(task, trace: EpisodeTrace, seed: int) -> dict:
    """Re-run the recorded torques in an in-process ``PandaSim`` reset with [seed, trace.index].

    Returns ``final_q`` [7] (rad), ``final_box_pose`` [7] (position, quaternion; None without a
    box), ``final_position_error_m``, ``final_rotation_error_rad``, ``episode_return``,
    ``success`` and ``max_abs_q_diff_rad`` (largest difference between the replayed and the
    recorded joint positions; 0 when the sim node and the replay agree). ``task`` decides the
    goals: the skill's goal-switching task replays its built-in switch, so a node episode whose
    switch came over ``task/goal`` agrees only if that goal was the built-in one.
    """
    from trpl_ros.sim.simulator import PandaSim

    sim = PandaSim(task)
    sim.reset(rng=np.random.default_rng([int(seed), int(trace.index)]))
    diff = 0.0
    for k, tau in enumerate(trace.tau):
        q, _ = sim.state()
        diff = max(diff, float(np.max(np.abs(q - trace.q[k]))))
        out = sim.step(tau)
        if out.terminated or out.truncated:
            break
    m = sim.episode_metrics()
    r = sim.readings()
    box = None if r.box_pos is None else np.concatenate([r.box_pos, r.box_quat])
    return {"final_q": sim.state()[0].copy(), "final_box_pose": box, "final_position_error_m": float(m.final_position_error_m),
            "final_rotation_error_rad": float(m.final_rotation_error_rad),
            "episode_return": float(m.episode_return), "success": bool(m.success), "max_abs_q_diff_rad": diff}


def summarize(figures: list[dict]) -> dict:
    """Mean figures over episodes: success rate, final errors, energy, return (nan-free means)."""
    if not figures:
        raise ValueError("figures: expected at least one episode")

    def mean(key):
        values = [f[key] for f in figures if f.get(key) is not None and math.isfinite(f[key])]
        return float(np.mean(values)) if values else float("nan")

    return {"episodes": len(figures), "success_rate": float(np.mean([f["success"] for f in figures])),
            "mean_final_error_m": mean("final_position_error_m"),
            "mean_final_rotation_error_rad": mean("final_rotation_error_rad"),
            "mean_energy": mean("energy"), "mean_return": mean("episode_return"),
            "diverged_rate": float(np.mean([f.get("diverged", False) for f in figures]))}


# ---------------------------------------------------------------------------------- figures

def plot_learning_curve(rows: list[dict], path: str | Path, title: str = "") -> Path:
    """Success rate and return over iterations from the learner's metric rows.

    Each row holds ``iteration`` and some of ``charts/success_rate``, ``charts/episodic_return``
    (training episodes) and ``eval/success_rate``, ``eval/return_mean`` (deterministic
    evaluations).
    """
    if not rows:
        raise ValueError("rows: expected at least one metrics row")
    fig, (ax_s, ax_r) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for key, style, label in (("charts/success_rate", ".-", "training episodes"),
                              ("eval/success_rate", "o-", "evaluation (mean weights)")):
        pts = [(r["iteration"], r[key]) for r in rows if key in r and r[key] is not None]
        if pts:
            ax_s.plot(*zip(*pts), style, ms=3, label=label)
    for key, style, label in (("charts/episodic_return", ".-", "training episodes"),
                              ("eval/return_mean", "o-", "evaluation (mean weights)")):
        pts = [(r["iteration"], r[key]) for r in rows if key in r and r[key] is not None]
        if pts:
            ax_r.plot(*zip(*pts), style, ms=3, label=label)
    ax_s.set_ylabel("success rate")
    ax_s.set_ylim(-0.03, 1.03)
    ax_s.legend(loc="lower right", fontsize="small")
    ax_r.set_ylabel("episode return")
    ax_r.set_xlabel("iteration")
    ax_s.set_title(title)
    for ax in (ax_s, ax_r):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_rod_tip_path(tip: np.ndarray, goal: np.ndarray, path: str | Path, box: np.ndarray | None = None,
                      title: str = "") -> Path:
    """Rod-tip path [N, 3] (m) in 3-D with the goal [T, 3] (or [3]) and, for box pushing, the
    box path [T, 3]."""
    tip, goal = np.asarray(tip, dtype=float), np.atleast_2d(np.asarray(goal, dtype=float))
    if tip.ndim != 2 or tip.shape[1] != 3 or goal.shape[1] != 3:
        raise ValueError(f"tip, goal: expected shapes [N, 3] and [T, 3] (m), got {list(tip.shape)}, {list(goal.shape)}")
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*tip.T, "-", color="tab:blue", label="rod tip")
    ax.scatter(*tip[0], color="tab:blue", marker="o", s=30, label="start")
    ax.scatter(*tip[-1], color="tab:blue", marker="x", s=40, label="end")
    goals = np.unique(goal, axis=0)
    ax.scatter(*goals.T, color="tab:green", marker="*", s=160, label="goal")
    if box is not None:
        ax.plot(*np.asarray(box).T, "-", color="tab:brown", label="box")
    pts = np.concatenate([tip, goals] + ([np.asarray(box)] if box is not None else []))
    lo, hi = pts.min(0), pts.max(0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2 * 1.1, 0.05)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize="small")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


plot_joints = plot_desired_vs_executed
"""The joint-trajectory plot (``trpl_ros.learning.plots.plot_desired_vs_executed``)."""


def _yaw(quat) -> float:
    """Yaw (rad) of a quaternion (w, x, y, z) that turns (almost) about z only."""
    w, x, y, z = np.asarray(quat, dtype=float)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _draw_box(ax, pos, quat, color, label, ls="-", lw=1.6, fill_alpha=0.0, zorder=2.0):
    """The box's square outline (BOX_HALF_SIZE_M) at ``pos`` [>= 2] turned by the yaw of ``quat``,
    with a nose from the centre to the middle of its +x side (the yaw the rotation error uses)."""
    yaw = _yaw(quat)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    h = BOX_HALF_SIZE_M
    corners = (rot @ np.array([[h, h], [-h, h], [-h, -h], [h, -h], [h, h]]).T).T + np.asarray(pos)[:2]
    nose = np.vstack([pos[:2], pos[:2] + rot @ np.array([h, 0.0])])
    if fill_alpha:
        ax.fill(corners[:, 0], corners[:, 1], color=color, alpha=fill_alpha, lw=0, zorder=zorder)
    ax.plot(corners[:, 0], corners[:, 1], ls, color=color, lw=lw, label=label, zorder=zorder)
    ax.plot(nose[:, 0], nose[:, 1], "-", color=color, lw=lw, zorder=zorder)
    ax.plot(*nose[1], "o", color=color, ms=3.5, zorder=zorder)


def plot_top_view(box_pose: np.ndarray, tip: np.ndarray, goals: list, path: str | Path, replan=(),
                  title: str = "") -> Path:
    """Top view (x-y, world frame) of one box-pushing episode.

    Parameters
    ----------
    box_pose : array, shape [T + 1, 7]
        Box position (m) and quaternion (w, x, y, z) at t_0 .. t_T.
    tip : array, shape [T + 1, 3]
        Rod-tip positions, m.
    goals : list of (k, position [3], quaternion [4])
        The goals in force from step k on (``goal_segments``); the first is the episode's goal,
        later ones are switches.
    replan : sequence of int
        Replanning steps, marked on both paths (with the goal-switch steps).
    """
    box_pose, tip = np.asarray(box_pose, dtype=float), np.asarray(tip, dtype=float)
    if box_pose.ndim != 2 or box_pose.shape[1] != 7 or tip.shape != (box_pose.shape[0], 3):
        raise ValueError(f"box_pose, tip: expected shapes [N, 7] and [N, 3], got {list(box_pose.shape)}, "
                         f"{list(tip.shape)}")
    fig, ax = plt.subplots(figsize=(7.2, 7.0))
    goal_colors = ["tab:green", "tab:red", "tab:purple", "tab:olive"]
    _draw_box(ax, box_pose[0, :3], box_pose[0, 3:], "0.6", "box at the start", ls=":", lw=1.2)
    for i, (k, pos, quat) in enumerate(goals):
        name = "goal" if len(goals) == 1 else ("old goal (k < %d)" % goals[1][0] if i == 0 else f"new goal (k >= {k})")
        _draw_box(ax, pos, quat, goal_colors[i % len(goal_colors)], name, ls="--" if i < len(goals) - 1 else "-",
                  lw=2.0, zorder=4.0)  # above the paths: the goals are what the paths are judged by
    _draw_box(ax, box_pose[-1, :3], box_pose[-1, 3:], "tab:brown", "box at the end", fill_alpha=0.25, lw=1.4)
    ax.plot(box_pose[:, 0], box_pose[:, 1], "-", color="tab:brown", lw=2.0, label="box path", zorder=3)
    ax.plot(tip[:, 0], tip[:, 1], "-", color="tab:blue", lw=1.4, label="rod-tip path", zorder=3)
    ax.plot(*tip[0, :2], "o", color="tab:blue", ms=5, zorder=4)
    last = box_pose.shape[0] - 1
    marks = sorted(set(int(k) for k in replan if 0 <= k <= last))
    label = "replanning instant (k = " + ", ".join(map(str, marks)) + ")"
    for i, k in enumerate(marks):
        ax.plot(*box_pose[k, :2], "o", mfc="white", mec="tab:brown", mew=1.6, ms=8, zorder=5)
        ax.plot(*tip[k, :2], "o", mfc="white", mec="tab:blue", mew=1.6, ms=8, zorder=5,
                label=label if i == 0 else None)
        ax.annotate(f"k={k}", tip[k, :2], xytext=(7, 3), textcoords="offset points", fontsize=8, zorder=6)
    for i, (k, _, _) in enumerate(goals[1:]):
        if k <= last:
            ax.plot(*box_pose[k, :2], "D", color="tab:red", ms=6, zorder=6)
            ax.plot(*tip[k, :2], "D", color="tab:red", ms=6, zorder=6, label=f"goal switch (k = {k})" if i == 0 else None)
            ax.annotate(f"switch k={k}", tip[k, :2], xytext=(-7, -3), textcoords="offset points", fontsize=8,
                        color="tab:red", ha="right", va="top", zorder=6)
    pts = np.vstack([box_pose[:, :2], tip[:, :2]] + [np.asarray(g[1])[None, :2] for g in goals])
    lo, hi = pts.min(0) - BOX_HALF_SIZE_M - 0.04, pts.max(0) + BOX_HALF_SIZE_M + 0.04
    centre, half = (lo + hi) / 2, float((hi - lo).max()) / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (world = robot base)")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize="small", frameon=False)
    ax.set_title(title, fontsize="medium")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def render_video(task, q: np.ndarray, goal: np.ndarray, path: str | Path, box_pose: np.ndarray | None = None,
                 fps: float = 25.0, size=(360, 480), goal_quat: np.ndarray | None = None) -> tuple[Path | None, str]:
    """Render joint positions q [N, 7] (rad, one row per control step) as a GIF with MuJoCo's
    offscreen renderer, in the task's scene dressed for viewing (``render_scene.render_model``:
    floor, table, lights; the same joints and mocap bodies as the physics scene); ``goal`` [3] or
    [M, 3] m (the goal in force per step: a switch moves the marker) and ``goal_quat`` [M, 4]
    place the goal marker, ``box_pose`` [N, 7] (pos, quat) the box; rows past M (or N) repeat the
    last. An MP4 beside the GIF is written too when imageio has a video writer (pyav or
    imageio-ffmpeg). Returns (path, "") or (None, reason) when rendering is unavailable (no
    OpenGL)."""
    try:
        import imageio.v2 as imageio
        import mujoco

        from trpl_ros.cli.render_scene import WORKSPACE_CAMERA, frame, render_model

        model = render_model(task.scene)
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, *size)
    except Exception as err:  # no GL context (EGL/OSMesa missing, no display): video is optional
        return None, f"{type(err).__name__}: {err}".splitlines()[0]
    every = max(1, round(1.0 / (fps * task.control_dt_s)))
    frames = []
    goal = np.atleast_2d(np.asarray(goal, dtype=float))
    for k in range(0, len(q), every):
        if model.nmocap:
            data.mocap_pos[0] = goal[min(k, len(goal) - 1)]
            if goal_quat is not None:
                data.mocap_quat[0] = goal_quat[min(k, len(goal_quat) - 1)]
        data.qpos[:7] = q[k]
        if box_pose is not None and model.nq >= 14:
            data.qpos[7:14] = box_pose[min(k, len(box_pose) - 1)]
        mujoco.mj_forward(model, data)
        frames.append(frame(renderer, model, data, WORKSPACE_CAMERA))
    renderer.close()
    path = Path(path)
    imageio.mimsave(path, frames, duration=1000.0 * every * task.control_dt_s, loop=0)
    try:  # optional: only with a video plugin installed
        imageio.mimsave(path.with_suffix(".mp4"), frames, fps=1.0 / (every * task.control_dt_s))
    except Exception:  # noqa: BLE001 (no writer for .mp4: the GIF is the artifact)
        path.with_suffix(".mp4").unlink(missing_ok=True)
    return path, ""


def write_report(path: str | Path, summary: dict, files: dict[str, str], notes: list[str] = ()) -> Path:
    """A short markdown report: the summary table and links to the artifacts (relative paths)."""
    lines = ["# trpl_ros demo run", ""]
    lines += ["| figure | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(v)} |" for k, v in summary.items()]
    lines.append("")
    pictures = {k: v for k, v in files.items() if str(v).endswith((".png", ".gif"))}
    others = {k: v for k, v in files.items() if k not in pictures}
    if others:
        lines += ["## Files", ""] + [f"- {k}: [`{v}`]({v})" for k, v in others.items()] + [""]
    for k, v in pictures.items():
        lines += [f"## {k}", "", f"![{k}]({v})", ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    path = Path(path)
    path.write_text("\n".join(lines))
    return path


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _video_main(argv: list[str]) -> int:
    """``python -m trpl_ros.cli.artifacts video FRAMES.npz TASK OVERRIDES_JSON OUT.gif``: render
    saved joint positions (``q`` [N, 7], ``goal`` [3] or [M, 3], optional ``box_pose`` [N, 7] and
    ``goal_quat`` [M, 4]); exit 0 with the GIF written, 3 with the reason on stdout when rendering
    is unavailable."""
    import json
    import sys

    from trpl_ros.sim.tasks import make_task

    if len(argv) != 5 or argv[0] != "video":
        print("usage: python -m trpl_ros.cli.artifacts video FRAMES.npz TASK OVERRIDES_JSON OUT.gif", file=sys.stderr)
        return 2
    data = np.load(argv[1])
    task = make_task(argv[2], **json.loads(argv[3]))
    path, why = render_video(task, data["q"], data["goal"], argv[4],
                             box_pose=data["box_pose"] if "box_pose" in data else None,
                             goal_quat=data["goal_quat"] if "goal_quat" in data else None)
    if path is None:
        print(why)
        return 3
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(_video_main(sys.argv[1:]))
