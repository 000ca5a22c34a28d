"""Two tiny continuous-control problems with known optima, for tests and smoke runs.

Importing this module registers them with Gymnasium:

- ``trpl_ros/ContextualBandit-v0``: one step; context c ~ U[-1, 1]^2, reward -||a - A c||^2
  with a fixed invertible A. The optimum is a = A c with return 0; a Gaussian policy
  N(mu(c), diag sigma^2) has expected return -E||mu(c) - A c||^2 - sum sigma^2.
- ``trpl_ros/PointMass-v0``: position p in R^2, p_0 ~ U[-1, 1]^2, velocity command
  a in [-1, 1]^2 (m/s), p' = p + dt_s a, reward -||p'||^2 (m^2), 20 steps then truncation. The
  optimum drives straight to the origin at full speed.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

BANDIT_MATRIX = np.array([[1.0, 0.5], [-0.5, 1.0]])
"""A of the contextual bandit (optimal action a* = A c)."""


class ContextualBandit(gym.Env):
    """One-step bandit; ``info['is_success']`` when ||a - A c|| < ``success_radius``."""

    def __init__(self, success_radius: float = 0.1):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-3.0, 3.0, (2,), np.float32)
        self.success_radius = success_radius
        self._context = np.zeros(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._context = self.np_random.uniform(-1.0, 1.0, 2)
        return self._context.astype(np.float32), {}

    def step(self, action):
        error = np.linalg.norm(np.asarray(action, np.float64) - BANDIT_MATRIX @ self._context)
        info = {"is_success": bool(error < self.success_radius)}
        return self._context.astype(np.float32), -float(error ** 2), True, False, info


class PointMass(gym.Env):
    """2-D point mass driven by velocity commands towards the origin."""

    def __init__(self, dt_s: float = 0.1, horizon: int = 20, success_radius_m: float = 0.05):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.dt_s, self.horizon, self.success_radius_m = dt_s, horizon, success_radius_m
        self._pos_m = np.zeros(2)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._pos_m = self.np_random.uniform(-1.0, 1.0, 2)
        self._t = 0
        return self._pos_m.astype(np.float32), {}

    def step(self, action):
        velocity = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        self._pos_m = self._pos_m + self.dt_s * velocity
        self._t += 1
        dist = float(np.linalg.norm(self._pos_m))
        truncated = self._t >= self.horizon
        info = {"is_success": dist < self.success_radius_m} if truncated else {}
        return self._pos_m.astype(np.float32), -dist ** 2, False, truncated, info


def _register() -> None:
    for env_id, entry in (("trpl_ros/ContextualBandit-v0", "ContextualBandit"), ("trpl_ros/PointMass-v0", "PointMass")):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{__name__}:{entry}")


_register()
