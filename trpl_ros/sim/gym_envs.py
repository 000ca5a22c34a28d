"""Step-based Gymnasium environments of the tasks (for the PPO and TRPL baselines).

Action: 7 normalized torques in [-1, 1], scaled by ``TORQUE_SCALE_NM`` = 10 N m, plus the
gravity compensation g(q) the policy does not have to learn (as in the thesis); the sum is
clipped to the torque limits and held for one control step. The policy's torque (what the
energy terms score) is therefore 10 * action wherever the limits do not bind. Observation: the
task's full observation (box pushing: the thesis' 28-D q, qd, box position, box quaternion,
goal position, goal quaternion). Episodes truncate at the task's horizon and terminate when the
simulation diverges; the last step's info has ``is_success``. ``reset(options={"context":
c})`` fixes the context.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pinocchio

from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import make_task

TORQUE_SCALE_NM = 10.0
"""Torque of a unit action, N m."""


class PandaTorqueEnv(gym.Env):
    """A task as a torque-controlled Gymnasium environment.

    Parameters
    ----------
    task : str
        Task name of ``trpl_ros.sim.tasks.make_task``.
    **task_overrides
        Keyword overrides of the task's defaults.
    """

    metadata = {"render_modes": []}

    def __init__(self, task: str = "reach_dense", **task_overrides):
        self.task = make_task(task, **task_overrides)
        self.sim = PandaSim(self.task)
        self._pin_data = self.sim.pin_model.createData()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        context = None if not options else options.get("context")
        obs = self.sim.reset(context, rng=self.np_random)
        return obs, {"context": self.sim.context.copy()}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (7,):
            raise ValueError(f"action: expected shape [7] (normalized torques), got {list(action.shape)}")
        action = np.clip(action, -1.0, 1.0)
        q, _ = self.sim.state()
        gravity = pinocchio.computeGeneralizedGravity(self.sim.pin_model, self._pin_data, q)
        out = self.sim.step(TORQUE_SCALE_NM * action + gravity)
        info = dict(out.info)
        if out.terminated or out.truncated:
            info["is_success"] = bool(info.get("success", False))
        return out.obs, out.reward, out.terminated, out.truncated, info
