"""Which PD gains a task runs with: the task's tuned gains, a period's preset, or explicit ones.

One table (``TASK_GAINS``) says which gains each task is tuned with at which control period;
the tasks (``trpl_ros.sim.tasks``), the in-process rollouts (``RolloutConfig.gains``) and the
controller node all read it here, so a controller beside a real Panda chooses the same gains as
the simulation without importing it. Gains are only meaningful together with their control
period (``pd_gravity``'s module docstring): tuned gains apply only at their own period, and any
other period falls back to the preset made for it, or must be given explicitly.
"""

from __future__ import annotations

import numpy as np

from trpl_ros.control.pd_gravity import GAINS_1KHZ, GAINS_100HZ, GAINS_THESIS_50HZ, PDGains
from trpl_ros.control.timing import s_to_ns

GAINS_REACH = PDGains(
    kp=np.array([120.0, 120.0, 120.0, 120.0, 50.0, 30.0, 10.0]),
    kd=np.array([2.5, 12.0, 2.5, 8.0, 0.5, 0.5, 0.25]),
    control_dt_s=0.01,
)
"""PD gains of the reach task at its 10 ms control period: the stiffness of ``GAINS_100HZ``
with more damping on joints 1-4 (``trpl_ros.sim.tasks.reach``'s module docstring says why)."""

GAIN_PRESETS = {"1khz": GAINS_1KHZ, "100hz": GAINS_100HZ, "thesis_50hz": GAINS_THESIS_50HZ}
"""Named presets (the controller node's ``gains`` parameter)."""

PERIOD_PRESETS = (GAINS_THESIS_50HZ, GAINS_100HZ)
"""The presets a task without tuned gains at its period falls back to, by control period."""

TASK_GAINS = {
    "reach_dense": GAINS_REACH,
    "reach_sparse": GAINS_REACH,
    "box_pushing_dense": GAINS_THESIS_50HZ,
    "box_pushing_temporal_sparse": GAINS_THESIS_50HZ,
    "box_pushing_goal_switch": GAINS_THESIS_50HZ,
}
"""Task name (``trpl_ros.sim.tasks.TASK_NAMES``) -> the gains it is tuned with; their
``control_dt_s`` is the task's default control period (``test/control/test_gains.py``)."""


def tuned_gains(task: str, control_dt_s: float) -> PDGains | None:
    """The gains ``task`` is tuned with if it runs at their period, else None.

    Parameters
    ----------
    task : str
        A key of ``TASK_GAINS``.
    control_dt_s : float
        The task's control period, s.
    """
    if task not in TASK_GAINS:
        raise ValueError(f"task: expected one of {tuple(TASK_GAINS)}, got {task!r}")
    gains = TASK_GAINS[task]
    return gains if s_to_ns(gains.control_dt_s) == s_to_ns(control_dt_s) else None


def select_gains(tuned: PDGains | None, control_dt_s: float, kp=None, kd=None) -> tuple[np.ndarray, np.ndarray]:
    """(kp, kd): the explicit ones, else the tuned ones, else the preset of the control period.

    Parameters
    ----------
    tuned : PDGains or None
        The task's tuned gains at ``control_dt_s`` (``tuned_gains``), or None.
    control_dt_s : float
        Control period, s.
    kp, kd : array_like, shape [7], optional
        Explicit stiffness (N m/rad) and damping (N m s/rad); both or neither.

    Returns
    -------
    kp, kd : array, shape [7]
        Fresh copies (the caller may modify them).

    Raises
    ------
    ValueError
        When only one of kp, kd is given, or nothing is tuned for the period and no preset is
        made for it.
    """
    if (kp is None) != (kd is None):
        raise ValueError("kp, kd: give both gain vectors or neither")
    if kp is not None:
        return np.asarray(kp, dtype=float), np.asarray(kd, dtype=float)
    if tuned is not None:
        return tuned.kp.copy(), tuned.kd.copy()
    for preset in PERIOD_PRESETS:
        if s_to_ns(preset.control_dt_s) == s_to_ns(control_dt_s):
            return preset.kp.copy(), preset.kd.copy()
    raise ValueError(
        f"kp, kd: no gain preset for a control period of {control_dt_s} s (presets: 0.02 s, "
        f"0.01 s); give the gains explicitly"
    )


def task_gains(task: str, control_dt_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(kp, kd) the rollouts use for ``task`` at ``control_dt_s`` (``RolloutConfig.gains``).

    Parameters
    ----------
    task : str
        A key of ``TASK_GAINS``.
    control_dt_s : float, optional
        The task's control period, s; None = its default (the tuned gains' period).
    """
    if task not in TASK_GAINS:
        raise ValueError(f"task: expected one of {tuple(TASK_GAINS)}, got {task!r}")
    if control_dt_s is None:
        control_dt_s = TASK_GAINS[task].control_dt_s
    return select_gains(tuned_gains(task, control_dt_s), control_dt_s)
