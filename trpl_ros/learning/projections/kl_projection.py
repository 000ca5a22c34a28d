"""KL covariance projection (thesis eqs. 3.10/3.11, app. A.2.5), diagonal and full, batched.

Problem per state: ``argmin KL(Sigma~ || Sigma)  s.t.  KL_cov(Sigma~ || Sigma_o) <= eps``.
Its solution interpolates precisions, ``Lambda~ = (eta Lambda_o + Lambda) / (eta + 1)``, with
``eta* >= 0`` the root of the dual's derivative ``eps - KL_cov(Sigma~(eta) || Sigma_o)``.

Reduction to one scalar per state. Whiten by ``Sigma_o = L_o L_o^T``: ``W = L_o^-1 Sigma L_o^-T``
with eigenvalues ``rho_i`` (for diagonal covariances simply ``rho_i = sigma_i^2 / sigma_o,i^2``),
and write ``s = 1 / (1 + eta) in (0, 1]``. The whitened projected precision is
``W~^-1 = s W^-1 + (1 - s) I``, with eigenvalues ``t_i = (1 - s) + s r_i`` (``r_i = 1 / rho_i``), so

    KL(s) = 0.5 sum_i psi(t_i),   psi(t) = 1/t - 1 + log t = log1p(x) - x / t,  x = t - 1 = s a_i,

with ``a_i = r_i - 1``. ``KL(s)`` rises monotonically from 0 (s = 0, the old covariance) to the
unprojected divergence (s = 1), and

    dKL/ds = 0.5 s sum_i a_i^2 / t_i^2,   dKL/drho_i = -0.5 s^2 a_i / (t_i rho_i)^2.

In terms of ``u_i = x_i / t_i = 1 - 1/t_i``: ``KL = 0.5 sum_i (log1p(x_i) - u_i)`` and
``s dKL/ds = 0.5 sum_i u_i^2``, which is what the solver evaluates (four elementwise passes).

Solver. Safeguarded Newton on ``F(v) = log KL(e^v) - log eps`` in ``v = log s``: near the old
covariance ``KL ~ s^2``, so F is close to linear in v and Newton converges in a few steps; a
bracket ``[v_lo, 0]`` with ``F(v_lo) <= 0 < F(0)`` catches every step that would leave it
(bisection instead). ``v_lo`` is feasible by construction: ``psi(t) <= (t - 1)^2 / (2 min(t, 1)^2)``
and ``min(t, 1) >= 1/2`` for ``s <= 1/2`` give ``KL(s) <= s^2 sum_i a_i^2``, so
``s_lo = min(1/2, sqrt(eps / sum_i a_i^2))`` satisfies the bound. Stopping: ``|F| <= 1e-12``
(``|KL / eps - 1| <= 1e-12``), or a bracket shrunk to 8 ulps of v (F at its rounding floor; the
feasible end is taken); a state that does not stop in
``MAX_ITERATIONS`` takes the feasible bracket end ``s_lo`` and is counted as unconverged.

Gradient. ``s*`` is differentiated implicitly through ``KL(s*, rho) = eps``. With
``q_i = s + (1 - s) rho_i = t_i rho_i`` and ``w_i = (1 - rho_i) / q_i = a_i / t_i``:
``ds/drho_i = -(dKL/drho_i) / (dKL/ds) = s w_i / (rho_i q_i) / sum_j w_j^2``. For full covariances
the same spectral function as a matrix, ``ds/dW = s (W^-1 - I) A^-2 / sum_j w_j^2`` with
``A = s I + (1 - s) W``: no eigenvectors, so it is well defined for repeated eigenvalues and
costs two Cholesky solves. The projected covariance itself is formed with ordinary
differentiable ops: ``W~ = A^-1 W`` (A has eigenvalues ``q_i >= min(s, rho_i)``),
``Sigma~ = L_o W~ L_o^T``; diagonal: ``sigma~^2 = sigma^2 / q``.

Full covariances are whitened through Cholesky factors: ``M = L_o^-1 L`` (``L L^T = Sigma``) is the
Cholesky factor of ``W = M M^T``, gives the unprojected divergence without cancellation
(``distances.kl_cov_part``) and ``W^-1`` for the backward; only the violating states pay for the
eigenvalues (``eigvalsh``, no eigenvectors) that the scalar solve needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from trpl_ros.learning.projections.distances import kl_from_relative_factor
from trpl_ros.learning.projections.linalg import kl_kernel, symmetrize

MAX_ITERATIONS = 100
_F_TOL = 1e-12
_BRACKET_ULPS = 8.0
_ILL_CONDITIONED = 1e8


@dataclass(frozen=True)
class SolverInfo:
    """Diagnostics of one batched dual solve."""

    iterations: int
    """Newton/bisection iterations until every state had stopped."""
    unconverged: int
    """States that hit the iteration cap; they use the feasible bracket end."""


def _kl_and_slope(s: torch.Tensor, ratio_m1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``KL(s)`` and ``s dKL/ds`` [n] for ``a = ratio_m1 [n, d]`` (precision ratio minus one)."""
    x = s.unsqueeze(-1) * ratio_m1
    u = x / (1.0 + x)
    kl = 0.5 * (torch.log1p(x).sum(-1) - u.sum(-1))
    return kl, 0.5 * torch.linalg.vecdot(u, u)


