"""MuJoCo Panda simulation: robot model, tasks, Gymnasium environments, in-process rollouts.

Importing this package registers the step-based Gymnasium environments (``ENV_IDS``) and the
temporally sparse versions of Gymnasium envs (``SPARSE_ENV_IDS``); the environment module
itself (and MuJoCo) is only imported when one is made.
"""

import gymnasium as _gym

ENV_IDS = {
    "trpl_ros/PandaReachDense-v0": "reach_dense",
    "trpl_ros/PandaReachSparse-v0": "reach_sparse",
    "trpl_ros/PandaBoxPushingDense-v0": "box_pushing_dense",
    "trpl_ros/PandaBoxPushingTemporalSparse-v0": "box_pushing_temporal_sparse",
    "trpl_ros/PandaBoxPushingGoalSwitch-v0": "box_pushing_goal_switch",
}
"""Gymnasium id -> task name (``trpl_ros.sim.tasks.make_task``)."""

for _env_id, _task in ENV_IDS.items():
    if _env_id not in _gym.registry:
        _gym.register(id=_env_id, entry_point="trpl_ros.sim.gym_envs:PandaTorqueEnv", kwargs={"task": _task})

SPARSE_ENV_IDS = {"trpl_ros/ReacherSparse-v5": "Reacher-v5"}
"""Gymnasium id -> the env it makes temporally sparse (``sparse_reward.make_sparse``, sparse_sum)."""

for _env_id, _inner in SPARSE_ENV_IDS.items():
    if _env_id not in _gym.registry:
        _gym.register(id=_env_id, entry_point="trpl_ros.sim.sparse_reward:make_sparse", kwargs={"env_id": _inner})

REACHER5_ENV_IDS = {"trpl_ros/Reacher5-v0": "dense", "trpl_ros/Reacher5Sparse-v0": "sparse"}
"""Gymnasium id -> reward of the five-joint reacher (``sim.reacher5``, thesis appendix B.2.1)."""

for _env_id, _reward in REACHER5_ENV_IDS.items():
    if _env_id not in _gym.registry:
        _gym.register(id=_env_id, entry_point="trpl_ros.sim.reacher5:Reacher5Env", max_episode_steps=50,
                      kwargs={"reward": _reward})
