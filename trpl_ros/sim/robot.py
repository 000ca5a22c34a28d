"""The Franka Emika Panda of trpl_ros: joint names, limits, scenes, and both of its models.

One MJCF file (``assets/panda.xml``) defines the arm and its pushing rod. MuJoCo simulates the
scenes that include it; Pinocchio builds the control law's model from the very same file, so
gravity compensation computed by Pinocchio cancels MuJoCo's gravity to rounding error (see
``test/sim/test_robot_parity.py`` and ``docs/robot.md``).

Conventions: joint vectors are ``[7]`` arrays in the order of ``JOINT_NAMES``; angles in rad,
velocities in rad/s, torques in N m, positions in m, expressed in the robot base frame (which is
the MuJoCo world frame).
"""

from __future__ import annotations

import pathlib

import mujoco
import numpy as np
import pinocchio

JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
"""The arm's joints, in the order of every joint vector of the project."""

N_JOINTS = len(JOINT_NAMES)

# Franka datasheet limits.
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
"""Lower joint position limits, [7] rad."""
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
"""Upper joint position limits, [7] rad."""
QD_MAX = np.array([2.175] * 4 + [2.61] * 3)
"""Joint velocity limits (symmetric), [7] rad/s."""
QDD_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
"""Joint acceleration limits (symmetric), [7] rad/s^2."""
JERK_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
"""Joint jerk limits (symmetric), [7] rad/s^3."""
TAU_MAX = np.array([87.0] * 4 + [12.0] * 3)
"""Joint torque limits (symmetric), [7] N m; also the actuators' ctrlrange."""

HOME_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
"""Ready pose, [7] rad: elbow up, flange and rod pointing straight down."""

WORLD_FRAME = "world"
"""Name of MuJoCo's world frame (= the robot base frame) on topics: the ``frame_id`` a pose
sent to the sim (``task/goal``) must carry."""

ROD_TIP_SITE = "rod_tip"
"""Name of the rod-tip site in MuJoCo and of the matching frame in Pinocchio."""

TIMESTEP_S = 0.002
"""Physics step of every scene (the MJCF's ``<option timestep>``), s."""

SCENES = ("arm", "reach", "box_pushing")
"""Scene names accepted by ``scene_path`` and ``load_models``."""

ASSETS_DIR = pathlib.Path(__file__).resolve().parent / "assets"
ROBOT_FILE = ASSETS_DIR / "panda.xml"
_SCENE_FILES = {"arm": "panda.xml", "reach": "reach.xml", "box_pushing": "box_pushing.xml"}

# The rod's pointing-down orientation at HOME_Q (rod z axis along -z of the base, x along +x):
# the 180 deg turn about the base x axis, quaternion (w, x, y, z) = (0, 1, 0, 0).
ROD_DOWN_ROT = np.diag([1.0, -1.0, -1.0])
"""Rotation matrix [3, 3] of the rod frame when the rod points straight down."""


