"""Mean projection, identical for all three measures (thesis eq. 3.6, app. A.2.2).

``argmin_mu~ (mu - mu~)^T Sigma_o^-1 (mu - mu~)  s.t.  d_mean(mu~, mu_o) <= eps_mu`` with
``d_mean`` the Mahalanobis distance under ``Sigma_o`` (times 0.5 for the KL, where it is the
mean part of the divergence). Solution: ``mu~ = (mu + w mu_o) / (1 + w)``,
``w = sqrt(d_mean / eps_mu) - 1``.
"""

from __future__ import annotations

import torch

from trpl_ros.learning.projections._interpolation import interpolate, shrink_factor


def project_mean(mean: torch.Tensor, old_mean: torch.Tensor, dist: torch.Tensor,
                 bound: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Projected means [n, d] and the [n] mask of states that violated the bound.

    Parameters
    ----------
    mean, old_mean : Tensor, shape [n, d], float64
    dist : Tensor, shape [n]
        ``d_mean(mean, old_mean)`` of the measure in use.
    bound : Tensor, shape [n]
        ``eps_mu``.
    """
    factor, mask = shrink_factor(dist, bound)
    return interpolate(mean, old_mean, factor), mask
