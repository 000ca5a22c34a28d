"""The Panda model: published kinematics and limits, scenes, contact filter, IK."""

import itertools

import mujoco
import numpy as np
import pytest

from trpl_ros.robot import (HOME_Q, JOINT_NAMES, N_JOINTS, Q_MAX, Q_MIN, ROD_DOWN_ROT, ROD_TIP_SITE,
                            SCENES, TAU_MAX, TIMESTEP_S, scene_path)
from trpl_ros.robot.kinematics import rod_tip_pose, rod_tip_position, solve_ik
from trpl_ros.robot.models import load_models

# Franka's modified-DH table (a_{i-1}, d_i, alpha_{i-1}), flange d = 0.107 m; rod 0.195 m.
DH = [(0, 0.333, 0), (0, 0, -np.pi / 2), (0, 0.316, np.pi / 2), (0.0825, 0, np.pi / 2),
      (-0.0825, 0.384, -np.pi / 2), (0, 0, np.pi / 2), (0.088, 0, np.pi / 2)]


def _dh_rod_tip(q):
    """Rod tip from the DH table alone (Craig: Rx(alpha) Tx(a) Rz(theta) Tz(d))."""
    transform = np.eye(4)
    for (a, d, alpha), theta in zip(DH, q):
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        transform = transform @ np.array([[ct, -st, 0, a],
                                          [st * ca, ct * ca, -sa, -d * sa],
                                          [st * sa, ct * sa, ca, d * ca],
                                          [0, 0, 0, 1]])
    return (transform @ np.array([0, 0, 0.107 + 0.195, 1]))[:3]


def test_rod_tip_follows_the_dh_table():
    _, pin_model = load_models()
    data = pin_model.createData()
    np.testing.assert_allclose(rod_tip_position(pin_model, data, np.zeros(7)),
                               [0.088, 0, 0.333 + 0.316 + 0.384 - 0.107 - 0.195], atol=1e-12)
    rng = np.random.default_rng(0)
    for q in rng.uniform(Q_MIN, Q_MAX, size=(50, 7)):
        np.testing.assert_allclose(rod_tip_position(pin_model, data, q), _dh_rod_tip(q),
                                   atol=1e-12)


@pytest.mark.parametrize("scene", SCENES)
def test_scene_limits_and_joint_order(scene):
    mj_model, pin_model = load_models(scene)
    assert tuple(mj_model.joint(i).name for i in range(7)) == JOINT_NAMES
    assert mj_model.opt.timestep == TIMESTEP_S
    np.testing.assert_array_equal(mj_model.jnt_range[:7, 0], Q_MIN)
    np.testing.assert_array_equal(mj_model.jnt_range[:7, 1], Q_MAX)
    np.testing.assert_array_equal(pin_model.lowerPositionLimit, Q_MIN)
    np.testing.assert_array_equal(pin_model.upperPositionLimit, Q_MAX)
    assert mj_model.nu == 7
    np.testing.assert_array_equal(mj_model.actuator_ctrlrange[:, 1], TAU_MAX)
    np.testing.assert_array_equal(mj_model.actuator_ctrlrange[:, 0], -TAU_MAX)
    np.testing.assert_array_equal(mj_model.actuator_trnid[:, 0], np.arange(7))
    # No armature, damping or friction: the mass matrix and the bias forces are the rigid body's.
    assert not np.any(mj_model.dof_armature[:7]) and not np.any(mj_model.dof_damping[:7])
    assert not np.any(mj_model.dof_frictionloss[:7])
    assert mj_model.site(ROD_TIP_SITE) is not None


def test_home_pose_is_within_limits_with_the_rod_pointing_down():
    assert np.all(HOME_Q > Q_MIN) and np.all(HOME_Q < Q_MAX)
    _, pin_model = load_models()
    _, rotation = rod_tip_pose(pin_model, pin_model.createData(), HOME_Q)
    np.testing.assert_allclose(rotation, ROD_DOWN_ROT, atol=1e-12)


