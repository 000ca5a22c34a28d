"""Jerk-limited references with Ruckig: an online limiter and a time-optimal point-to-point move.

Both keep every sample of the reference within the joint velocity, acceleration and jerk limits
(Ruckig's third-order time-optimal profiles). Position targets outside the joint position limits
are clamped to them with a warning; target velocities beyond the velocity limit are clamped too
(Ruckig rejects unreachable target states). Ruckig (community edition) does not bound the
positions *between* samples: a reference that already moves fast towards a limit may overshoot
the clamped target while braking, by at most its braking distance.
"""

from __future__ import annotations

import warnings

import numpy as np
import ruckig

from trpl_ros.control._checks import finite_array, positive_scalar, positive_vector
from trpl_ros.robot import JERK_MAX, N_JOINTS, Q_MAX, Q_MIN, QD_MAX, QDD_MAX

_SHAPE = (N_JOINTS,)


def _clamp_target(q_target: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    clamped = np.clip(q_target, q_min, q_max)
    if np.any(clamped != q_target):
        outside = np.flatnonzero(clamped != q_target).tolist()
        warnings.warn(
            f"q_target: joints {outside} outside the position limits, clamped to "
            f"{clamped[outside].tolist()} rad",
            stacklevel=3,
        )
    return clamped


class RuckigFilter:
    """Follow a stream of desired (q, qd) with a reference that respects v, a and j limits.

    Each ``step`` moves the reference one period ``dt`` along the time-optimal jerk-limited
    trajectory from its current state (q, qd, qdd) towards the latest target (q, qd, qdd = 0).

    Parameters
    ----------
    dt : float
        Period of ``step``, s.
    v_max, a_max, j_max : array, shape [7]
        Symmetric limits, rad/s, rad/s^2, rad/s^3.
    q_min, q_max : array, shape [7]
        Position limits the targets are clamped to, rad.
    """

    def __init__(self, dt: float, v_max=QD_MAX, a_max=QDD_MAX, j_max=JERK_MAX,
                 q_min=Q_MIN, q_max=Q_MAX):
        self.dt = positive_scalar("dt", dt)
        self.v_max = positive_vector("v_max", v_max, N_JOINTS).copy()
        self.a_max = positive_vector("a_max", a_max, N_JOINTS).copy()
        self.j_max = positive_vector("j_max", j_max, N_JOINTS).copy()
        self.q_min = finite_array("q_min", q_min, _SHAPE, "[7]").copy()
        self.q_max = finite_array("q_max", q_max, _SHAPE, "[7]").copy()
        if np.any(self.q_min > self.q_max):
            raise ValueError("q_min: expected q_min <= q_max for every joint")
        self._otg = ruckig.Ruckig(N_JOINTS, self.dt)
        self._input = ruckig.InputParameter(N_JOINTS)
        self._output = ruckig.OutputParameter(N_JOINTS)
        self._input.max_velocity = self.v_max.tolist()
        self._input.max_acceleration = self.a_max.tolist()
        self._input.max_jerk = self.j_max.tolist()
        self._ready = False
        self.finished = False
        """Whether the last ``step`` ended on its target state."""

    def reset(self, q, qd=None, qdd=None) -> None:
        """Start the reference at position ``q`` [7] rad, velocity ``qd`` [7] rad/s (default 0)
        and acceleration ``qdd`` [7] rad/s^2 (default 0)."""
        q = finite_array("q", q, _SHAPE, "[7]")
        qd = np.zeros(N_JOINTS) if qd is None else finite_array("qd", qd, _SHAPE, "[7]")
        qdd = np.zeros(N_JOINTS) if qdd is None else finite_array("qdd", qdd, _SHAPE, "[7]")
        self._otg.reset()
        self._input.current_position = q.tolist()
        self._input.current_velocity = qd.tolist()
        self._input.current_acceleration = qdd.tolist()
        self._ready = True
        self.finished = False

    def step(self, q_target, qd_target=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance the reference by ``dt`` towards (``q_target`` [7] rad, ``qd_target`` [7]
        rad/s, default 0); returns its new (q, qd, qdd), each [7]."""
        if not self._ready:
            raise RuntimeError("RuckigFilter.step: call reset(q) first")
        q_target = _clamp_target(finite_array("q_target", q_target, _SHAPE, "[7]"),
                                 self.q_min, self.q_max)
        qd_target = (np.zeros(N_JOINTS) if qd_target is None
                     else finite_array("qd_target", qd_target, _SHAPE, "[7]"))
        self._input.target_position = q_target.tolist()
        self._input.target_velocity = np.clip(qd_target, -self.v_max, self.v_max).tolist()
        self._input.target_acceleration = [0.0] * N_JOINTS
        result = self._otg.update(self._input, self._output)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise RuntimeError(f"RuckigFilter.step: Ruckig failed with {result}")
        self.finished = result == ruckig.Result.Finished
        self._output.pass_to_input(self._input)
        return (np.array(self._output.new_position), np.array(self._output.new_velocity),
                np.array(self._output.new_acceleration))


def plan_move(q_start, q_goal, dt: float, qd_start=None, qdd_start=None, v_max=QD_MAX,
              a_max=QDD_MAX, j_max=JERK_MAX, q_min=Q_MIN, q_max=Q_MAX):
    """Time-optimal, jerk-limited move from a state to rest at ``q_goal``, sampled every ``dt``.

    All joints are synchronised to finish together (at the slowest joint's minimum time).

    Parameters
    ----------
    q_start, q_goal : array, shape [7]
        Start and goal positions, rad; ``q_goal`` is clamped to [q_min, q_max] with a warning.
    dt : float
        Sample period, s.
    qd_start, qdd_start : array, shape [7], optional
        Start velocity (rad/s) and acceleration (rad/s^2), default 0.
    v_max, a_max, j_max : array, shape [7]
        Symmetric limits.

    Returns
    -------
    times : array, shape [n]
        0, dt, 2 dt, ..., and the move's duration as the last sample, s.
    q, qd, qdd : array, shape [n, 7]
        Position rad, velocity rad/s, acceleration rad/s^2; the last row is the goal at rest.
    """
    dt = positive_scalar("dt", dt)
    q_start = finite_array("q_start", q_start, _SHAPE, "[7]")
    q_min = finite_array("q_min", q_min, _SHAPE, "[7]")
    q_max = finite_array("q_max", q_max, _SHAPE, "[7]")
    q_goal = _clamp_target(finite_array("q_goal", q_goal, _SHAPE, "[7]"), q_min, q_max)
    qd_start = (np.zeros(N_JOINTS) if qd_start is None
                else finite_array("qd_start", qd_start, _SHAPE, "[7]"))
    qdd_start = (np.zeros(N_JOINTS) if qdd_start is None
                 else finite_array("qdd_start", qdd_start, _SHAPE, "[7]"))
    inp = ruckig.InputParameter(N_JOINTS)
    inp.current_position = q_start.tolist()
    inp.current_velocity = qd_start.tolist()
    inp.current_acceleration = qdd_start.tolist()
    inp.target_position = q_goal.tolist()
    inp.target_velocity = [0.0] * N_JOINTS
    inp.target_acceleration = [0.0] * N_JOINTS
    inp.max_velocity = positive_vector("v_max", v_max, N_JOINTS).tolist()
    inp.max_acceleration = positive_vector("a_max", a_max, N_JOINTS).tolist()
    inp.max_jerk = positive_vector("j_max", j_max, N_JOINTS).tolist()
    trajectory = ruckig.Trajectory(N_JOINTS)
    try:
        result = ruckig.Ruckig(N_JOINTS).calculate(inp, trajectory)
    except RuntimeError as error:  # Ruckig raises on input it cannot plan from
        raise ValueError(f"plan_move: Ruckig rejected the start state: {error}") from error
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ValueError(f"plan_move: Ruckig failed with {result}")
    duration = trajectory.duration
    n_steps = int(np.floor(duration / dt + 1e-9))
    times = np.append(np.arange(n_steps + 1) * dt, duration) if n_steps * dt < duration - 1e-12 \
        else np.arange(n_steps + 1) * dt
    samples = [trajectory.at_time(t) for t in times]
    q = np.array([s[0] for s in samples])
    qd = np.array([s[1] for s in samples])
    qdd = np.array([s[2] for s in samples])
    return times, q, qd, qdd
