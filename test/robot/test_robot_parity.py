"""MuJoCo and Pinocchio, built from the same MJCF, agree on the arm's dynamics and kinematics.

1,000 random configurations within the joint limits per scene (velocities within QD_MAX where
they enter). Bounds are those of the issue; double rounding puts the true gaps near 1e-13.
"""

import mujoco
import numpy as np
import pinocchio
import pytest

from trpl_ros.robot import N_JOINTS, Q_MAX, Q_MIN, QD_MAX, ROD_TIP_SITE, SCENES
from trpl_ros.robot.kinematics import rod_tip_position
from trpl_ros.robot.models import load_models

N_SAMPLES = 1000


def _arm_states(seed):
    rng = np.random.default_rng(seed)
    qs = rng.uniform(Q_MIN, Q_MAX, size=(N_SAMPLES, N_JOINTS))
    qds = rng.uniform(-QD_MAX, QD_MAX, size=(N_SAMPLES, N_JOINTS))
    return qs, qds


@pytest.fixture(scope="module", params=SCENES)
def models(request):
    mj_model, pin_model = load_models(request.param)
    return mj_model, mujoco.MjData(mj_model), pin_model, pin_model.createData()


def _set_arm(mj_model, mj_data, q, qd):
    # The box (if any) stays at its rest pose, at rest: it is a separate kinematic tree.
    mujoco.mj_resetData(mj_model, mj_data)
    mj_data.qpos[:N_JOINTS] = q
    mj_data.qvel[:N_JOINTS] = qd
    mujoco.mj_forward(mj_model, mj_data)


def test_gravity_matches_mujoco_bias_at_rest(models):
    mj_model, mj_data, pin_model, pin_data = models
    qs, _ = _arm_states(0)
    worst = 0.0
    for q in qs:
        _set_arm(mj_model, mj_data, q, np.zeros(N_JOINTS))
        g = pinocchio.computeGeneralizedGravity(pin_model, pin_data, q)
        worst = max(worst, np.abs(g - mj_data.qfrc_bias[:N_JOINTS]).max())
    assert worst <= 1e-8


def test_bias_forces_match_with_velocity(models):
    mj_model, mj_data, pin_model, pin_data = models
    qs, qds = _arm_states(1)
    worst = 0.0
    for q, qd in zip(qs, qds):
        _set_arm(mj_model, mj_data, q, qd)
        bias = pinocchio.rnea(pin_model, pin_data, q, qd, np.zeros(N_JOINTS))
        worst = max(worst, np.abs(bias - mj_data.qfrc_bias[:N_JOINTS]).max())
    assert worst <= 1e-8


def test_mass_matrices_match(models):
    mj_model, mj_data, pin_model, pin_data = models
    qs, _ = _arm_states(2)
    full = np.zeros((mj_model.nv, mj_model.nv))
    worst = 0.0
    for q in qs:
        _set_arm(mj_model, mj_data, q, np.zeros(N_JOINTS))
        mujoco.mj_fullM(mj_model, mj_data, full)
        upper = pinocchio.crba(pin_model, pin_data, q)
        mass = np.triu(upper) + np.triu(upper, 1).T
        worst = max(worst, np.abs(mass - full[:N_JOINTS, :N_JOINTS]).max())
        # The arm does not couple to the box's free joint through inertia.
        assert not np.any(full[:N_JOINTS, N_JOINTS:])
    assert worst <= 1e-8


def test_rod_tip_positions_match(models):
    mj_model, mj_data, pin_model, pin_data = models
    site = mj_model.site(ROD_TIP_SITE).id
    qs, _ = _arm_states(3)
    worst = 0.0
    for q in qs:
        _set_arm(mj_model, mj_data, q, np.zeros(N_JOINTS))
        tip = rod_tip_position(pin_model, pin_data, q)
        worst = max(worst, np.abs(tip - mj_data.site_xpos[site]).max())
    assert worst <= 1e-9
