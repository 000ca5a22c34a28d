"""W2 covariance projection in the old covariance's metric (thesis eq. 3.9, app. A.2.4).

Under the commuting assumption (exact for diagonal covariances) the trust region is a ball of
``||L_o^-1 (S~ - S_o)||_F^2`` around the old root ``S_o`` and the objective is the same norm to
``S``, so the projection interpolates the *symmetric square roots*:
``S~ = (S + eta S_o) / (1 + eta)``, ``eta = sqrt(d_cov / eps) - 1``, ``Sigma~ = S~ S~``.

The square roots are the symmetric ones, ``S = U diag(sqrt(lambda)) U^T`` from ``eigh``
(thesis ch. 3 footnote 1), never Cholesky factors; their backward is the Sylvester solve in
``linalg.sqrtm_spd``. Callers pass covariances, not roots.
"""

from __future__ import annotations

import torch

from trpl_ros.learning.projections._interpolation import interpolate, shrink_factor
from trpl_ros.learning.projections.linalg import sqrtm_spd, symmetrize, whiten_left


def project_w2_cov(cov: torch.Tensor, old_cov: torch.Tensor, chol_old: torch.Tensor | None,
                   bound: torch.Tensor, diag: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Projected covariances, the unprojected distances [n] and the violation mask [n].

    Parameters
    ----------
    cov, old_cov : Tensor, shape [n, d] (variances) or [n, d, d] (SPD), float64
    chol_old : Tensor, shape [n, d, d], or None for diag
        Cholesky factor of ``old_cov``.
    bound : Tensor, shape [n]
        ``eps_Sigma``.
    """
    if diag:
        std, old_std = cov.sqrt(), old_cov.sqrt()
        dist = (std - old_std).square().div(old_cov).sum(-1)
        factor, mask = shrink_factor(dist, bound)
        return interpolate(std, old_std, factor).square(), dist, mask
    root, old_root = sqrtm_spd(cov), sqrtm_spd(old_cov)
    dist = whiten_left(chol_old, root - old_root).square().sum((-2, -1))
    factor, mask = shrink_factor(dist, bound)
    proj_root = interpolate(root, old_root, factor)
    return symmetrize(proj_root @ proj_root), dist, mask
