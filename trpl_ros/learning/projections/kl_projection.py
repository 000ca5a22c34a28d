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

Solver. Safeguarded Newton on ``F(v) = log KL(e^v) - log eps`` in ``v = log s``: near the old
covariance ``KL ~ s^2``, so F is close to linear in v and Newton converges in a few steps; a
bracket ``[v_lo, 0]`` with ``F(v_lo) <= 0 < F(0)`` catches every step that would leave it
(bisection instead). ``v_lo`` is feasible by construction: ``psi(t) <= (t - 1)^2 / (2 min(t, 1)^2)``
and ``min(t, 1) >= 1/2`` for ``s <= 1/2`` give ``KL(s) <= s^2 sum_i a_i^2``, so
``s_lo = min(1/2, sqrt(eps / sum_i a_i^2))`` satisfies the bound. Stopping: ``|F| <= 1e-12``
(``|KL / eps - 1| <= 1e-12``) or a Newton step below 1e-15 in v; a state that does not stop in
``MAX_ITERATIONS`` takes the feasible bracket end ``s_lo`` and is counted as unconverged.

Gradient. ``s*`` is differentiated implicitly through ``KL(s*, rho) = eps``:
``ds/drho_i = -(dKL/drho_i) / (dKL/ds) = s a_i / (t_i rho_i)^2 / sum_j (a_j / t_j)^2``, and for full
covariances ``ds/dW = U diag(ds/drho) U^T`` (the gradient of a spectral function, well defined
even for repeated eigenvalues). The projected covariance itself is then formed with ordinary
differentiable ops: ``W~ = W (s I + (1 - s) W)^-1`` (the matrix solved against has eigenvalues
``s + (1 - s) rho_i``, bounded away from 0), ``Sigma~ = L_o W~ L_o^T``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from trpl_ros.learning.projections.distances import kl_cov_part
from trpl_ros.learning.projections.linalg import symmetrize, whiten_both

MAX_ITERATIONS = 100
_F_TOL = 1e-12
_STEP_TOL = 1e-15


@dataclass(frozen=True)
class SolverInfo:
    """Diagnostics of one batched dual solve."""

    iterations: int
    """Newton/bisection iterations until every state had stopped."""
    unconverged: int
    """States that hit the iteration cap; they use the feasible bracket end."""


