"""Per-state trust-region distances between a new Gaussian and an old one (thesis sec. 3.2).

Each measure splits into a mean part and a covariance part, both measured against the *old*
distribution (the reference), and each projection enforces exactly these numbers:

=========  ==========================================  =============================================
kind       mean part  ``d_mean``                       covariance part ``d_cov``
=========  ==========================================  =============================================
``kl``     0.5 (mu-mu_o)^T Sigma_o^-1 (mu-mu_o)        0.5 [tr(Sigma_o^-1 Sigma) - d + log|Sigma_o|/|Sigma|]
``w2``     (mu-mu_o)^T Sigma_o^-1 (mu-mu_o)            tr(I + Sigma_o^-1 Sigma - 2 Sigma_o^-1/2 Sigma^1/2)
``frob``   (mu-mu_o)^T Sigma_o^-1 (mu-mu_o)            ||Sigma - Sigma_o||_F^2
=========  ==========================================  =============================================

The KL parts are the two parts of the reverse KL, ``KL(new || old)``, the divergence the KL
trust region bounds. The W2 part is the Wasserstein distance in the old covariance's metric
under the commuting assumption (thesis eq. 3.8/3.9). With ``S = Sigma^1/2`` and ``S_o`` the
symmetric roots it equals ``||S_o^-1 (S - S_o)||_F^2 = ||L_o^-1 (S - S_o)||_F^2`` (``L_o`` the
Cholesky factor of ``Sigma_o``), a squared norm, so it is never negative; for diagonal
covariances it is ``sum_i (sigma_i - sigma_o,i)^2 / sigma_o,i^2``.

All maths runs in float64; results come back in the new distribution's dtype.
"""

from __future__ import annotations

import math

import torch

from trpl_ros.learning.projections import _checks
from trpl_ros.learning.projections.linalg import (cholesky, kl_kernel, sqrtm_spd, whiten_left,
                                                   whiten_vector)

_F64 = torch.float64


# --- float64 kernels; full-covariance ones take the old Cholesky factor, computed once ---------

def mahalanobis_sq(mean: torch.Tensor, old_mean: torch.Tensor, old_cov: torch.Tensor,
                   chol_old: torch.Tensor | None, diag: bool) -> torch.Tensor:
    """``(mu - mu_o)^T Sigma_o^-1 (mu - mu_o)`` [*B]."""
    delta = mean - old_mean
    if diag:
        return (delta.square() / old_cov).sum(-1)
    return whiten_vector(chol_old, delta).square().sum(-1)


def kl_cov_part(cov: torch.Tensor, old_cov: torch.Tensor, chol_old: torch.Tensor | None,
                diag: bool) -> torch.Tensor:
    """``0.5 [tr(Sigma_o^-1 Sigma) - d + log |Sigma_o| / |Sigma|]`` [*B].

    Full covariance: with ``M = L_o^-1 L`` (lower triangular, ``L L^T = Sigma``) the bracket is
    ``sum_i (M_ii^2 - 1 - log M_ii^2) + sum_{i>j} M_ij^2``: a sum of non-negative terms, so it
    stays accurate when the divergence is tiny.
    """
    if diag:
        return 0.5 * kl_kernel(cov / old_cov - 1.0).sum(-1)
    chol, ok = cholesky(cov)
    if not bool(ok.all()):
        raise ValueError(f"cov: expected SPD matrices [*B, d, d]; {int((~ok).sum())} are not "
                         "(Cholesky failed)")
    return kl_from_relative_factor(whiten_left(chol_old, chol))


def kl_from_relative_factor(rel: torch.Tensor) -> torch.Tensor:
    """``KL_cov`` [*B] from ``M = L_o^-1 L`` [*B, d, d] (lower triangular, positive diagonal)."""
    diag_sq = torch.diagonal(rel, dim1=-2, dim2=-1).square()
    off_diag = torch.tril(rel, diagonal=-1).square().sum((-2, -1))
    return 0.5 * (kl_kernel(diag_sq - 1.0).sum(-1) + off_diag)


