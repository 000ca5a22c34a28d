"""Trust-region regression loss (thesis Algorithm 2, line 8; eq. 3.12).

The projection makes the *projected* policy satisfy the bound, but the network behind it is
what gets rolled out next epoch. The penalty ``E_s d(pi_theta(s), stopgrad pi~(s))`` pulls the
raw network towards its own projection, so no stack of old policies is needed.
"""

from __future__ import annotations

import torch

from trpl_ros.learning.projections import _checks, _small_diag
from trpl_ros.learning.projections.distances import cov_distance, mean_distance


def trust_region_loss(kind: str, mean: torch.Tensor, cov: torch.Tensor, proj_mean: torch.Tensor,
                      proj_cov: torch.Tensor, diag: bool = True) -> torch.Tensor:
    """``mean_s [d_mean + d_cov](pi_theta(s), stopgrad pi~(s))``, a scalar; multiply by alpha.

    The projected distribution is the reference (the "old" slot of :func:`mean_distance` and
    :func:`cov_distance`) and is detached here, so the gradient reaches only ``mean`` and ``cov``.

    Parameters
    ----------
    kind : {"kl", "w2", "frob"}
    mean, proj_mean : Tensor, shape [*B, d]
    cov, proj_cov : Tensor, shape [*B, d] (variances, diag=True) or [*B, d, d] (SPD, diag=False)

    Returns
    -------
    Tensor, shape [], in ``mean``'s dtype.
    """
    proj_mean, proj_cov = proj_mean.detach(), proj_cov.detach()
    if diag and isinstance(mean, torch.Tensor) and isinstance(cov, torch.Tensor) and mean.dim() >= 1:
        _checks.check_kind(kind)
        shape = mean.shape
        if (cov.shape == shape and proj_mean.shape == shape and proj_cov.shape == shape
                and _small_diag.applies(mean, cov, proj_mean, proj_cov, diag)
                and mean.is_floating_point() and cov.is_floating_point()):
            return _small_diag.trust_region_loss_small(kind, mean, cov, proj_mean, proj_cov)
    dist = (mean_distance(kind, mean, proj_mean, proj_cov, diag)
            + cov_distance(kind, cov, proj_cov, diag).to(mean.dtype))
    return dist.mean()
