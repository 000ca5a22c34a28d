"""The scalar dual of the KL projection, solved for a whole batch: ``s* in (0, 1]`` per state with
``KL(s*) = eps`` (app. A.2.5; notation of ``kl_projection``).

Per state, with ``a_i = r_i - 1`` (``r_i`` the precision ratios, eigenvalues of the whitened new
precision) and ``t_i = 1 + s a_i``:

    KL(s) = 0.5 sum_i psi(t_i),   psi(t) = log t + 1/t - 1 = log1p(x) - u,   x = s a,  u = x / t.

KL rises monotonically from 0 (s = 0) to the unprojected divergence (s = 1). In ``v = log s``
the root of ``F(v) = log KL(e^v) - log eps`` is found; with ``k1 = s dKL/ds = 0.5 sum u^2`` and
``s^2 d^2KL/ds^2 = sum u^2 / t - k1``:

    F' = k1 / KL,   F'' = sum(u^2 / t) / KL - F'^2.

Fast path (:func:`solve_dual`). ``KL(s) = c2 s^2 + O(s^3)`` with ``c2 = sum a^2 / 4``; the first
guess is the root of the model ``c2 s^2 / (1 + beta s)`` that also matches ``KL(1)``. From there
a fixed :data:`HALLEY_STEPS` Halley steps (cubic convergence) are taken for every state at once:
no data-dependent loop, no host synchronisation per step, every elementwise pass in place over
one of two reused ``[d, n]`` buffers (the per-state sums then reduce over the leading, slow
axis, which vectorises along the batch). Each step is clipped into ``[v_lo, 0]``, ``v_lo`` the provably
feasible end below. Then one exactness guard: ``KL`` is evaluated at the final ``s`` and a state
is accepted if ``|KL / eps - 1| <= GUARD_TOL``. The few that are not (extreme ratios, where two
steps from the first guess do not suffice) are re-solved by the bracketing solver.

Safe path (:func:`solve_interpolation`). Safeguarded Newton on ``F`` inside a bracket
``[v_lo, 0]`` with ``F(v_lo) <= 0 < F(0)``; every step that would leave it bisects instead.
``v_lo`` is feasible by construction: ``psi(t) <= (t - 1)^2 / (2 min(t, 1)^2)`` and
``min(t, 1) >= 1/2`` for ``s <= 1/2`` give ``KL(s) <= s^2 sum_i a_i^2``, so
``s_lo = min(1/2, sqrt(eps / sum_i a_i^2))`` satisfies the bound. Stopping: ``|F| <= 1e-12``, or
a bracket shrunk to 8 ulps of v (F at its rounding floor; the feasible end is taken); a state that
does not stop in ``MAX_ITERATIONS`` takes ``s_lo`` and is counted as unconverged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

HALLEY_STEPS = 2
"""Fixed Halley steps of the fast path. From the rational first guess two steps bring ``|F|``
below ``GUARD_TOL`` for all but about 1 in 2,000 states of the exactness tests (violations over
six orders of magnitude; 1 in 100 at eps down to 1e-8 with ratios up to e^6); from the plain
``sqrt(eps / KL(1))`` guess two steps leave about 1 in 10 unresolved and three 1 in 2,000."""
GUARD_TOL = 1e-10
"""Accept the fast path's ``s`` where ``|KL(s) / eps - 1| <= GUARD_TOL``. Above the rounding
floor of ``KL`` (``psi`` cancels to about ``1e-16 / x`` relative, ~1e-12 at ``eps = 1e-8``), far
below the 1e-6 the bounds are checked to."""
MAX_ITERATIONS = 100
_F_TOL = 1e-12
_BRACKET_ULPS = 8.0
_LOG_HALF = math.log(0.5)


@dataclass(frozen=True)
class SolverInfo:
    """Diagnostics of one batched dual solve."""

    iterations: int
    """Iterations until every state had stopped: the fast path's fixed steps plus those of the
    bracketing solver for the states the guard sent there."""
    unconverged: int
    """States that hit the iteration cap; they use the feasible bracket end."""


@dataclass(frozen=True)
class DualSolution:
    """:func:`solve_dual`'s result; the ``[d, n]`` tensors are reused by the projection and its
    implicit gradient, so nothing is evaluated twice."""

    s: torch.Tensor
    """[n] ``s* = 1 / (1 + eta*)``; exactly 1 for states that were not active."""
    inv_t: torch.Tensor
    """[d, n] ``1 / t_i``, ``t_i = 1 + s* a_i`` the eigenvalues of the whitened projected
    precision (the projected variance over the old one, for diagonal covariances)."""
    w: torch.Tensor
    """[d, n] ``w_i = a_i / t_i``."""
    sum_w2: torch.Tensor
    """[n] ``sum_i w_i^2`` (``= 2 s dKL/ds / s^2``), clamped to ``tiny``."""
    info: SolverInfo


def _kl_and_slope(s: torch.Tensor, ratio_m1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``KL(s)`` and ``s dKL/ds`` [n] for ``a = ratio_m1 [n, d]`` (precision ratio minus one)."""
    x = s.unsqueeze(-1) * ratio_m1
    u = x / (1.0 + x)
    kl = 0.5 * (torch.log1p(x).sum(-1) - u.sum(-1))
    return kl, 0.5 * torch.linalg.vecdot(u, u)


