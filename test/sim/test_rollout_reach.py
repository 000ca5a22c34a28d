"""The reach task is solvable by MP weights, and ``evaluate`` is deterministic."""

import numpy as np

from trpl_ros.learning.mp import ProDMP
from trpl_ros.robot import HOME_Q
from trpl_ros.robot.kinematics import solve_ik
from trpl_ros.robot.models import load_models
from trpl_ros.sim.rollout import RolloutConfig, RolloutPool, evaluate
from trpl_ros.sim.tasks import make_task

PIN = load_models("reach")[1]


def _ik_goal_policy(obs):
    """ProDMP goal = IK of the goal point (context observation), basis weights zero."""
    params = np.zeros((obs.shape[0], 7, 4))
    for i, goal in enumerate(obs):
        params[i, :, -1] = solve_ik(PIN, goal, None, HOME_Q)
    return params.reshape(obs.shape[0], -1)


def test_an_ik_goal_primitive_solves_reach_and_evaluation_repeats_exactly():
    task = make_task("reach_sparse")
    mp = ProDMP(num_dof=7, num_basis=3, tau=1.0, alpha=25.0, dt=task.control_dt_s, max_time=task.duration_s)
    with RolloutPool(RolloutConfig(task="reach_sparse"), num_workers=0) as pool:
        first = evaluate(pool, _ik_goal_policy, mp, num_episodes=30, seed=5)
        again = evaluate(pool, _ik_goal_policy, mp, num_episodes=30, seed=5)
    assert first == again
    # The task's constants were chosen so that this plain policy is already (nearly) perfect.
    assert first["success_rate"] >= 0.95 and first["mean_final_error_m"] < 0.012
    assert first["diverged_rate"] == 0.0 and first["mean_final_rotation_error_rad"] == 0.0
    # sparse return = energy term over the episode + final distance and velocity terms
    assert first["mean_return"] < -2e-4 * first["mean_energy"]