def solve_interpolation(ratio: torch.Tensor, bound: torch.Tensor, kl_full: torch.Tensor | None = None,
                        max_iterations: int = MAX_ITERATIONS
                        ) -> tuple[torch.Tensor, SolverInfo]:
    """``s* in (0, 1]`` [n] with ``KL(s*) = eps`` (1 where the unprojected KL is already inside).

    Parameters
    ----------
    ratio : Tensor, shape [n, d], float64
        Precision ratios ``r_i = 1 / rho_i`` (eigenvalues of the whitened new precision).
    bound : Tensor, shape [n]
        ``eps_Sigma``.
    kl_full : Tensor, shape [n], optional
        The unprojected ``KL(1)`` if the caller has it (saves one pass).
    """
    tiny = torch.finfo(ratio.dtype).tiny
    ratio_m1 = ratio - 1.0
    log_eps = bound.log()
    if kl_full is None:
        kl_full, _ = _kl_and_slope(torch.ones_like(bound), ratio_m1)
    inside = ~(kl_full > bound)
    sum_a2 = torch.linalg.vecdot(ratio_m1, ratio_m1).clamp_min(tiny)
    lo = (0.5 * (log_eps - sum_a2.log())).clamp_max(math.log(0.5))
    hi = torch.zeros_like(bound)
    # KL(s) ~ s^2 KL(1) near the old covariance: the Frobenius-like first guess.
    v = (0.5 * (log_eps - kl_full.clamp_min(tiny).log())).clamp(lo, hi)
    v = torch.where(inside, hi, v)
    done = inside
    # |v| <= |lo| throughout, so this bounds 8 ulps of every iterate from above.
    collapse_width = _BRACKET_ULPS * torch.finfo(ratio.dtype).eps * lo.abs().clamp_min(1.0)
    iterations = 0
    while iterations < max_iterations and not bool(done.all()):
        iterations += 1
        kl, slope = _kl_and_slope(v.exp(), ratio_m1)
        f = kl.clamp_min(tiny).log() - log_eps
        above = f > 0
        hi = torch.where(above, v, hi)
        lo = torch.where(above, lo, v)
        step = f * kl / slope.clamp_min(tiny)
        newton = v - step
        candidate = torch.where((newton > lo) & (newton < hi), newton, 0.5 * (lo + hi))
        # Stop on the residual, or when the bracket has shrunk to a few ulps of v: then F is at
        # its rounding floor (about 1e-11 for eps ~ 1e-10) and the feasible end lo is the answer.
        collapsed = (hi - lo) <= collapse_width
        v = torch.where(~done & collapsed, lo, v)
        done = done | (f.abs() <= _F_TOL) | collapsed
        v = torch.where(done, v, candidate)
    s = torch.where(done, v.exp(), lo.exp())
    s = torch.where(inside, torch.ones_like(s), s)
    return s, SolverInfo(iterations=iterations, unconverged=int((~done).sum()))


def _solve_active(rho: torch.Tensor, bound: torch.Tensor, active: torch.Tensor, kl_full: torch.Tensor
                  ) -> tuple[torch.Tensor, SolverInfo]:
    """Solve only the violating states (``rho [n, d]``, ``active [n]``); 1 for the rest."""
    if bool(active.all()):
        return solve_interpolation(rho.reciprocal(), bound, kl_full)
    s = torch.ones_like(bound)
    if not bool(active.any()):
        return s, SolverInfo(0, 0)
    s_act, info = solve_interpolation(rho[active].reciprocal(), bound[active], kl_full[active])
    return s.masked_scatter(active, s_act), info