def _kl_and_slope(s: torch.Tensor, ratio: torch.Tensor, ratio_m1: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """``KL(s)`` and ``dKL/ds`` [n] for precision ratios ``r = ratio [n, d]``, ``a = ratio_m1``."""
    s_col = s.unsqueeze(-1)
    t = (1.0 - s_col) + s_col * ratio  # no cancellation: both terms are >= 0
    x = s_col * ratio_m1
    kl = 0.5 * (torch.log1p(x) - x / t).sum(-1)
    slope = 0.5 * s * (ratio_m1 / t).square().sum(-1)
    return kl, slope


def solve_interpolation(ratio: torch.Tensor, bound: torch.Tensor,
                        max_iterations: int = MAX_ITERATIONS
                        ) -> tuple[torch.Tensor, SolverInfo]:
    """``s* in (0, 1]`` [n] with ``KL(s*) = eps`` (1 where the unprojected KL is already inside).

    Parameters
    ----------
    ratio : Tensor, shape [n, d], float64
        Precision ratios ``r_i = 1 / rho_i`` (eigenvalues of the whitened new precision).
    bound : Tensor, shape [n]
        ``eps_Sigma``.
    """
    ratio_m1 = ratio - 1.0
    log_eps = bound.log()
    ones = torch.ones_like(bound)
    kl_full, _ = _kl_and_slope(ones, ratio, ratio_m1)
    inside = ~(kl_full > bound)
    sum_a2 = ratio_m1.square().sum(-1).clamp_min(torch.finfo(ratio.dtype).tiny)
    lo = torch.minimum(torch.full_like(bound, math.log(0.5)), 0.5 * (log_eps - sum_a2.log()))
    hi = torch.zeros_like(bound)
    # KL(s) ~ s^2 KL(1) near the old covariance: the Frobenius-like first guess.
    v = (0.5 * (log_eps - kl_full.clamp_min(torch.finfo(ratio.dtype).tiny).log())).clamp(lo, hi)
    v = torch.where(inside, hi, v)
    done = inside.clone()
    iterations = 0
    while iterations < max_iterations and not bool(done.all()):
        iterations += 1
        s = v.exp()
        kl, slope = _kl_and_slope(s, ratio, ratio_m1)
        f = kl.clamp_min(torch.finfo(ratio.dtype).tiny).log() - log_eps
        hi = torch.where(~done & (f > 0), v, hi)
        lo = torch.where(~done & (f <= 0), v, lo)
        step = f * kl / (s * slope).clamp_min(torch.finfo(ratio.dtype).tiny)
        newton = v - step
        safe = (newton > lo) & (newton < hi)
        candidate = torch.where(safe, newton, 0.5 * (lo + hi))
        stopped = (f.abs() <= _F_TOL) | (step.abs() <= _STEP_TOL)
        done = done | stopped
        v = torch.where(done, v, candidate)
    s = torch.where(done, v.exp(), lo.exp())
    s = torch.where(inside, ones, s)
    return s, SolverInfo(iterations=iterations, unconverged=int((~done).sum()))


def _ds_drho(s: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
    """Implicit derivative ``ds*/drho_i`` [n, d] (module docstring); 0 where ``s* = 1``."""
    ratio_m1 = 1.0 / rho - 1.0
    s_col = s.unsqueeze(-1)
    t = (1.0 - s_col) + s_col / rho
    denom = (ratio_m1 / t).square().sum(-1, keepdim=True).clamp_min(torch.finfo(rho.dtype).tiny)
    grad = s_col * ratio_m1 / (t * rho).square() / denom
    return torch.where(s_col < 1.0, grad, torch.zeros_like(grad))


class _ImplicitWeight(torch.autograd.Function):
    """Identity on the solved ``s* [n]`` that gives it the implicit gradient w.r.t. its input.

    ``rho [n, d]`` are the relative variances (eigenvalues of the whitened covariance) and
    ``vecs [n, d, d]`` the eigenvectors, or None for diagonal covariances, where the input is
    ``rho`` itself rather than the whitened matrix ``W = vecs diag(rho) vecs^T``.
    """

    @staticmethod
    def forward(ctx, source, s, rho, vecs):
        ctx.diag = vecs is None
        ctx.save_for_backward(s, rho, vecs)
        return s.clone()

    @staticmethod
    def backward(ctx, grad_s):
        s, rho, vecs = ctx.saved_tensors
        spectral = grad_s.unsqueeze(-1) * _ds_drho(s, rho)
        if ctx.diag:
            return spectral, None, None, None
        return (vecs * spectral.unsqueeze(-2)) @ vecs.transpose(-1, -2), None, None, None


def _solve_active(ratio_active: torch.Tensor, bound: torch.Tensor, active: torch.Tensor
                  ) -> tuple[torch.Tensor, SolverInfo]:
    s = torch.ones_like(bound)
    if not bool(active.any()):
        return s, SolverInfo(0, 0)
    s_act, info = solve_interpolation(ratio_active, bound[active])
    return s.masked_scatter(active, s_act), info


def project_kl_cov(cov: torch.Tensor, old_cov: torch.Tensor, chol_old: torch.Tensor | None,
                   bound: torch.Tensor, diag: bool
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
    """
    dist = kl_cov_part(cov, old_cov, chol_old, diag)
    mask = (dist > bound).detach()
    if diag:
        rho = cov / old_cov
        with torch.no_grad():
            s, info = _solve_active(1.0 / rho[mask], bound, mask)
        s = _ImplicitWeight.apply(rho, s, rho.detach(), None)
        s_col = s.unsqueeze(-1)
        proj = old_cov * (rho / (s_col + (1.0 - s_col) * rho))
        return proj, dist, mask, info, s.detach()
    whitened = whiten_both(chol_old, cov)
    n, dim = whitened.shape[0], whitened.shape[-1]
    with torch.no_grad():
        rho = torch.ones(n, dim, dtype=cov.dtype, device=cov.device)
        vecs = torch.eye(dim, dtype=cov.dtype, device=cov.device).expand(n, dim, dim).clone()
        if bool(mask.any()):
            rho_act, vecs_act = torch.linalg.eigh(whitened[mask])
            rho[mask] = rho_act.clamp_min(torch.finfo(cov.dtype).tiny)
            vecs[mask] = vecs_act
        s, info = _solve_active(1.0 / rho[mask], bound, mask)
    s = _ImplicitWeight.apply(whitened, s, rho, vecs)
    eye = torch.eye(dim, dtype=cov.dtype, device=cov.device)
    s_mat = s[:, None, None]
    system = s_mat * eye + (1.0 - s_mat) * whitened
    proj_white = symmetrize(torch.linalg.solve(system, whitened))
    proj = symmetrize(chol_old @ proj_white @ chol_old.transpose(-1, -2))
    return proj, dist, mask, info, s.detach()