def w2_cov_part(cov: torch.Tensor, old_cov: torch.Tensor, chol_old: torch.Tensor | None,
                diag: bool, old_sqrt: torch.Tensor | None = None) -> torch.Tensor:
    """``||S_o^-1 (S - S_o)||_F^2`` [*B], S the symmetric root of Sigma."""
    if diag:
        return (cov.sqrt() - old_cov.sqrt()).square().div(old_cov).sum(-1)
    if old_sqrt is None:
        old_sqrt = sqrtm_spd(old_cov)
    return whiten_left(chol_old, sqrtm_spd(cov) - old_sqrt).square().sum((-2, -1))


def frob_cov_part(cov: torch.Tensor, old_cov: torch.Tensor, diag: bool) -> torch.Tensor:
    """``||Sigma - Sigma_o||_F^2`` [*B]."""
    diff = (cov - old_cov).square()
    return diff.sum(-1) if diag else diff.sum((-2, -1))


def cov_part(kind: str, cov: torch.Tensor, old_cov: torch.Tensor, chol_old: torch.Tensor | None,
             diag: bool) -> torch.Tensor:
    if kind == "kl":
        return kl_cov_part(cov, old_cov, chol_old, diag)
    if kind == "w2":
        return w2_cov_part(cov, old_cov, chol_old, diag)
    return frob_cov_part(cov, old_cov, diag)


def mean_part(kind: str, mean: torch.Tensor, old_mean: torch.Tensor, old_cov: torch.Tensor,
              chol_old: torch.Tensor | None, diag: bool) -> torch.Tensor:
    maha = mahalanobis_sq(mean, old_mean, old_cov, chol_old, diag)
    return 0.5 * maha if kind == "kl" else maha


def old_cholesky(old_cov: torch.Tensor, diag: bool, name: str = "old_cov") -> torch.Tensor | None:
    """Cholesky factor of the old covariances (None for diag); raises if one is not SPD."""
    if diag:
        if not bool((old_cov > 0).all()) or not bool(torch.isfinite(old_cov.sum())):
            raise ValueError(f"{name}: expected positive variances [*B, d]")
        return None
    chol, ok = cholesky(old_cov)
    if not bool(ok.all()):
        raise ValueError(f"{name}: expected SPD matrices [*B, d, d]; {int((~ok).sum())} are not "
                         "(Cholesky failed)")
    return chol


# --- public API ---------------------------------------------------------------------------------

def mean_distance(kind: str, mean: torch.Tensor, old_mean: torch.Tensor, old_cov: torch.Tensor,
                  diag: bool = True) -> torch.Tensor:
    """Mean part of the trust-region distance of ``kind`` (see the module table).

    Parameters
    ----------
    kind : {"kl", "w2", "frob"}
    mean, old_mean : Tensor, shape [*B, d]
    old_cov : Tensor, shape [*B, d] (variances, diag=True) or [*B, d, d] (SPD, diag=False)

    Returns
    -------
    Tensor, shape [*B], in ``mean``'s dtype.
    """
    _checks.check_kind(kind)
    mean = _checks.check_mean("mean", mean)
    old_mean = _checks.check_same_shape("old_mean", old_mean, mean)
    old_cov = _checks.check_cov("old_cov", old_cov, mean.shape[:-1], mean.shape[-1], diag)
    old_cov64 = old_cov.to(_F64)
    chol_old = old_cholesky(old_cov64, diag)
    out = mean_part(kind, mean.to(_F64), old_mean.to(_F64), old_cov64, chol_old, diag)
    return out.to(mean.dtype)