def _vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite float array of shape [size], or ValueError naming ``name``."""
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise ValueError(f"{name}: expected shape [{size}], got shape {list(array.shape)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected {size} finite values, got {array.tolist()}")
    return array


def scene_path(scene: str) -> pathlib.Path:
    """Path of a scene's MJCF file.

    Parameters
    ----------
    scene : str
        One of ``SCENES``: ``"arm"`` (the robot alone), ``"reach"`` (plus a mocap goal site
        ``goal``), ``"box_pushing"`` (plus table, free box ``box`` on ``box_joint`` and a mocap
        goal ``goal``).
    """
    if scene not in _SCENE_FILES:
        raise ValueError(f"scene: expected one of {SCENES}, got {scene!r}")
    return ASSETS_DIR / _SCENE_FILES[scene]


def load_models(scene: str = "arm") -> tuple[mujoco.MjModel, pinocchio.Model]:
    """Build the MuJoCo model of a scene and the Pinocchio model of its robot.

    Both come from ``assets/panda.xml``: the scene file includes it, and Pinocchio reads it
    directly (Pinocchio's MJCF parser does not follow ``<include>``, and a scene's table, box
    and goal are not part of the arm's dynamics). The Pinocchio model therefore always has the
    arm's 7 joints; MuJoCo's joints 0..6 are the same joints in the same order, and the box
    pushing scene's free joint ``box_joint`` follows them (qpos[7:14], qvel[7:13]).

    Parameters
    ----------
    scene : str
        One of ``SCENES``.

    Returns
    -------
    mj_model : mujoco.MjModel
    pin_model : pinocchio.Model
        nq = nv = 7, joints ``JOINT_NAMES``; has a frame ``ROD_TIP_SITE``.
    """
    mj_model = mujoco.MjModel.from_xml_path(str(scene_path(scene)))
    pin_model = pinocchio.buildModelFromMJCF(str(ROBOT_FILE))
    mj_names = tuple(mj_model.joint(i).name for i in range(N_JOINTS))
    pin_names = tuple(pin_model.names[1:])
    if mj_names != JOINT_NAMES or pin_names != JOINT_NAMES:
        raise RuntimeError(
            f"scene {scene!r}: expected joints {JOINT_NAMES} first in both models, got "
            f"MuJoCo {mj_names} and Pinocchio {pin_names}"
        )
    return mj_model, pin_model


def rod_tip_position(pin_model: pinocchio.Model, pin_data: pinocchio.Data, q) -> np.ndarray:
    """Rod-tip position [3] m in the base frame at joint positions ``q`` [7] rad.

    Updates ``pin_data``'s kinematics as a side effect (it is scratch space).
    """
    q = _vector("q", q, N_JOINTS)
    pinocchio.framesForwardKinematics(pin_model, pin_data, q)
    return pin_data.oMf[pin_model.getFrameId(ROD_TIP_SITE)].translation.copy()


def rod_tip_pose(pin_model: pinocchio.Model, pin_data: pinocchio.Data, q):
    """Rod-tip position [3] m and rotation matrix [3, 3] in the base frame at ``q`` [7] rad."""
    q = _vector("q", q, N_JOINTS)
    pinocchio.framesForwardKinematics(pin_model, pin_data, q)
    placement = pin_data.oMf[pin_model.getFrameId(ROD_TIP_SITE)]
    return placement.translation.copy(), placement.rotation.copy()


def solve_ik(
    pin_model: pinocchio.Model,
    target_pos,
    target_rot=None,
    q0=HOME_Q,
    *,
    tol_m: float = 1e-6,
    tol_rad: float = 1e-5,
    damping: float = 1e-3,
    max_iters: int = 500,
) -> np.ndarray:
    """Joint positions that put the rod tip at ``target_pos`` (and its frame at ``target_rot``).

    Damped least squares, dq = J^T (J J^T + damping^2 I)^-1 e, on the rod-tip frame's
    position error (m) and, when ``target_rot`` is given, orientation error log3(R* R^T) (rad),
    both in the base frame; every iterate is clipped to the joint limits, so the answer lies
    within them. Converges to the solution nearest ``q0`` in the usual local sense.

    Parameters
    ----------
    pin_model : pinocchio.Model
        The arm model of ``load_models``.
    target_pos : array, shape [3]
        Rod-tip position, m.
    target_rot : array, shape [3, 3], optional
        Rod frame rotation matrix (e.g. ``ROD_DOWN_ROT``); position only if None.
    q0 : array, shape [7]
        Start of the iteration, rad.

    Returns
    -------
    q : array, shape [7]
        rad, within [Q_MIN, Q_MAX].

    Raises
    ------
    ValueError
        On malformed input, or when no configuration within the limits reaches the target
        to ``tol_m`` / ``tol_rad`` from ``q0``.
    """
    target_pos = _vector("target_pos", target_pos, 3)
    q = np.clip(_vector("q0", q0, N_JOINTS), Q_MIN, Q_MAX)
    if target_rot is not None:
        target_rot = np.asarray(target_rot, dtype=float)
        if target_rot.shape != (3, 3) or not np.all(np.isfinite(target_rot)):
            raise ValueError(f"target_rot: expected a finite [3, 3] rotation matrix, got "
                             f"shape {list(target_rot.shape)}")
        if not np.allclose(target_rot @ target_rot.T, np.eye(3), atol=1e-6):
            raise ValueError("target_rot: expected an orthonormal [3, 3] rotation matrix")
    data = pin_model.createData()
    frame = pin_model.getFrameId(ROD_TIP_SITE)
    rows = slice(0, 6) if target_rot is not None else slice(0, 3)
    for _ in range(max_iters):
        pinocchio.framesForwardKinematics(pin_model, data, q)
        placement = data.oMf[frame]
        error = target_pos - placement.translation
        done = np.linalg.norm(error) <= tol_m
        if target_rot is not None:
            rot_error = pinocchio.log3(target_rot @ placement.rotation.T)
            error = np.concatenate([error, rot_error])
            done = done and np.linalg.norm(rot_error) <= tol_rad
        if done:
            return q
        jacobian = pinocchio.computeFrameJacobian(
            pin_model, data, q, frame, pinocchio.LOCAL_WORLD_ALIGNED
        )[rows]
        step = jacobian.T @ np.linalg.solve(
            jacobian @ jacobian.T + damping**2 * np.eye(jacobian.shape[0]), error
        )
        q = np.clip(q + step, Q_MIN, Q_MAX)
    raise ValueError(
        f"target_pos: no configuration within the joint limits reaches {target_pos.tolist()} "
        f"from q0 (residual {np.linalg.norm(error):.3g} after {max_iters} iterations)"
    )
