"""Issue 18 item 3: the URDF generated from the MJCF is the same robot. Pinocchio built from the
URDF must give the link poses, rod tip and mass matrix of the MJCF model (Pinocchio's MJCF
parser and MuJoCo itself) to 1e-9 over random configurations inside the joint limits."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio
import pytest

from trpl_ros.robot.kinematics import load_pinocchio_model
from trpl_ros.robot.panda import JOINT_NAMES, Q_MAX, Q_MIN, QD_MAX, ROBOT_FILE, ROD_TIP_SITE, TAU_MAX
from trpl_ros.robot.urdf import matrix_to_rpy, panda_urdf

LINKS = [f"panda_link{i}" for i in range(8)] + ["rod"]


@pytest.fixture(scope="module")
def urdf_model():
    return pinocchio.buildModelFromXML(panda_urdf())


def test_the_urdf_names_joints_limits_and_links_as_the_mjcf(urdf_model):
    root = ET.fromstring(panda_urdf())
    revolute = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    assert [j.get("name") for j in revolute] == list(JOINT_NAMES)
    for k, j in enumerate(revolute):
        lim = j.find("limit")
        assert float(lim.get("lower")) == Q_MIN[k] and float(lim.get("upper")) == Q_MAX[k]
        assert float(lim.get("velocity")) == QD_MAX[k] and float(lim.get("effort")) == TAU_MAX[k]
    assert {link.get("name") for link in root.iter("link")} == {"world", *LINKS, ROD_TIP_SITE}
    assert tuple(urdf_model.names[1:]) == JOINT_NAMES and urdf_model.nq == 7


def test_rpy_inverts_the_fixed_axis_convention():
    rng = np.random.default_rng(0)
    for r, p, y in rng.uniform(-3.0, 3.0, (20, 3)) * [1.0, 0.5, 1.0]:
        R = pinocchio.rpy.rpyToMatrix(r, p, y)
        np.testing.assert_allclose(pinocchio.rpy.rpyToMatrix(*matrix_to_rpy(R)), R, atol=1e-14)


def test_urdf_kinematics_and_inertia_equal_the_mjcf_model_to_1e_9(urdf_model):
    mjcf = load_pinocchio_model()
    mj = mujoco.MjModel.from_xml_path(str(ROBOT_FILE))
    mjd = mujoco.MjData(mj)
    du, dm = urdf_model.createData(), mjcf.createData()
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(Q_MIN, Q_MAX)
        pinocchio.framesForwardKinematics(urdf_model, du, q)
        pinocchio.framesForwardKinematics(mjcf, dm, q)
        mjd.qpos[:] = q
        mujoco.mj_forward(mj, mjd)
        for link in LINKS:
            pose = du.oMf[urdf_model.getFrameId(link)]
            np.testing.assert_allclose(pose.translation, mjd.body(link).xpos, atol=1e-9, err_msg=link)
            np.testing.assert_allclose(pose.rotation, mjd.body(link).xmat.reshape(3, 3), atol=1e-9, err_msg=link)
        tip = du.oMf[urdf_model.getFrameId(ROD_TIP_SITE)].translation
        np.testing.assert_allclose(tip, mjd.site(ROD_TIP_SITE).xpos, atol=1e-9)
        np.testing.assert_allclose(tip, dm.oMf[mjcf.getFrameId(ROD_TIP_SITE)].translation, atol=1e-9)
        M_urdf = pinocchio.crba(urdf_model, du, q)
        M_mjcf = pinocchio.crba(mjcf, dm, q)
        M_urdf, M_mjcf = np.triu(M_urdf) + np.triu(M_urdf, 1).T, np.triu(M_mjcf) + np.triu(M_mjcf, 1).T
        np.testing.assert_allclose(M_urdf, M_mjcf, atol=1e-9)
        np.testing.assert_allclose(pinocchio.computeGeneralizedGravity(urdf_model, du, q),
                                   pinocchio.computeGeneralizedGravity(mjcf, dm, q), atol=1e-9)
