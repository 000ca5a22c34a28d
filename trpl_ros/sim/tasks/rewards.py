"""Reward terms shared by the tasks: pure functions of arrays, one term each.

Every term is vectorized over leading axes ``[*batch]`` (the simulator scores a whole segment
of control steps in one call and a single step as a batch of one, with the same code).
Quaternions are MuJoCo's (w, x, y, z). Units: m, rad, rad/s, N m.
"""

from __future__ import annotations

import math

import numpy as np

from trpl_ros.robot import Q_MAX, Q_MIN, QD_MAX


def joint_limit_violation(q, qd) -> np.ndarray:
    """Sum of the joint position and velocity limit violations (rad + rad/s), >= 0.

    ``sum (q - q_max)^+ + sum (q_min - q)^+ + sum (|qd| - qd_max)^+``; the box-pushing term J
    is its negative.

    Parameters
    ----------
    q, qd : array, shape [*batch, 7]
        Joint positions (rad) and velocities (rad/s).

    Returns
    -------
    array, shape [*batch]
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    return (
        np.maximum(q - Q_MAX, 0.0).sum(-1)
        + np.maximum(Q_MIN - q, 0.0).sum(-1)
        + np.maximum(np.abs(qd) - QD_MAX, 0.0).sum(-1)
    )


def trajectory_limit_violation(positions) -> np.ndarray:
    """Summed position-limit violation of desired trajectories (the thesis' r_traj, negated).

    Parameters
    ----------
    positions : array, shape [*batch, time, 7]
        Desired joint positions, rad.

    Returns
    -------
    array, shape [*batch]
        ``sum_{t, j} (q_tj - q_max_j)^+ + (q_min_j - q_tj)^+`` in rad; 0 for a valid trajectory.
    """
    positions = np.asarray(positions, dtype=float)
    if positions.ndim < 2 or positions.shape[-1] != 7:
        raise ValueError(f"positions: expected shape [*batch, time, 7], got {list(positions.shape)}")
    over = np.maximum(positions - Q_MAX, 0.0) + np.maximum(Q_MIN - positions, 0.0)
    return over.sum(axis=(-2, -1))


def rotation_distance(quat_a, quat_b) -> np.ndarray:
    """Angle of the rotation between unit quaternions, ``2 arccos |<a, b>|``, in [0, pi] rad.

    Parameters
    ----------
    quat_a, quat_b : array, shape [*batch, 4]

    Returns
    -------
    array, shape [*batch]
    """
    dot = np.abs((np.asarray(quat_a, dtype=float) * np.asarray(quat_b, dtype=float)).sum(-1))
    return 2.0 * np.arccos(np.minimum(dot, 1.0))


def yaw_quaternion(yaw_rad: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) [4] of a rotation by ``yaw_rad`` about the base z axis."""
    return np.array([math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)])


def rod_tilt_rad(rod_rot) -> np.ndarray:
    """Angle (rad) between the rod's axis (its frame's z) and the straight-down direction -z.

    Parameters
    ----------
    rod_rot : array, shape [*batch, 3, 3]
        Rod frame rotation matrices in the base frame; column 2 is the rod axis.

    Returns
    -------
    array, shape [*batch], in [0, pi]
    """
    down_component = -np.asarray(rod_rot, dtype=float)[..., 2, 2]
    return np.arccos(np.clip(down_component, -1.0, 1.0))


def rod_tilt_penalty(rod_rot, threshold_rad: float = math.pi / 4) -> np.ndarray:
    """``-theta / pi`` where the rod's tilt theta exceeds ``threshold_rad``, else 0; [*batch]."""
    theta = rod_tilt_rad(rod_rot)
    return np.where(theta > threshold_rad, -theta / math.pi, 0.0)


def energy(tau_policy) -> np.ndarray:
    """``sum tau^2`` (N^2 m^2) of the policy's torque (gravity compensation excluded).

    Parameters
    ----------
    tau_policy : array, shape [*batch, 7]

    Returns
    -------
    array, shape [*batch]
    """
    tau_policy = np.asarray(tau_policy, dtype=float)
    return (tau_policy * tau_policy).sum(-1)


def distance(a, b) -> np.ndarray:
    """Euclidean distance of points [*batch, 3] (m) -> [*batch]."""
    diff = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return np.sqrt((diff * diff).sum(-1))