def cov_distance(kind: str, cov: torch.Tensor, old_cov: torch.Tensor,
                 diag: bool = True) -> torch.Tensor:
    """Covariance part of the trust-region distance of ``kind`` (see the module table).

    Parameters
    ----------
    kind : {"kl", "w2", "frob"}
    cov, old_cov : Tensor, shape [*B, d] (variances, diag=True) or [*B, d, d] (SPD, diag=False)

    Returns
    -------
    Tensor, shape [*B], in ``cov``'s dtype.
    """
    _checks.check_kind(kind)
    cov = _checks._check_tensor("cov", cov)
    if cov.dim() < (1 if diag else 2):
        raise ValueError(f"cov: expected {'[*B, d]' if diag else '[*B, d, d]'}, got {tuple(cov.shape)}")
    batch_shape = cov.shape[:-1] if diag else cov.shape[:-2]
    old_cov = _checks.check_cov("old_cov", old_cov, batch_shape, cov.shape[-1], diag)
    if not diag:
        _checks.check_cov("cov", cov, batch_shape, cov.shape[-1], diag)
    cov64, old_cov64 = cov.to(_F64), old_cov.to(_F64)
    chol_old = old_cholesky(old_cov64, diag)
    if diag and not bool((cov64 > 0).all()):
        raise ValueError("cov: expected positive variances [*B, d]")
    return cov_part(kind, cov64, old_cov64, chol_old, diag).to(cov.dtype)


def gaussian_kl(mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor, old_cov: torch.Tensor,
                diag: bool = True) -> torch.Tensor:
    """Per-state ``KL(old || new)`` in nats: the forward KL that ``policy/kl_max`` reports.

    ``KL(old||new) = 0.5 [(mu - mu_o)^T Sigma^-1 (mu - mu_o) + tr(Sigma^-1 Sigma_o) - d
    + log |Sigma| / |Sigma_o|]``. Note the direction: the KL *projection* bounds the reverse
    ``KL(new || old)``, which is ``mean_distance("kl", ...) + cov_distance("kl", ...)``; for the
    forward direction swap the arguments of those, as this function does.

    Parameters
    ----------
    mean, old_mean : Tensor, shape [*B, d]
    cov, old_cov : Tensor, shape [*B, d] (variances, diag=True) or [*B, d, d] (SPD, diag=False)

    Returns
    -------
    Tensor, shape [*B], in ``mean``'s dtype.
    """
    mean = _checks.check_mean("mean", mean)
    old_mean = _checks.check_same_shape("old_mean", old_mean, mean)
    cov = _checks.check_cov("cov", cov, mean.shape[:-1], mean.shape[-1], diag)
    old_cov = _checks.check_cov("old_cov", old_cov, mean.shape[:-1], mean.shape[-1], diag)
    cov64, old_cov64 = cov.to(_F64), old_cov.to(_F64)
    chol_new = old_cholesky(cov64, diag, name="cov")
    if diag:
        old_cholesky(old_cov64, diag)
    kl = (mean_part("kl", old_mean.to(_F64), mean.to(_F64), cov64, chol_new, diag)
          + kl_cov_part(old_cov64, cov64, chol_new, diag))
    return kl.to(mean.dtype)


def gaussian_entropy(cov: torch.Tensor, diag: bool = True) -> torch.Tensor:
    """Differential entropy ``0.5 log |2 pi e Sigma|`` in nats.

    Parameters
    ----------
    cov : Tensor, shape [*B, d] (variances, diag=True) or [*B, d, d] (SPD, diag=False)

    Returns
    -------
    Tensor, shape [*B], in ``cov``'s dtype.
    """
    cov = _checks._check_tensor("cov", cov)
    if cov.dim() < 1 or (not diag and (cov.dim() < 2 or cov.shape[-1] != cov.shape[-2])):
        raise ValueError(f"cov: expected {'[*B, d]' if diag else '[*B, d, d]'}, got {tuple(cov.shape)}")
    return entropy64(cov.to(_F64), diag).to(cov.dtype)


def entropy64(cov: torch.Tensor, diag: bool) -> torch.Tensor:
    dim = cov.shape[-1]
    if diag:
        half_logdet = 0.5 * cov.log().sum(-1)
    else:
        chol = old_cholesky(cov, diag, name="cov")
        half_logdet = torch.diagonal(chol, dim1=-2, dim2=-1).log().sum(-1)
    return 0.5 * dim * math.log(2.0 * math.pi * math.e) + half_logdet