def _spectral_weights(s: torch.Tensor, rho: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``q = s + (1 - s) rho`` [n, d] and ``s / sum_j w_j^2`` [n, 1] of the implicit gradient."""
    s_col = s.unsqueeze(-1)
    q = s_col + (1.0 - s_col) * rho
    w = (1.0 - rho) / q
    scale = s_col / torch.linalg.vecdot(w, w).unsqueeze(-1).clamp_min(torch.finfo(rho.dtype).tiny)
    return q, torch.where(s_col < 1.0, scale, torch.zeros_like(scale))


class _DiagWeight(torch.autograd.Function):
    """Identity on the solved ``s* [n]``, carrying its implicit gradient w.r.t. ``rho [n, d]``."""

    @staticmethod
    def forward(ctx, rho, s):
        ctx.save_for_backward(rho, s)
        return s.clone()

    @staticmethod
    def backward(ctx, grad_s):
        rho, s = ctx.saved_tensors
        q, scale = _spectral_weights(s, rho)
        ds_drho = scale * (1.0 - rho) / (q.square() * rho)
        return grad_s.unsqueeze(-1) * ds_drho, None


class _FullWeight(torch.autograd.Function):
    """Identity on the solved ``s* [n]``, carrying its implicit gradient w.r.t. ``W [n, d, d]``.

    ``chol_w`` is ``M``, the Cholesky factor of ``W``; ``rho`` its eigenvalues (ones where
    ``s* = 1``, whose gradient is zero).
    """

    @staticmethod
    def forward(ctx, whitened, s, rho, chol_w):
        ctx.save_for_backward(whitened, s, rho, chol_w)
        return s.clone()

    @staticmethod
    def backward(ctx, grad_s):
        whitened, s, rho, chol_w = ctx.saved_tensors
        _, scale = _spectral_weights(s, rho)
        eye = torch.eye(whitened.shape[-1], dtype=whitened.dtype, device=whitened.device)
        s_mat = s[:, None, None]
        chol_a = torch.linalg.cholesky(s_mat * eye + (1.0 - s_mat) * whitened)
        numer = torch.cholesky_inverse(chol_w) - eye
        ds_dw = torch.cholesky_solve(torch.cholesky_solve(numer, chol_a), chol_a)
        coef = (grad_s.unsqueeze(-1) * scale).unsqueeze(-1)
        return coef * symmetrize(ds_dw), None, None, None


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
    """
    if diag:
        rho = cov / old_cov
        dist = 0.5 * kl_kernel(rho - 1.0).sum(-1)
        mask = (dist > bound).detach()
        with torch.no_grad():
            s, info = _solve_active(rho, bound, mask, dist.detach())
        s_col = _DiagWeight.apply(rho, s).unsqueeze(-1)
        proj = cov / (s_col + (1.0 - s_col) * rho)
        return proj, dist, mask, info, s
    if chol_new is None:
        chol_new = torch.linalg.cholesky(cov)
    rel = torch.linalg.solve_triangular(chol_old, chol_new, upper=False)
    dist = kl_from_relative_factor(rel)
    mask = (dist > bound).detach()
    whitened = rel @ rel.transpose(-1, -2)
    n, dim = whitened.shape[0], whitened.shape[-1]
    with torch.no_grad():
        rho = torch.ones(n, dim, dtype=cov.dtype, device=cov.device)
        ill = torch.zeros(n, dtype=torch.bool, device=cov.device)
        if bool(mask.any()):
            rho_act = torch.linalg.eigvalsh(whitened[mask])
            rho[mask] = rho_act
            # eigvalsh resolves rho_min only to about 1e-16 cond(W) relative; beyond 1e8 take
            # the singular values of M (W = M M^T), accurate to about 1e-16 sqrt(cond(W)).
            ill[mask] = rho_act[:, -1] > _ILL_CONDITIONED * rho_act[:, 0].clamp_min(0.0)
        ill_any = bool(ill.any())
        if ill_any:
            vecs_ill, sing_ill, _ = torch.linalg.svd(rel[ill].detach())
            rho[ill] = sing_ill.square().flip(-1)
            vecs_ill = vecs_ill.flip(-1)
        rho = rho.clamp_min(torch.finfo(cov.dtype).tiny)
        s, info = _solve_active(rho, bound, mask, dist.detach())
    s_mat = _FullWeight.apply(whitened, s, rho, rel.detach())[:, None, None]
    eye = torch.eye(dim, dtype=cov.dtype, device=cov.device)
    chol_a, _ = torch.linalg.cholesky_ex(s_mat * eye + (1.0 - s_mat) * whitened)
    proj_white = symmetrize(torch.cholesky_solve(whitened, chol_a))
    proj = symmetrize(chol_old @ proj_white @ chol_old.transpose(-1, -2))
    if ill_any:
        # A = s I + (1 - s) W is as ill-conditioned as W there: form the value spectrally from
        # the SVD (exact to rounding), keep the solve's gradient (same function, finite).
        with torch.no_grad():
            s_ill = s[ill].unsqueeze(-1)
            rho_ill = rho[ill]
            proj_rho = rho_ill / (s_ill + (1.0 - s_ill) * rho_ill)
            basis = chol_old[ill] @ vecs_ill
            exact = symmetrize((basis * proj_rho.unsqueeze(-2)) @ basis.transpose(-1, -2))
            correction = torch.zeros_like(proj)
            correction[ill] = exact - proj[ill]
        proj = proj + correction
    return proj, dist, mask, info, s
