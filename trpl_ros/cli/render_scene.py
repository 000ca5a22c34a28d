"""A scene to look at: a task's MuJoCo scene dressed for rendering (issue 18, item 5).

The physics scenes stay minimal (a table plane, the box, a goal marker); videos of them showed
grey capsules over black. ``render_model`` loads the same MJCF with ``mujoco.MjSpec`` and adds
what a viewer expects and the physics never touches: a sky, a checkered floor, a table with legs
under the contact plane, soft shadows from two lights, and materials for the arm. Every added
geom has ``contype = conaffinity = 0`` and the added bodies are static, so the joint layout
(``qpos``, ``qvel``, mocap bodies) is the physics scene's: rendering sets ``qpos`` and
``mocap_pos`` exactly as for the physics model (test/cli/test_render_scene.py checks that).

``WORKSPACE_CAMERA`` frames the table, the arm and the goal region of both tasks.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from trpl_ros.robot.panda import scene_path

FLOOR_Z_M = -0.76
"""Floor height (m, robot base frame): a 0.75 m table under the box-pushing contact plane."""
TABLE_TOP_Z_M = -0.01
"""Top of the table (the box-pushing contact plane, assets/box_pushing.xml)."""


@dataclass(frozen=True)
class Camera:
    """A free camera (MuJoCo ``mjvCamera``): look-at point (m), distance (m), angles (deg)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float

    def mjv(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.lookat[:] = self.lookat
        cam.distance, cam.azimuth, cam.elevation = self.distance, self.azimuth, self.elevation
        return cam


WORKSPACE_CAMERA = Camera(lookat=(0.42, 0.05, 0.12), distance=1.75, azimuth=150.0, elevation=-28.0)


def _no_contact(geom) -> None:
    geom.contype = 0
    geom.conaffinity = 0


def render_model(scene: str) -> mujoco.MjModel:
    """The MuJoCo model of ``scene`` (``trpl_ros.robot.panda.SCENES``) with render-only dressing.

    Returns
    -------
    mujoco.MjModel
        Same joints, DoF and mocap bodies in the same order as ``load_models(scene)[0]``.
    """
    spec = mujoco.MjSpec.from_file(str(scene_path(scene)))
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.specular = [0.05, 0.05, 0.05]
    spec.visual.quality.shadowsize = 4096
    spec.visual.map.haze = 0.2

    sky = spec.add_texture(name="render_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=256, height=256)
    sky.rgb1, sky.rgb2 = [0.55, 0.68, 0.82], [0.08, 0.1, 0.14]
    floor_tex = spec.add_texture(name="render_floor", type=mujoco.mjtTexture.mjTEXTURE_2D,
                                 builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=512, height=512)
    floor_tex.rgb1, floor_tex.rgb2 = [0.32, 0.34, 0.37], [0.24, 0.26, 0.29]
    floor_mat = spec.add_material(name="render_floor", texrepeat=[6, 6], reflectance=0.15)
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "render_floor"
    wood = spec.add_material(name="render_wood", rgba=[0.62, 0.5, 0.36, 1.0], specular=0.2, shininess=0.3)
    metal = spec.add_material(name="render_metal", rgba=[0.3, 0.3, 0.32, 1.0], specular=0.6, shininess=0.6)

    world = spec.worldbody
    floor = world.add_geom(name="render_floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.05],
                           pos=[0.3, 0.0, FLOOR_Z_M], material="render_floor")
    _no_contact(floor)
    # The table under the contact plane: a 4 cm top and four legs down to the floor.
    half = (0.62, 0.78)
    top = world.add_geom(name="render_table_top", type=mujoco.mjtGeom.mjGEOM_BOX,
                         size=[half[0], half[1], 0.02], pos=[0.45, 0.0, TABLE_TOP_Z_M - 0.0205],
                         material="render_wood")
    _no_contact(top)
    leg_len = (TABLE_TOP_Z_M - 0.041) - FLOOR_Z_M
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        leg = world.add_geom(name=f"render_table_leg{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                             size=[0.025, 0.025, leg_len / 2],
                             pos=[0.45 + sx * (half[0] - 0.05), sy * (half[1] - 0.05), FLOOR_Z_M + leg_len / 2],
                             material="render_metal")
        _no_contact(leg)
    # A lighter mat where the robot stands (the reach scene has no table plane of its own).
    for g in spec.geoms:
        if g.name == "table":
            g.rgba = [0.72, 0.62, 0.48, 1.0]
    key = world.add_light(name="render_key", pos=[0.6, -0.8, 1.8], dir=[-0.25, 0.45, -1.0],
                          castshadow=True, diffuse=[0.75, 0.75, 0.72], specular=[0.2, 0.2, 0.2])
    key.cutoff = 60.0
    fill = world.add_light(name="render_fill", pos=[-0.8, 0.8, 1.5], dir=[0.6, -0.5, -1.0],
                           castshadow=False, diffuse=[0.3, 0.32, 0.36], specular=[0.0, 0.0, 0.0])
    fill.cutoff = 70.0
    return spec.compile()


def frame(renderer: mujoco.Renderer, model: mujoco.MjModel, data: mujoco.MjData,
          camera: Camera = WORKSPACE_CAMERA) -> np.ndarray:
    """One RGB image [H, W, 3] uint8 of ``data`` (after ``mj_forward``) from ``camera``."""
    renderer.update_scene(data, camera.mjv())
    return renderer.render().copy()
