"""Issue 18 item 5: the render scene is the physics scene plus dressing that changes nothing.

The dressed model must place every joint, body and site exactly where the physics model does
(the video shows the recorded episode, not a look-alike), must not touch the dynamics (no mass,
no contact: stepping both models with the same torques gives the same states bit for bit), and
the video must show a lit scene (not the old black background).
"""

import json
import subprocess
import sys

import imageio.v2 as imageio
import mujoco
import numpy as np
import pytest

from trpl_ros.cli.demo_artifacts import _gl_env
from trpl_ros.cli.render_scene import render_model
from trpl_ros.robot.models import load_models


@pytest.mark.parametrize("scene", ["reach", "box_pushing"])
def test_dressing_keeps_the_joint_layout_and_the_kinematics(scene):
    phys, _ = load_models(scene)
    dressed = render_model(scene)
    assert (dressed.nq, dressed.nv, dressed.nu, dressed.nmocap) == (phys.nq, phys.nv, phys.nu, phys.nmocap)
    assert [dressed.joint(i).name for i in range(dressed.njnt)] == [phys.joint(i).name for i in range(phys.njnt)]
    added = [dressed.geom(i) for i in range(dressed.ngeom) if dressed.geom(i).name.startswith("render_")]
    assert len(added) == dressed.ngeom - phys.ngeom >= 6
    assert all(g.contype[0] == 0 and g.conaffinity[0] == 0 and g.bodyid[0] == 0 for g in added)

    rng = np.random.default_rng(0)
    d_phys, d_dressed = mujoco.MjData(phys), mujoco.MjData(dressed)
    for _ in range(5):
        q = phys.qpos0.copy()
        q[:7] += rng.uniform(-0.5, 0.5, 7)
        d_phys.qpos[:], d_dressed.qpos[:] = q, q
        mujoco.mj_forward(phys, d_phys)
        mujoco.mj_forward(dressed, d_dressed)
        for i in range(phys.nsite):
            name = phys.site(i).name
            np.testing.assert_array_equal(d_dressed.site(name).xpos, d_phys.site(i).xpos, err_msg=name)
        for i in range(phys.nbody):
            name = phys.body(i).name
            np.testing.assert_array_equal(d_dressed.body(name).xpos, d_phys.body(i).xpos, err_msg=name)


def test_dressing_leaves_the_dynamics_bit_for_bit():
    phys, _ = load_models("box_pushing")
    dressed = render_model("box_pushing")
    datas = [mujoco.MjData(m) for m in (phys, dressed)]
    rng = np.random.default_rng(1)
    for m, d in zip((phys, dressed), datas):
        d.qpos[:] = m.qpos0
        d.qpos[:7] = [0.0, 0.5, 0.0, -1.8, 0.0, 2.3, 0.8]
    for _ in range(300):
        tau = rng.normal(0.0, 2.0, 7)
        for m, d in zip((phys, dressed), datas):
            d.qfrc_applied[:7] = tau + d.qfrc_bias[:7]
            mujoco.mj_step(m, d)
    np.testing.assert_array_equal(datas[0].qpos, datas[1].qpos)
    np.testing.assert_array_equal(datas[0].qvel, datas[1].qvel)
    assert datas[0].ncon == datas[1].ncon


def test_the_video_shows_a_lit_scene(tmp_path, repo_root):
    frames = tmp_path / "frames.npz"
    q = np.tile([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8], (10, 1))
    box = np.tile([0.4, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0], (10, 1))
    np.savez(frames, q=q, goal=np.array([0.5, -0.1, 0.0]), box_pose=box)
    out = tmp_path / "episode.gif"
    env = _gl_env()
    if "MUJOCO_GL" not in env and not env.get("DISPLAY"):
        pytest.skip("no EGL, OSMesa or display on this machine: nothing to render with")
    run = subprocess.run([sys.executable, "-m", "trpl_ros.cli.artifacts", "video", str(frames), "box_pushing_dense",
                          json.dumps({}), str(out)], env=env, cwd=repo_root, capture_output=True, text=True,
                         timeout=120)
    # A GL library exists, so "rendering unavailable" (exit 3) is a failure here, not a skip.
    assert run.returncode == 0, run.stdout + run.stderr
    image = np.asarray(imageio.mimread(out)[0], dtype=float)
    assert image.shape == (360, 480, 3)
    sky = image[:20].mean(axis=(0, 1))      # top rows: the sky gradient, not black
    table = image[250:330, 100:300].mean()  # lower middle: the lit table top
    assert sky.min() > 40.0 and table > 90.0, (sky, table)
