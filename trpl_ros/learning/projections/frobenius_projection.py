"""Frobenius covariance projection (thesis eq. 3.7, app. A.2.3).

``argmin ||Sigma~ - Sigma||_F^2  s.t.  ||Sigma~ - Sigma_o||_F^2 <= eps``:
``Sigma~ = (Sigma + eta Sigma_o) / (1 + eta)``, ``eta = sqrt(||Sigma - Sigma_o||_F^2 / eps) - 1``.
A convex combination of SPD matrices, so the result is SPD whatever eta is.
"""

from __future__ import annotations

import torch

from trpl_ros.learning.projections._interpolation import interpolate, shrink_factor
from trpl_ros.learning.projections.distances import frob_cov_part


def project_frobenius_cov(cov: torch.Tensor, old_cov: torch.Tensor, bound: torch.Tensor,
                          diag: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Projected covariances, the unprojected distances [n] and the violation mask [n].

    Parameters
    ----------
    cov, old_cov : Tensor, shape [n, d] (variances) or [n, d, d] (SPD), float64
    bound : Tensor, shape [n]
        ``eps_Sigma``.
    """
    dist = frob_cov_part(cov, old_cov, diag)
    factor, mask = shrink_factor(dist, bound)
    return interpolate(cov, old_cov, factor), dist, mask
