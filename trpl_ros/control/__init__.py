"""The control law, without ROS: PD + gravity torques, trajectory sampling, Ruckig limiting."""

from trpl_ros.control.pd_gravity import (
    DEFAULT_CONTROL_DT_S,
    GAINS_1KHZ,
    GAINS_100HZ,
    GAINS_DEFAULT,
    GAINS_THESIS_50HZ,
    PDGains,
    PDGravityController,
)
from trpl_ros.control.ruckig_filter import RuckigFilter, plan_move
from trpl_ros.control.trajectory_sampler import TrajectorySampler

__all__ = [
    "DEFAULT_CONTROL_DT_S",
    "GAINS_1KHZ",
    "GAINS_100HZ",
    "GAINS_DEFAULT",
    "GAINS_THESIS_50HZ",
    "PDGains",
    "PDGravityController",
    "RuckigFilter",
    "TrajectorySampler",
    "plan_move",
]
