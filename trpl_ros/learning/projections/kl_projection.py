"""KL covariance projection (thesis eqs. 3.10/3.11, app. A.2.5), diagonal and full, batched.

Problem per state: ``argmin KL(Sigma~ || Sigma)  s.t.  KL_cov(Sigma~ || Sigma_o) <= eps``.
Its solution interpolates precisions, ``Lambda~ = (eta Lambda_o + Lambda) / (eta + 1)``, with
``eta* >= 0`` the root of the dual's derivative ``eps - KL_cov(Sigma~(eta) || Sigma_o)``.

Reduction to one scalar per state. Whiten by ``Sigma_o = L_o L_o^T``: ``W = L_o^-1 Sigma L_o^-T``
with eigenvalues ``rho_i`` (for diagonal covariances simply ``rho_i = sigma_i^2 / sigma_o,i^2``),
and write ``s = 1 / (1 + eta) in (0, 1]``. The whitened projected precision is
``W~^-1 = s W^-1 + (1 - s) I``, with eigenvalues ``t_i = 1 + s a_i``, ``a_i = 1 / rho_i - 1``, so
``KL(s) = 0.5 sum_i psi(t_i)``, ``psi(t) = log t + 1/t - 1``; ``kl_dual_solver`` finds ``s*``.

Diagonal covariances. ``sigma~^2 = sigma_o^2 / t`` at ``s*``. The whole map is one autograd
Function whose backward is written out: with ``w_i = a_i / t_i`` and the implicit derivative
``ds/da_j = -s w_j / (t_j sum_k w_k^2)`` (from ``KL(s*, a) = eps``), for an upstream gradient
``g``:

    dL/dsigma^2_j = s (g_j sigma~^2_j + c w_j) sigma~^2_j / sigma^4_j,
    c = -sum_i g_i sigma~^2_i w_i / sum_i w_i^2     (c = 0 where s* = 1: nothing was solved).

The forward is about twenty elementwise passes over ``[d, n]`` buffers (states along the fast
axis), the backward eight.

Full covariances. With ``L L^T = Sigma`` and ``M = L_o^-1 L`` (lower triangular), ``W = M M^T``,
and ``C = M^T M`` has the same eigenvalues. Then ``W~ = M B^-1 M^T`` with
``B = s I + (1 - s) C`` (eigenvalues ``q_i = s + (1 - s) rho_i >= min(s, rho_i)``), so

    Sigma~ = L_o W~ L_o^T = L B^-1 L^T = K K^T,   K = L L_B^-T,   B = L_B L_B^T:

one Cholesky, one triangular solve and one product, computed without an autograd graph. ``M``
gives the unprojected divergence without cancellation (``distances.kl_from_relative_factor``);
only the violating states pay for the eigenvalues (``eigvalsh`` of ``C``, no eigenvectors) that
the scalar solve needs. The gradient is written out (``_FullKLProjection``): with
``Lambda~ = s Lambda + (1 - s) Lambda_o`` (``Lambda = Sigma^-1``), ``D = Lambda - Lambda_o`` and
the implicit ``ds`` from ``KL(Sigma~(s, Sigma) || Sigma_o) = eps``
(``dKL = 0.5 <Sigma~ (Lambda~ - Lambda_o) Sigma~, dLambda~>``), an upstream (symmetrized)
gradient ``G`` maps to

    dL/dSigma = s Lambda (H - c P) Lambda,   H = Sigma~ G Sigma~,   P = Sigma~ D Sigma~,
    c = <H, D> / <P, D>                      (c = 0 where s* = 1: the identity),

two ``cholesky_inverse`` and six products; no eigenvectors, so it is well defined for repeated
eigenvalues (``<P, D> = s ||Sigma~^1/2 D Sigma~^1/2||_F^2 > 0`` wherever the state is active).
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from trpl_ros.learning.projections.distances import kl_from_relative_factor
from trpl_ros.learning.projections.kl_dual_solver import (MAX_ITERATIONS, SolverInfo, solve_dual,
                                                          solve_interpolation)
from trpl_ros.learning.projections.linalg import symmetrize

__all__ = ["MAX_ITERATIONS", "SolverInfo", "project_kl_cov", "solve_interpolation"]

_ILL_CONDITIONED = 1e8


class _DiagKLProjection(torch.autograd.Function):
    """``sigma~^2 = sigma_o^2 / t`` [n, d] from the solved dual; backward as in the module doc."""

    @staticmethod
    def forward(ctx, cov, old_cov, s, inv_t, w, sum_w2, active):
        proj = torch.empty_like(old_cov)
        torch.mul(old_cov, inv_t.mT, out=proj)
        ctx.save_for_backward(cov, proj, s, w, sum_w2, active)
        return proj

    @staticmethod
    def backward(ctx, grad):
        cov, proj, s, w, sum_w2, active = ctx.saved_tensors
        gp = torch.empty_like(w)
        torch.mul(grad.mT, proj.mT, out=gp)
        c = torch.where(active, torch.linalg.vecdot(gp, w, dim=0).neg_() / sum_w2, torch.zeros_like(s))
        gp.addcmul_(w, c).mul_(s)
        return torch.div(proj, cov).div_(cov).mul_(gp.mT), None, None, None, None, None, None


def _project_diag(cov: torch.Tensor, old_cov: torch.Tensor, bound: torch.Tensor):
    n, dim = cov.shape
    with torch.no_grad():
        # [d, n]: the per-state sums reduce over the slow axis and vectorise along the batch.
        rho = torch.empty(dim, n, dtype=cov.dtype, device=cov.device)
        torch.div(cov.mT, old_cov.mT, out=rho)
        y = rho.sub(1.0)
        # 0.5 sum(y - log1p(y)), the formula of distances.kl_cov_part, so masks agree with it.
        log_rho = torch.log1p(y)
        dist = log_rho.sub_(y).sum(0).mul_(-0.5)
        mask = dist > bound
        a = y.div_(rho).neg_()  # 1/rho - 1 without the cancellation of 1/rho near 1
        sol = solve_dual(a, bound, dist, mask, scratch=(rho, log_rho))
    proj = _DiagKLProjection.apply(cov, old_cov, sol.s, sol.inv_t, sol.w, sol.sum_w2, mask)
    return proj, dist, mask, sol.info, sol.s


class _FullKLProjection(torch.autograd.Function):
    """``Sigma~`` [n, d, d] from ``Sigma`` (the value: :func:`_full_value`, no graph), with the
    closed-form gradient (module doc): ``dL/dSigma = s Lambda (H - c P) Lambda``,
    ``H = Sigma~ G Sigma~``, ``P = Sigma~ D Sigma~``, ``D = Lambda - Lambda_o``,
    ``c = <H, D> / <P, D>`` (0 where ``s* = 1``: then the map is the identity)."""

    @staticmethod
    def forward(ctx, cov, chol_old, bound, chol_new):
        proj, dist, mask, info, s = _full_value(chol_old, bound, chol_new)
        ctx.save_for_backward(proj, s, chol_new, chol_old, mask)
        ctx.mark_non_differentiable(dist, mask, s)
        ctx.info = info
        return proj, dist, mask, s

    @staticmethod
    @once_differentiable
    def backward(ctx, grad, *_):
        proj, s, chol_new, chol_old, mask = ctx.saved_tensors
        grad = symmetrize(grad)
        prec = torch.cholesky_inverse(chol_new)
        diff = prec - torch.cholesky_inverse(chol_old)
        h = proj @ grad @ proj
        p = proj @ diff @ proj
        num = (h * diff).sum((-2, -1))
        den = (p * diff).sum((-2, -1))
        c = torch.where(mask, num / torch.where(mask, den, 1.0), 0.0)
        inner = torch.addcmul(h, p, c[:, None, None], value=-1.0)
        out = symmetrize(prec @ inner @ prec).mul_(s[:, None, None])
        return out, None, None, None


def _full_value(chol_old, bound, chol_new):
    """The projection's value, unprojected ``KL_cov``, mask, solver info and ``s*`` (no graph).

    With ``B = s I + (1 - s) C`` (``C = M^T M``, ``M = L_o^-1 L``):
    ``Sigma~ = L B^-1 L^T = K K^T``, ``K = L L_B^-T``."""
    rel = torch.linalg.solve_triangular(chol_old, chol_new, upper=False)
    dist = kl_from_relative_factor(rel)
    mask = dist > bound
    gram = rel.transpose(-1, -2) @ rel
    n, dim = gram.shape[0], gram.shape[-1]
    if bool(mask.all()):
        rho = torch.linalg.eigvalsh(gram)
    else:
        rho = torch.ones(n, dim, dtype=gram.dtype, device=gram.device)
        if bool(mask.any()):
            rho[mask] = torch.linalg.eigvalsh(gram[mask])
    # eigvalsh resolves rho_min only to about 1e-16 cond(W) relative; beyond 1e8 take
    # the singular values of M (W = M M^T), accurate to about 1e-16 sqrt(cond(W)).
    ill = mask & (rho[:, -1] > _ILL_CONDITIONED * rho[:, 0].clamp_min(0.0))
    ill_any = bool(ill.any())
    if ill_any:
        vecs_ill, sing_ill, _ = torch.linalg.svd(rel[ill])
        rho[ill] = sing_ill.square().flip(-1)
        vecs_ill = vecs_ill.flip(-1)
    rho = rho.clamp_min(torch.finfo(gram.dtype).tiny)
    a = torch.sub(1.0, rho).div_(rho).T.contiguous()  # 1/rho - 1, no cancellation near 1
    sol = solve_dual(a, bound, dist, mask)
    s = sol.s
    b_mat = gram.mul_((1.0 - s)[:, None, None])
    b_mat.diagonal(dim1=-2, dim2=-1).add_(s[:, None])  # + s I, one pass over the diagonal
    chol_b, _ = torch.linalg.cholesky_ex(b_mat)
    factor = torch.linalg.solve_triangular(chol_b.transpose(-1, -2), chol_new, upper=True, left=False)
    # K K^T is symmetric in exact arithmetic (and in every BLAS tried), but not by contract.
    proj = factor @ factor.transpose(-1, -2)
    proj = (proj + proj.transpose(-1, -2)).mul_(0.5)
    if ill_any:
        # B is as ill-conditioned as W there: form the value spectrally from the SVD
        # (M = U S V^T, so Sigma~ = L_o U diag(rho / q) U^T L_o^T, exact to rounding).
        s_ill = s[ill].unsqueeze(-1)
        rho_ill = rho[ill]
        proj_rho = rho_ill / (s_ill + (1.0 - s_ill) * rho_ill)
        basis = chol_old[ill] @ vecs_ill
        proj[ill] = symmetrize((basis * proj_rho.unsqueeze(-2)) @ basis.transpose(-1, -2))
    return proj, dist, mask, sol.info, s


def _project_full(cov, chol_old, bound, chol_new):
    if chol_new is None:
        chol_new = torch.linalg.cholesky(cov.detach())
    chol_old, chol_new = chol_old.detach(), chol_new.detach()
    if not (torch.is_grad_enabled() and cov.requires_grad):
        with torch.no_grad():
            proj, dist, mask, info, s = _full_value(chol_old, bound, chol_new)
        return proj, dist, mask, info, s
    proj, dist, mask, s = _FullKLProjection.apply(cov, chol_old, bound, chol_new)
    return proj, dist, mask, proj.grad_fn.info, s


def project_kl_cov(cov: torch.Tensor, old_cov: torch.Tensor, chol_old: torch.Tensor | None,
                   bound: torch.Tensor, diag: bool, chol_new: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, SolverInfo, torch.Tensor]:
    """Projected covariances, unprojected ``KL_cov`` [n], violation mask [n], solver info and
    the interpolation weight ``s* = 1 / (1 + eta*)`` [n] (1 for states left alone).

    Parameters
    ----------
    cov, old_cov : Tensor, shape [n, d] (variances) or [n, d, d] (SPD), float64
    chol_old : Tensor, shape [n, d, d], or None for diag
        Cholesky factor of ``old_cov``.
    bound : Tensor, shape [n]
        ``eps_Sigma``.
    chol_new : Tensor, shape [n, d, d], optional
        Cholesky factor of ``cov`` if the caller has it (differentiable).

    Only the projected covariances carry gradients (w.r.t. ``cov``); for diagonal covariances
    the returned distances are detached.
    """
    if diag:
        return _project_diag(cov, old_cov, bound)
    return _project_full(cov, chol_old, bound, chol_new)
