"""Figures of MP episodes: desired vs executed joint trajectories, energy vs precision.

Pure matplotlib on arrays (Agg backend, files only); the CLI (``trpl_ros.cli.mp3_plot``) and
the benchmark produce the arrays.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _marker_lines(ax, times, color, label, **style):
    for i, t in enumerate(times):
        ax.axvline(t, color=color, label=label if i == 0 else None, **style)


def plot_desired_vs_executed(times_s: np.ndarray, q_des: np.ndarray, q: np.ndarray, path: str | Path,
                             replan_times_s=(), switch_times_s=(), title: str = "") -> Path:
    """One panel per joint: desired (dashed) and executed (solid) positions of one episode, the
    replanning instants as grey vertical lines and goal switches as red dashed ones.

    Parameters
    ----------
    times_s : array, shape [T + 1]
        t_k, s.
    q_des : array, shape [T, dof]
        Desired positions the controller tracked at t_0 .. t_{T-1}, rad.
    q : array, shape [T + 1, dof]
        Measured positions at t_0 .. t_T, rad.
    replan_times_s, switch_times_s : sequences of float, s
    """
    times_s, q_des, q = np.asarray(times_s), np.asarray(q_des), np.asarray(q)
    replan_times_s = () if replan_times_s is None else list(replan_times_s)
    switch_times_s = () if switch_times_s is None else list(switch_times_s)
    if q.ndim != 2 or q.shape[0] != times_s.shape[0] or q_des.shape != (q.shape[0] - 1, q.shape[1]):
        raise ValueError(f"times_s, q_des, q: expected shapes [T + 1], [T, dof], [T + 1, dof], got "
                         f"{list(times_s.shape)}, {list(q_des.shape)}, {list(q.shape)}")
    dof = q.shape[1]
    fig, axes = plt.subplots(dof, 1, figsize=(8, 1.3 * dof + 1.3), sharex=True, layout="constrained")
    axes = np.atleast_1d(axes)
    dt = float(times_s[1] - times_s[0]) if times_s.size > 1 else 1.0
    replan_label = "replanning (k = " + ", ".join(str(int(round(t / dt))) for t in replan_times_s) + ")"
    switch_label = "goal switch (k = " + ", ".join(str(int(round(t / dt))) for t in switch_times_s) + ")"
    for j, ax in enumerate(axes):
        ax.plot(times_s[:-1], q_des[:, j], "--", color="tab:orange", lw=1.4, label="desired")
        ax.plot(times_s, q[:, j], "-", color="tab:blue", lw=1.2, label="executed")
        _marker_lines(ax, replan_times_s, "0.55", replan_label, lw=1.0)
        _marker_lines(ax, switch_times_s, "tab:red", switch_label, lw=1.6, ls="--")
        ax.set_ylabel(f"q{j + 1} [rad]")
        ax.grid(alpha=0.25)
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(times_s[0], times_s[-1])
    top = axes[0].secondary_xaxis("top", functions=(lambda t: t / dt, lambda k: k * dt))
    top.set_xlabel("control step k")
    axes[-1].legend(loc="upper center", bbox_to_anchor=(0.5, -0.45), ncol=4, fontsize="small", frameon=False)
    if title:
        fig.suptitle(title, fontsize="medium")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_energy_vs_precision(points: dict, path: str | Path, title: str = "") -> Path:
    """Scatter of episode energy (sum tau^2, N^2 m^2) against final position error (m).

    ``points`` maps a label to (energy [E], final_error_m [E]); log-log axes, as the
    quantities span decades (thesis fig. 4.4c).
    """
    fig, ax = plt.subplots(figsize=(5, 4))
    for label, (energy, error) in points.items():
        ax.scatter(np.asarray(error), np.asarray(energy), s=12, label=label, alpha=0.7)
    ax.set_xscale("log")
    ax.set_yscale("log")
    # 1-2-3-5-7 ticks with plain labels: matplotlib's labelled minor log ticks collide on the narrow
    # ranges these plots have, and without them a decade shows one label.
    values = {"x": np.concatenate([np.ravel(e) for _, e in points.values()]),
              "y": np.concatenate([np.ravel(en) for en, _ in points.values()])}
    for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
        v = values[name][np.isfinite(values[name]) & (values[name] > 0)]
        if v.size:
            decades = 10.0 ** np.arange(np.floor(np.log10(v.min())) - 1, np.ceil(np.log10(v.max())) + 1)
            ticks = [t for t in np.outer(decades, [1, 2, 3, 5, 7]).ravel() if v.min() / 1.5 <= t <= v.max() * 1.5]
            axis.set_major_locator(matplotlib.ticker.FixedLocator(ticks))
            axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda t, _: f"{t:g}"))
            axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("final position error [m]")
    ax.set_ylabel("episode energy sum tau^2 [N^2 m^2]")
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