def test_box_pushing_scene_contents():
    mj_model, _ = load_models("box_pushing")
    assert mj_model.joint(7).name == "box_joint" and mj_model.nq == 14 and mj_model.nv == 13
    box = mj_model.body("box")
    assert abs(mj_model.body_mass[box.id] - 2.004) < 1e-12
    np.testing.assert_array_equal(mj_model.body_pos[box.id], [0.4, 0.3, 0.0])
    base = mj_model.geom("box_base")
    np.testing.assert_array_equal(mj_model.geom_size[base.id], [0.05, 0.05, 0.01])
    assert mj_model.geom_friction[base.id][0] == 0.3
    table = mj_model.geom("table")
    assert mj_model.geom_pos[table.id][2] == -0.01
    assert mj_model.body("goal").mocapid[0] >= 0 and mj_model.site("goal") is not None
    reach, _ = load_models("reach")
    assert reach.body("goal").mocapid[0] >= 0 and reach.site("goal") is not None


def test_only_rod_box_and_table_can_touch():
    mj_model, _ = load_models("box_pushing")
    body_of = mj_model.geom_bodyid
    pairs = set()
    for a, b in itertools.combinations(range(mj_model.ngeom), 2):
        if body_of[a] == body_of[b]:
            continue
        if (mj_model.geom_contype[a] & mj_model.geom_conaffinity[b]) or \
                (mj_model.geom_contype[b] & mj_model.geom_conaffinity[a]):
            pairs.add(frozenset((mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_BODY, body_of[a]) or "world",
                                 mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_BODY, body_of[b]) or "world")))
    assert pairs == {frozenset(("rod", "box")), frozenset(("rod", "world")),
                     frozenset(("box", "world"))}


def test_box_rests_on_the_table():
    mj_model, _ = load_models("box_pushing")
    data = mujoco.MjData(mj_model)
    data.qpos[:7] = HOME_Q
    mujoco.mj_forward(mj_model, data)
    start = data.qpos[7:10].copy()
    box_qpos = slice(7, 14)
    for _ in range(500):  # 1 s, the arm pinned at HOME_Q with the rod 0.38 m above the box
        data.qpos[:7] = HOME_Q
        data.qvel[:7] = 0
        mujoco.mj_step(mj_model, data)
    # Soft contact: the 2 kg box sinks by the contact's penetration depth, well under 1 mm.
    assert np.abs(data.qpos[box_qpos][:2] - start[:2]).max() < 1e-6
    assert -1e-3 < data.qpos[9] <= 0.0
    assert np.abs(data.qvel[7:13]).max() < 1e-3


def test_ik_reaches_box_pushing_start():
    _, pin_model = load_models()
    data = pin_model.createData()
    target = np.array([0.4, 0.3, 0.15])
    q = solve_ik(pin_model, target, ROD_DOWN_ROT)
    assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
    position, rotation = rod_tip_pose(pin_model, data, q)
    np.testing.assert_allclose(position, target, atol=1e-6)
    np.testing.assert_allclose(rotation, ROD_DOWN_ROT, atol=1e-5)
    q_pos_only = solve_ik(pin_model, [0.5, -0.2, 0.3])
    np.testing.assert_allclose(rod_tip_position(pin_model, data, q_pos_only), [0.5, -0.2, 0.3],
                               atol=1e-6)


def test_bad_input_raises_value_error_naming_the_argument():
    _, pin_model = load_models()
    data = pin_model.createData()
    with pytest.raises(ValueError, match="scene"):
        scene_path("kitchen")
    with pytest.raises(ValueError, match=r"q: expected shape \[7\]"):
        rod_tip_position(pin_model, data, np.zeros(6))
    with pytest.raises(ValueError, match="q: expected 7 finite"):
        rod_tip_position(pin_model, data, [0, 0, np.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"target_pos: expected shape \[3\]"):
        solve_ik(pin_model, [0.4, 0.3])
    with pytest.raises(ValueError, match="target_pos"):
        solve_ik(pin_model, [0.4, np.inf, 0.1])
    with pytest.raises(ValueError, match="target_rot"):
        solve_ik(pin_model, [0.4, 0.3, 0.1], np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"q0: expected shape \[7\]"):
        solve_ik(pin_model, [0.4, 0.3, 0.1], q0=np.zeros(8))
    with pytest.raises(ValueError, match="no configuration"):
        solve_ik(pin_model, [2.0, 0.0, 0.3], max_iters=100)