def solve_interpolation(ratio: torch.Tensor, bound: torch.Tensor, kl_full: torch.Tensor | None = None,
                        max_iterations: int = MAX_ITERATIONS
                        ) -> tuple[torch.Tensor, SolverInfo]:
    """Bracketing solver: ``s* in (0, 1]`` [n] with ``KL(s*) = eps`` (1 where already inside).

    Robust for any ratios (tested from 1e-14 to 1e14, bounds down to 1e-10) but synchronises with
    the host every iteration; :func:`solve_dual` uses it only for the states its guard rejects.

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
    lo = (0.5 * (log_eps - sum_a2.log())).clamp_max(_LOG_HALF)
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


class _Workspace:
    """The two ``[d, n]`` buffers every pass of one solve writes into. A fresh tensor per
    elementwise op costs about as much again as the op (allocation, first-touch page faults), and
    a third buffer pushes the working set (with ``a``) out of a 2 MB L2 at 4,096 x 17, which
    slows every pass by a fifth; so the solve uses two, borrowed from the caller if it can."""

    def __init__(self, like: torch.Tensor, spare: tuple[torch.Tensor, ...] = ()):
        bufs = [b for b in spare if b.shape == like.shape and b.is_contiguous()][:2]
        self.x, self.y = bufs + [torch.empty_like(like) for _ in range(2 - len(bufs))]

    def evaluate(self, a: torch.Tensor, s: torch.Tensor, curvature: bool
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``KL``, ``sum u^2`` and (``curvature``) ``sum u^2 / t``, all [n], at ``s [n]``.

        Leaves ``1 / t`` in ``y`` and ``u^2`` (``curvature``: ``u^2 / t``) in ``x``."""
        x, y = self.x, self.y
        torch.mul(a, s, out=x)
        sum_log = torch.log1p(x, out=y).sum(0)
        inv_t = torch.add(x, 1.0, out=y).reciprocal_()
        u = x.mul_(inv_t)
        kl = 0.5 * (sum_log - u.sum(0))
        u2 = u.square_()
        sum_u2 = u2.sum(0)
        return kl, sum_u2, (u2.mul_(inv_t).sum(0) if curvature else None)


