"""The trust-region projection layer (thesis Algorithm 3, lines 1-9): project every state's
Gaussian onto ``d_mean <= eps_mu`` and ``d_cov <= eps_Sigma`` around the old policy.

States inside a bound pass through that part unchanged (bit-identical); the others are projected
in closed form (mean, Frobenius, W2) or by the batched dual solve (KL). All maths in float64;
the outputs come back in the input dtype. Everything is differentiable w.r.t. ``mean`` and
``cov``; ``old_mean`` and ``old_cov`` are treated as constants.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from trpl_ros.learning.projections import _checks, _small_diag, _small_full
from trpl_ros.learning.projections.distances import mean_part, old_cholesky
from trpl_ros.learning.projections.frobenius_projection import project_frobenius_cov
from trpl_ros.learning.projections.kl_projection import project_kl_cov
from trpl_ros.learning.projections.linalg import cholesky, symmetrize
from trpl_ros.learning.projections.mean_projection import project_mean
from trpl_ros.learning.projections.wasserstein_projection import project_w2_cov

_F64 = torch.float64


@dataclass(frozen=True)
class ProjectionStats:
    """Counts from one call of :func:`project_with_stats`."""

    n_states: int
    mean_projected: int
    """States whose mean violated ``eps_mu`` and was projected."""
    cov_projected: int
    """States whose covariance violated ``eps_Sigma`` and was projected."""
    fallbacks: int
    """States whose new distribution was unusable (non-finite, not SPD) or whose projection came
    out non-finite; they get the old mean and covariance."""
    unconverged: int
    """KL only: states whose dual solve hit the iteration cap; they keep a feasible, slightly
    conservative interpolation (the solver's bracket end)."""
    solver_iterations: int
    """KL only: iterations of the batched dual solve (0 for closed forms): the fixed Halley
    steps, plus those of the bracketing solver if the exactness guard sent states there."""

    @property
    def mean_projected_fraction(self) -> float:
        return self.mean_projected / max(self.n_states, 1)

    @property
    def cov_projected_fraction(self) -> float:
        return self.cov_projected / max(self.n_states, 1)

    def as_dict(self, prefix: str = "projection/") -> dict[str, float]:
        """Namespaced scalars for logging."""
        return {
            f"{prefix}mean_projected_fraction": self.mean_projected_fraction,
            f"{prefix}cov_projected_fraction": self.cov_projected_fraction,
            f"{prefix}fallbacks": float(self.fallbacks),
            f"{prefix}unconverged": float(self.unconverged),
            f"{prefix}solver_iterations": float(self.solver_iterations),
        }


def _finite_rows(*tensors: torch.Tensor) -> torch.Tensor:
    """[n] mask of rows whose entries are all finite (a NaN or inf makes the row sum non-finite)."""
    total = 0.0
    for tensor in tensors:
        total = total + tensor.flatten(1).sum(-1)
    return torch.isfinite(total)


def project_with_stats(kind: str, mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor,
                       old_cov: torch.Tensor, mean_bound, cov_bound, diag: bool = True
                       ) -> tuple[torch.Tensor, torch.Tensor, ProjectionStats]:
    """:func:`project` plus a :class:`ProjectionStats` of what it did."""
    kind = _checks.check_kind(kind)
    mean = _checks.check_mean("mean", mean)
    batch_shape, dim = mean.shape[:-1], mean.shape[-1]
    cov = _checks.check_cov("cov", cov, batch_shape, dim, diag)
    old_mean = _checks.check_same_shape("old_mean", old_mean, mean)
    old_cov = _checks.check_cov("old_cov", old_cov, batch_shape, dim, diag)
    if _small_diag.applies(mean, cov, old_mean, old_cov, diag):
        proj_mean, proj_cov, counts = _small_diag.project_small(kind, mean, cov, old_mean, old_cov,
                                                                mean_bound, cov_bound)
        return proj_mean, proj_cov, ProjectionStats(**counts)
    if _small_full.applies(kind, mean, cov, old_mean, old_cov, diag):
        proj_mean, proj_cov, counts = _small_full.project_small_full(kind, mean, cov, old_mean, old_cov,
                                                                     mean_bound, cov_bound)
        return proj_mean, proj_cov, ProjectionStats(**counts)
    eps_mu = _checks.check_bound("mean_bound", mean_bound, batch_shape, mean).reshape(-1)
    eps_cov = _checks.check_bound("cov_bound", cov_bound, batch_shape, mean).reshape(-1)

    cov_tail = (dim,) if diag else (dim, dim)
    mean_in, cov_in = mean.reshape(-1, dim), cov.reshape(-1, *cov_tail)
    old_mean64 = old_mean.reshape(-1, dim).detach().to(_F64)
    old_cov64 = old_cov.reshape(-1, *cov_tail).detach().to(_F64)
    if not diag:
        old_cov64 = symmetrize(old_cov64)
    if not bool(torch.isfinite(old_mean64.sum())):
        raise ValueError("old_mean: expected finite values [*B, d]")
    chol_old = old_cholesky(old_cov64, diag)

    mean64, cov64 = mean_in.to(_F64), cov_in.to(_F64)
    if not diag:
        cov64 = symmetrize(cov64)
    usable = _finite_rows(mean64.detach(), cov64.detach())
    chol_new = None
    if diag:
        usable = usable & (cov64.detach().amin(-1) > 0)
    elif kind != "frob":  # the Frobenius maths never factorizes Sigma; SPD-ness is the caller's
        with torch.no_grad():  # a mask and the KL's value; its gradient is written out
            chol_new, spd = cholesky(torch.where(usable[:, None, None], cov64, old_cov64))
        usable = usable & spd
    if not bool(usable.all()):  # compute on the old values there: forward and backward stay finite
        mean64 = torch.where(usable[:, None], mean64, old_mean64)
        cov64 = torch.where(usable.reshape(-1, *([1] * len(cov_tail))), cov64, old_cov64)
        if chol_new is not None:
            chol_new = torch.where(usable[:, None, None], chol_new, chol_old)

    dist_mu = mean_part(kind, mean64, old_mean64, old_cov64, chol_old, diag)
    proj_mean64, mean_mask = project_mean(mean64, old_mean64, dist_mu, eps_mu)
    iterations, unconverged = 0, 0
    if kind == "frob":
        proj_cov64, _, cov_mask = project_frobenius_cov(cov64, old_cov64, eps_cov, diag)
    elif kind == "w2":
        proj_cov64, _, cov_mask = project_w2_cov(cov64, old_cov64, chol_old, eps_cov, diag)
    else:
        proj_cov64, _, cov_mask, info, _ = project_kl_cov(cov64, old_cov64, chol_old, eps_cov, diag,
                                                            chol_new)
        iterations, unconverged = info.iterations, info.unconverged

    keep = usable & _finite_rows(proj_mean64.detach(), proj_cov64.detach())
    cov_shape = (-1,) + (1,) * len(cov_tail)
    out_mean = torch.where(mean_mask[:, None], proj_mean64.to(mean.dtype), mean_in)
    out_cov = torch.where(cov_mask.reshape(cov_shape), proj_cov64.to(cov.dtype), cov_in)
    if not bool(keep.all()):
        out_mean = torch.where(keep[:, None], out_mean, old_mean.reshape(-1, dim).detach().to(mean.dtype))
        out_cov = torch.where(keep.reshape(cov_shape), out_cov,
                              old_cov.reshape(-1, *cov_tail).detach().to(cov.dtype))
    stats = ProjectionStats(
        n_states=len(usable),
        mean_projected=int((mean_mask & keep).sum()),
        cov_projected=int((cov_mask & keep).sum()),
        fallbacks=int((~keep).sum()),
        unconverged=unconverged,
        solver_iterations=iterations,
    )
    return out_mean.reshape(mean.shape), out_cov.reshape(cov.shape), stats


def project(kind: str, mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor,
            old_cov: torch.Tensor, mean_bound, cov_bound, diag: bool = True
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Project each state's Gaussian onto the trust region of ``kind`` around the old one.

    Parameters
    ----------
    kind : {"kl", "w2", "frob"}
        The measure; its mean and covariance parts are :func:`mean_distance` and
        :func:`cov_distance` (KL: the reverse ``KL(new || old)``).
    mean, old_mean : Tensor, shape [*B, d]
    cov, old_cov : Tensor, shape [*B, d] (variances, diag=True) or [*B, d, d] (SPD, diag=False)
        For W2 these are covariances as well; the symmetric roots are taken internally.
    mean_bound, cov_bound : float or Tensor broadcastable to [*B]
        ``eps_mu`` and ``eps_Sigma``, > 0.
    diag : bool
        Covariance representation, see ``cov``.

    Returns
    -------
    proj_mean : Tensor, shape [*B, d]
    proj_cov : Tensor, same shape as ``cov``
        In the input dtypes. In float64 the projected distances satisfy the bounds to rounding
        (mean: relative 1e-12; KL covariance: the solver's guard accepts
        ``|KL/eps - 1| <= 1e-10``, its bracketing fallback stops at 1e-12).
        States inside a bound keep that part bit-identical; unusable new states (non-finite,
        not SPD) get the old distribution (counted by :func:`project_with_stats`).
    """
    proj_mean, proj_cov, _ = project_with_stats(kind, mean, cov, old_mean, old_cov, mean_bound,
                                                cov_bound, diag)
    return proj_mean, proj_cov


def warm_up() -> float:
    """Load (or, on a machine's first use, compile: about 20 s for the diagonal kernels and some
    30 s more for the full-covariance ones) every kernel of the CPU small-batch paths, so that no
    training step or test pays for it; returns the seconds it took. ``make test`` and
    ``make demo`` call it first (``make warm``)."""
    import time

    t0 = time.perf_counter()
    _small_diag.warm_up()
    _small_full.warm_up()
    return time.perf_counter() - t0
