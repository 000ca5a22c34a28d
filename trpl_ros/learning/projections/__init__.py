"""Differentiable trust-region projection layers for Gaussian policies (TRPL; thesis ch. 3).

``project(kind, mean, cov, old_mean, old_cov, mean_bound, cov_bound, diag=True)`` projects every
state's Gaussian onto a KL, W2 or Frobenius trust region around the old policy, for diagonal
(variances ``[*B, d]``) or full (``[*B, d, d]``) covariances, in float64, exactly, with gradients.
See ``docs/projections.md`` for the maths, conventions and measured speed.
"""

from trpl_ros.learning.projections.distances import (cov_distance, gaussian_entropy, gaussian_kl,
                                                     mean_distance)
from trpl_ros.learning.projections.entropy_control import entropy_control, target_entropy
from trpl_ros.learning.projections.trust_region_layer import (ProjectionStats, project,
                                                              project_with_stats)
from trpl_ros.learning.projections.trust_region_loss import trust_region_loss

__all__ = [
    "ProjectionStats",
    "cov_distance",
    "entropy_control",
    "gaussian_entropy",
    "gaussian_kl",
    "mean_distance",
    "project",
    "project_with_stats",
    "target_entropy",
    "trust_region_loss",
]
