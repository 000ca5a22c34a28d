"""The KL dual's fast solver (fixed Halley steps + exactness guard + bracketing fallback) and the
diagonal KL projection's written-out backward, each against an independent reference."""

from __future__ import annotations

import math

import pytest
import torch

from trpl_ros.learning.projections import project
from trpl_ros.learning.projections.kl_dual_solver import (HALLEY_STEPS, solve_dual,
                                                          solve_interpolation)

F64 = torch.float64


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _log_uniform(gen, lo, hi, *shape):
    return torch.exp(torch.empty(*shape, dtype=F64).uniform_(math.log(lo), math.log(hi), generator=gen))


def _kl(s: torch.Tensor, ratio: torch.Tensor) -> torch.Tensor:
    """``0.5 sum_i (1/t - 1 + log t)``, ``t = 1 + s (r - 1)``, written from the definition."""
    t = 1.0 + s[:, None] * (ratio - 1.0)
    return 0.5 * (1.0 / t - 1.0 + torch.log(t)).sum(-1)


def _solve(ratio: torch.Tensor, bound: torch.Tensor):
    a = (ratio - 1.0).T.contiguous()
    kl_full = _kl(torch.ones_like(bound), ratio)
    active = kl_full > bound
    return solve_dual(a, bound, kl_full, active), active


@pytest.mark.parametrize("spread", [0.3, 3.0])
def test_fast_solver_lands_on_the_bound(spread):
    """Precision ratios exp(sigma Z), sigma log-uniform up to ``spread``, bounds 1e-6 .. 1: every
    active state has KL(s*) = eps to GUARD_TOL, the others s* = 1 exactly, and the bracketing
    solver agrees on s*."""
    gen = torch.Generator().manual_seed(5)
    n, dim = 3000, 9
    sigma = _log_uniform(gen, 1e-3 * spread, spread, n, 1)
    ratio = torch.exp(sigma * torch.randn(n, dim, generator=gen, dtype=F64))
    bound = _log_uniform(gen, 1e-6, 1.0, n)
    sol, active = _solve(ratio, bound)
    assert 0.05 < active.double().mean() < 1.0
    assert sol.info.unconverged == 0
    assert bool((sol.s[~active] == 1.0).all())
    s = sol.s[active]
    assert bool(((s > 0) & (s < 1)).all())
    # log t would lose digits near t = 1 only far below these bounds (KL ~ 1e-6 >> 1e-16).
    rel = _kl(s, ratio[active]) / bound[active] - 1.0
    assert float(rel.abs().max()) <= 1e-9
    s_ref, _ = solve_interpolation(ratio, bound)
    torch.testing.assert_close(sol.s, s_ref, rtol=1e-8, atol=0)
    # The returned buffers belong to s*: 1/t and w = a/t.
    t = 1.0 + sol.s[None, :] * (ratio - 1.0).T
    torch.testing.assert_close(sol.inv_t, 1.0 / t, rtol=1e-14, atol=0)
    torch.testing.assert_close(sol.w, (ratio - 1.0).T / t, rtol=1e-12, atol=1e-300)


def test_guard_sends_hard_states_to_the_bracketing_solver():
    """Ratios 1e-14 .. 1e14 and bounds down to 1e-10: two Halley steps from the first guess do
    not resolve all of them; the guard catches those and the result is still exact."""
    gen = torch.Generator().manual_seed(23)
    ratio = _log_uniform(gen, 1e-14, 1e14, 2000, 5)
    bound = _log_uniform(gen, 1e-10, 10.0, 2000)
    sol, active = _solve(ratio, bound)
    assert sol.info.iterations > HALLEY_STEPS  # the fallback ran
    assert sol.info.unconverged == 0
    s_ref, _ = solve_interpolation(ratio, bound)
    t = 1.0 + sol.s[active, None] * (ratio[active] - 1.0)
    x = t - 1.0
    kl = 0.5 * (torch.log1p(x) - x / t).sum(-1)
    assert bool(((kl / bound[active] - 1.0).abs() <= 1e-9).all())
    torch.testing.assert_close(sol.s, s_ref, rtol=1e-7, atol=0)


def test_diag_kl_backward_matches_finite_differences_over_many_states():
    """The written-out implicit backward of the diagonal KL projection, for 40 states of d = 6
    with violations from none to large (gradcheck: central differences, float64)."""
    gen = torch.Generator().manual_seed(9)
    n, dim = 40, 6
    old_cov = _log_uniform(gen, 0.1, 10.0, n, dim)
    spread = _log_uniform(gen, 1e-3, 1.5, n)
    cov = old_cov * torch.exp(spread[:, None] * torch.randn(n, dim, generator=gen, dtype=F64))
    mean = torch.zeros(n, dim, dtype=F64)
    eps = 0.01

    def layer(c):
        return project("kl", mean, c, mean, old_cov, 1.0, eps, diag=True)[1]

    proj = layer(cov)
    inside = (proj == cov).all(-1)
    assert 0 < int(inside.sum()) < n  # both branches
    assert torch.autograd.gradcheck(layer, (cov.clone().requires_grad_(),), atol=1e-7, rtol=1e-6)
