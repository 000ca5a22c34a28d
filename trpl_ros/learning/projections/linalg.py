"""Batched float64 linear algebra the projections share: whitening by the old covariance, the
symmetric matrix square root with a gap-free backward, and the divergence kernel x - 1 - log x.

Whitening. With ``Sigma_old = L_old L_old^T`` (Cholesky), ``W = L_old^-1 Sigma L_old^-T`` is the
new covariance seen in the old one's metric; every distance here is a function of such whitened
quantities, which keeps them well scaled even when the variances span 1e-10 .. 1e4.
"""

from __future__ import annotations

import torch


def symmetrize(matrix: torch.Tensor) -> torch.Tensor:
    """``(A + A^T) / 2`` over the last two axes; exact for an already symmetric input."""
    return 0.5 * (matrix + matrix.transpose(-1, -2))


def cholesky(matrix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Lower Cholesky factors ``[*B, d, d]`` and a ``[*B]`` mask of the matrices that are SPD.

    Failed factorizations are replaced by the identity so downstream maths stays finite; callers
    use the mask to fall back for those states.
    """
    factor, info = torch.linalg.cholesky_ex(matrix)
    ok = (info == 0) & torch.isfinite(factor.sum((-2, -1)))
    if not bool(ok.all()):
        eye = torch.eye(matrix.shape[-1], dtype=matrix.dtype, device=matrix.device)
        factor = torch.where(ok[..., None, None], factor, eye)
    return factor, ok


def whiten_vector(chol_old: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
    """``L_old^-1 v`` for ``v [*B, d]``; its squared norm is ``v^T Sigma_old^-1 v``."""
    return torch.linalg.solve_triangular(chol_old, vector.unsqueeze(-1), upper=False).squeeze(-1)


def whiten_left(chol_old: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """``L_old^-1 A`` for ``A [*B, d, d]``."""
    return torch.linalg.solve_triangular(chol_old, matrix, upper=False)


def whiten_both(chol_old: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """``L_old^-1 A L_old^-T`` symmetrized, for symmetric ``A [*B, d, d]``."""
    left = whiten_left(chol_old, matrix)
    return symmetrize(whiten_left(chol_old, left.transpose(-1, -2)))


def kl_kernel(ratio_minus_one: torch.Tensor) -> torch.Tensor:
    """``x - 1 - log x`` at ``x = 1 + y``, written as ``y - log1p(y)`` so that tiny divergences
    (``eps`` down to 1e-8, where ``y`` is about 1e-4) keep full relative precision."""
    return ratio_minus_one - torch.log1p(ratio_minus_one)


class _SymmetricSqrt(torch.autograd.Function):
    """``S = Sigma^1/2``, the symmetric positive root, by ``eigh``.

    Backward solves the Sylvester equation ``S dS + dS S = dSigma`` in the eigenbasis:
    ``dS'_ij = dSigma'_ij / (s_i + s_j)``. Unlike differentiating through ``eigh`` (which divides
    by eigenvalue gaps and is NaN for repeated eigenvalues, e.g. isotropic covariances), this
    only divides by sums of positive roots.
    """

    @staticmethod
    def forward(ctx, matrix: torch.Tensor) -> torch.Tensor:
        eigvals, eigvecs = torch.linalg.eigh(matrix)
        roots = eigvals.clamp_min(0.0).sqrt()
        ctx.save_for_backward(roots, eigvecs)
        return symmetrize((eigvecs * roots.unsqueeze(-2)) @ eigvecs.transpose(-1, -2))

    @staticmethod
    def backward(ctx, grad_root: torch.Tensor) -> torch.Tensor:
        roots, eigvecs = ctx.saved_tensors
        grad_eig = eigvecs.transpose(-1, -2) @ symmetrize(grad_root) @ eigvecs
        denom = (roots.unsqueeze(-1) + roots.unsqueeze(-2)).clamp_min(torch.finfo(roots.dtype).tiny)
        return eigvecs @ (grad_eig / denom) @ eigvecs.transpose(-1, -2)


def sqrtm_spd(matrix: torch.Tensor) -> torch.Tensor:
    """Symmetric square root ``[*B, d, d]`` of SPD ``matrix [*B, d, d]``, differentiable.

    This is the true root ``S S = Sigma`` (thesis ch. 3 footnote 1), not a Cholesky factor.
    """
    return _SymmetricSqrt.apply(matrix)