def solve_dual(a: torch.Tensor, bound: torch.Tensor, kl_full: torch.Tensor, active: torch.Tensor,
               scratch: tuple[torch.Tensor, ...] = ()) -> DualSolution:
    """Fast batched solve of ``KL(s*) = eps`` (module docstring), with the bracketing fallback.

    Parameters
    ----------
    a : Tensor, shape [d, n], float64, contiguous
        ``a_i = r_i - 1`` (precision ratio minus one), *state along the last axis*.
    bound : Tensor, shape [n]
        ``eps_Sigma``.
    kl_full : Tensor, shape [n]
        The unprojected ``KL(1)``.
    active : Tensor, shape [n], bool
        States to project (``KL(1) > eps``); the others get ``s = 1``.
    scratch : tuple of Tensor, shape [d, n], optional
        Contiguous buffers the caller no longer needs; the solve writes into two of them, and
        returns them as ``w`` and ``inv_t``.
    """
    tiny = torch.finfo(a.dtype).tiny
    work = _Workspace(a, scratch)
    if not bool(active.any()):  # nothing to solve: s* = 1, one pass for the buffers of s = 1
        s = torch.ones_like(bound)
        _, sum_u2, _ = work.evaluate(a, s, curvature=False)
        return _solution(a, s, sum_u2, work, SolverInfo(iterations=0, unconverged=0))
    log_eps = bound.log()
    zero = torch.zeros_like(bound)
    sum_a2 = torch.mul(a, a, out=work.x).sum(0).clamp_min(tiny)
    lo = (0.5 * (log_eps - sum_a2.log())).clamp_max(_LOG_HALF)
    # First guess: the root of m(s) = c2 s^2 / (1 + beta s), which has KL's leading term
    # c2 s^2 (c2 = sum a^2 / 4) at s -> 0 and its value at s = 1 (beta = c2 / KL(1) - 1 > -1).
    c2 = 0.25 * sum_a2
    eps_beta = bound * (c2 / kl_full.clamp_min(tiny) - 1.0)
    s0 = (eps_beta + (eps_beta.square() + 4.0 * c2 * bound).sqrt()) / (2.0 * c2)
    v = torch.maximum(s0.log().clamp_max(0.0), lo)
    for _ in range(HALLEY_STEPS):
        kl, sum_u2, k2 = work.evaluate(a, v.exp(), curvature=True)
        kl = kl.clamp_min(tiny)
        k1 = 0.5 * sum_u2
        f = kl.log() - log_eps
        g1 = k1 / kl
        newton = f / g1
        # Halley: divide the Newton step by 1 - F F'' / (2 F'^2), never by less than 1/2.
        shrink = (1.0 - 0.5 * newton * (k2 / kl - g1.square()) / g1).clamp_min(0.5)
        v = torch.minimum(torch.maximum(v - newton / shrink, lo), zero)
    s = torch.where(active, v.exp(), torch.ones_like(v))
    kl, sum_u2, _ = work.evaluate(a, s, curvature=False)
    # NaN-safe: a state whose residual is not finite is rejected as well.
    rejected = active & ~((kl.clamp_min(tiny).log() - log_eps).abs() <= GUARD_TOL)
    iterations, unconverged = HALLEY_STEPS, 0
    if bool(rejected.any()):
        idx = rejected.nonzero().squeeze(-1)
        s_slow, slow = solve_interpolation(a[:, idx].T + 1.0, bound[idx], kl_full[idx])
        s = s.index_put((idx,), s_slow)
        iterations, unconverged = iterations + slow.iterations, slow.unconverged
        _, sum_u2, _ = work.evaluate(a, s, curvature=False)
    return _solution(a, s, sum_u2, work, SolverInfo(iterations=iterations, unconverged=unconverged))


def _solution(a: torch.Tensor, s: torch.Tensor, sum_u2: torch.Tensor, work: _Workspace,
              info: SolverInfo) -> DualSolution:
    """Package ``s`` with the buffers of the last evaluation (which was at ``s``); ``w = u / s``,
    so ``sum w^2 = sum u^2 / s^2`` comes without another pass."""
    w = torch.mul(a, work.y, out=work.x)
    sum_w2 = (sum_u2 / s.square()).clamp_min(torch.finfo(a.dtype).tiny)
    return DualSolution(s=s, inv_t=work.y, w=w, sum_w2=sum_w2, info=info)
