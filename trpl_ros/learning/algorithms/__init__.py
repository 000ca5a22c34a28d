"""On-policy updates: one ``policy_update`` with a pluggable surrogate (``ppo`` | ``trpl``)."""

from trpl_ros.learning.algorithms.batch import OnPolicyBatch
from trpl_ros.learning.algorithms.gae import gae
from trpl_ros.learning.algorithms.ppo import ppo_surrogate
from trpl_ros.learning.algorithms.reward_scaling import RewardScaler
from trpl_ros.learning.algorithms.surrogate import SurrogateOutput
from trpl_ros.learning.algorithms.update import (SURROGATES, Optimizers, explained_variance, make_optimizers,
                                                 policy_update, value_loss)

__all__ = ["OnPolicyBatch", "gae", "ppo_surrogate", "RewardScaler", "SurrogateOutput", "SURROGATES",
           "Optimizers", "explained_variance", "make_optimizers", "policy_update", "value_loss"]
