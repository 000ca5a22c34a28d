"""What the demo leaves in its run folder, computed from recorded episodes (``EpisodeTrace``).

- per-episode figures (``episode_figures``): energy, final errors, rod-tip path;
- ``replay_final_state``: the state at t_T, which no topic carries (the sim goes idle after the
  last step), by replaying the recorded torques in an in-process ``PandaSim`` reset exactly as
  the sim node was (seed words [seed, i]); the replay's return must equal the node's;
- the figures: learning curve, desired vs executed joints, rod-tip path in 3-D with the goal;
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
from trpl_ros.sim.robot import TAU_MAX, rod_tip_position  # noqa: E402

# Where the goal (and the box) sit in each task family's full observation (docs/tasks.md):
# reach [20|21]: q, qd, rod tip, goal [, phase]; box pushing [28]: q, qd, box pos, box quat,
# goal pos, goal quat.
_GOAL_SLICE = {"reach": slice(17, 20), "box_pushing": slice(21, 24)}
_BOX_SLICE = slice(14, 17)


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

    Returns ``final_q`` [7] (rad), ``final_position_error_m``, ``final_rotation_error_rad``,
    ``episode_return``, ``success`` and ``max_abs_q_diff_rad`` (largest difference between
    the replayed and the recorded joint positions; 0 when the sim node and the replay agree).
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
    return {"final_q": sim.state()[0].copy(), "final_position_error_m": float(m.final_position_error_m),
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


def render_video(task, q: np.ndarray, goal: np.ndarray, path: str | Path, box_pose: np.ndarray | None = None,
                 fps: float = 25.0, size=(320, 400)) -> tuple[Path | None, str]:
    """Render joint positions q [N, 7] (rad, one row per control step) as a GIF with MuJoCo's
    offscreen renderer; ``goal`` [3] m moves the goal marker, ``box_pose`` [N, 7] (pos, quat)
    the box. Returns (path, "") or (None, reason) when rendering is unavailable (no OpenGL)."""
    try:
        import imageio.v2 as imageio
        import mujoco

        from trpl_ros.sim.robot import load_models

        model, _ = load_models(task.scene)
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, *size)
    except Exception as err:  # no GL context (EGL/OSMesa missing, no display): video is optional
        return None, f"{type(err).__name__}: {err}".splitlines()[0]
    camera = mujoco.MjvCamera()
    camera.lookat[:] = (0.35, 0.0, 0.3)
    camera.distance, camera.azimuth, camera.elevation = 1.6, 135.0, -25.0
    every = max(1, round(1.0 / (fps * task.control_dt_s)))
    frames = []
    if model.nmocap:
        data.mocap_pos[0] = np.asarray(goal, dtype=float)
    for k in range(0, len(q), every):
        data.qpos[:7] = q[k]
        if box_pose is not None and model.nq >= 14:
            data.qpos[7:14] = box_pose[min(k, len(box_pose) - 1)]
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera)
        frames.append(renderer.render().copy())
    renderer.close()
    path = Path(path)
    imageio.mimsave(path, frames, duration=1000.0 * every * task.control_dt_s, loop=0)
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
    saved joint positions (``q`` [N, 7], ``goal`` [3], optional ``box_pose`` [N, 7]); exit 0 with
    the GIF written, 3 with the reason on stdout when rendering is unavailable."""
    import json
    import sys

    from trpl_ros.sim.tasks import make_task

    if len(argv) != 5 or argv[0] != "video":
        print("usage: python -m trpl_ros.cli.artifacts video FRAMES.npz TASK OVERRIDES_JSON OUT.gif", file=sys.stderr)
        return 2
    data = np.load(argv[1])
    task = make_task(argv[2], **json.loads(argv[3]))
    path, why = render_video(task, data["q"], data["goal"], argv[4],
                             box_pose=data["box_pose"] if "box_pose" in data else None)
    if path is None:
        print(why)
        return 3
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(_video_main(sys.argv[1:]))
