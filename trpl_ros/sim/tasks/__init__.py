"""The tasks: reach (dense, sparse) and box pushing (dense, temporal sparse, goal switching).

``make_task(name, **overrides)`` builds one; overrides are the task class's keyword arguments
(``horizon``, ``control_dt_s``, ``physics_dt_s``, ...). docs/tasks.md lists every constant.
"""

from __future__ import annotations

from trpl_ros.sim.tasks.base import Goal, GoalSchedule, Readings, Task
from trpl_ros.sim.tasks.box_pushing import BoxPushing
from trpl_ros.sim.tasks.reach import Reach

_TASKS = {
    "reach_dense": (Reach, {"reward": "dense"}),
    "reach_sparse": (Reach, {"reward": "sparse"}),
    "box_pushing_dense": (BoxPushing, {"reward": "dense"}),
    "box_pushing_temporal_sparse": (BoxPushing, {"reward": "temporal_sparse"}),
    "box_pushing_goal_switch": (BoxPushing, {"reward": "dense", "goal_switch": True}),
}
TASK_NAMES = tuple(_TASKS)


def make_task(name: str, **overrides) -> Task:
    """The task ``name`` (one of ``TASK_NAMES``) with keyword ``overrides`` of its defaults."""
    if name not in _TASKS:
        raise ValueError(f"name: expected one of {TASK_NAMES}, got {name!r}")
    cls, defaults = _TASKS[name]
    return cls(**{**defaults, **overrides})


__all__ = ["TASK_NAMES", "BoxPushing", "Goal", "GoalSchedule", "Readings", "Reach", "Task", "make_task"]
