"""A planar reacher with five actuated joints (the thesis' Reacher5d, appendix B.2.1), as an MJCF
written here and a Gymnasium env around it.

The arm: five hinge joints about z in a chain on the table plane, links of ``LINK_M`` each, so the
fingertip reaches 0.21 m like Gymnasium's two-link Reacher; joint 0 is unlimited, the others are
limited to +-3 rad; every joint has armature 1 and damping 1 and a motor of gear 200 with control
range [-1, 1]. The target sits on two slide joints (x, y) and is drawn with |goal| < 0.2 m and
y >= 0 (the thesis restricts the goal to the first two quadrants).

Observation (``reward="dense"``, 20 values): cos q (5), sin q (5), target x, y (2), qd (5),
fingertip - target (3). ``reward="sparse"`` appends the step index / horizon (the thesis adds
"the current step value" so that step-based methods can learn the sparse reward).

Rewards, with tau_t = sum_i a_t,i^2 and d = |fingertip - target| after the step:
- ``dense``: -tau_t - d at every step (the original reacher's);
- ``sparse``: -tau_t before the last step, -tau_t - 200 d - 10 sum_i qd_T,i^2 at the last one
  (the velocity term keeps the arm from passing through the goal at the end).
The episode ends (truncated) after ``horizon`` steps of ``frame_skip`` x 0.01 s.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

NUM_LINKS = 5
LINK_M = 0.042
"""Length of each link (m): 5 x 0.042 = 0.21 m of reach."""
GOAL_RADIUS_M = 0.2
REWARDS = ("dense", "sparse")


def reacher_mjcf(num_links: int = NUM_LINKS, link_m: float = LINK_M) -> str:
    """The MJCF text of a planar ``num_links``-joint reacher with a two-slide target."""
    def arm(i: int) -> str:
        if i == num_links:
            return (f'<body name="fingertip" pos="{link_m:g} 0 0">'
                    '<geom name="fingertip" type="sphere" size=".01" contype="0" rgba="0 .8 .6 1"/></body>')
        limit = 'limited="false"' if i == 0 else 'limited="true" range="-3 3"'
        pos = "0 0 .01" if i == 0 else f"{link_m:g} 0 0"
        return (f'<body name="body{i}" pos="{pos}">'
                f'<joint name="joint{i}" type="hinge" axis="0 0 1" {limit}/>'
                f'<geom name="link{i}" type="capsule" fromto="0 0 0 {link_m:g} 0 0" size=".01" rgba="0 .4 .6 1"/>'
                f'{arm(i + 1)}</body>')

    walls = "".join(f'<geom name="wall{k}" type="capsule" fromto="{a}" size=".02" rgba=".9 .4 .6 1"/>'
                    for k, a in enumerate(("-.3 -.3 .01 .3 -.3 .01", ".3 -.3 .01 .3 .3 .01",
                                           "-.3 .3 .01 .3 .3 .01", "-.3 -.3 .01 -.3 .3 .01")))
    motors = "".join(f'<motor joint="joint{i}" gear="200" ctrllimited="true" ctrlrange="-1 1"/>'
                     for i in range(num_links))
    slide = 'type="slide" limited="true" range="-.27 .27" armature="0" damping="0" stiffness="0"'
    return f"""<mujoco model="reacher{num_links}">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.01" integrator="RK4" gravity="0 0 -9.81"/>
  <default>
    <joint armature="1" damping="1"/>
    <geom contype="0" conaffinity="0" friction="1 .1 .1"/>
  </default>
  <worldbody>
    <geom name="ground" type="plane" size="1 1 10" rgba=".9 .9 .9 1"/>
    {walls}
    <geom name="root" type="cylinder" fromto="0 0 0 0 0 .02" size=".011" rgba=".9 .4 .6 1"/>
    {arm(0)}
    <body name="target" pos="0 0 .01">
      <joint name="target_x" axis="1 0 0" {slide}/>
      <joint name="target_y" axis="0 1 0" {slide}/>
      <geom name="target" type="sphere" size=".009" rgba=".9 .2 .2 1"/>
    </body>
  </worldbody>
  <actuator>{motors}</actuator>
</mujoco>
"""


class Reacher5Env(MujocoEnv):
    """Gymnasium env of ``reacher_mjcf()`` (see the module docstring)."""

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"]}

    def __init__(self, reward: str = "dense", horizon: int = 50, frame_skip: int = 2, **kwargs):
        if reward not in REWARDS:
            raise ValueError(f"reward: expected one of {REWARDS}, got {reward!r}")
        self.reward_kind, self.horizon, self._step = reward, int(horizon), 0
        n_obs = 3 * NUM_LINKS + 5 + (reward == "sparse")
        space = spaces.Box(-np.inf, np.inf, (n_obs,), np.float64)
        fd, path = tempfile.mkstemp(suffix=".xml", prefix="reacher5_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(reacher_mjcf())
            MujocoEnv.__init__(self, path, frame_skip, observation_space=space, **kwargs)
        finally:
            os.remove(path)
        self.metadata = {**self.metadata, "render_fps": int(np.round(1.0 / self.dt))}

    def distance(self) -> float:
        """Fingertip-to-target distance (m)."""
        return float(np.linalg.norm(self.get_body_com("fingertip") - self.get_body_com("target")))

    def step(self, action):
        action = np.asarray(action, dtype=float)
        self.do_simulation(action, self.frame_skip)
        self._step += 1
        tau, d = float(np.sum(np.square(action))), self.distance()
        last = self._step >= self.horizon
        if self.reward_kind == "dense":
            reward = -tau - d
        else:
            qd = self.data.qvel[:NUM_LINKS]
            reward = -tau - (200.0 * d + 10.0 * float(np.sum(np.square(qd))) if last else 0.0)
        info = {"distance": d, "reward_ctrl": -tau}
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, False, last, info

    def reset_model(self):
        self._step = 0
        qpos = self.init_qpos + self.np_random.uniform(-0.1, 0.1, self.model.nq)
        while True:
            goal = self.np_random.uniform([-GOAL_RADIUS_M, 0.0], [GOAL_RADIUS_M, GOAL_RADIUS_M])
            if np.linalg.norm(goal) < GOAL_RADIUS_M:
                break
        qpos[-2:] = goal
        qvel = self.init_qvel + self.np_random.uniform(-0.005, 0.005, self.model.nv)
        qvel[-2:] = 0.0
        self.set_state(qpos, qvel)
        return self._get_obs()

    def _get_obs(self):
        q = self.data.qpos[:NUM_LINKS]
        parts = [np.cos(q), np.sin(q), self.data.qpos[NUM_LINKS:], self.data.qvel[:NUM_LINKS],
                 self.get_body_com("fingertip") - self.get_body_com("target")]
        if self.reward_kind == "sparse":
            parts.append([self._step / self.horizon])
        return np.concatenate(parts).astype(np.float64)
