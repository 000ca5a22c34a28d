"""Robustness of the projection layer: tiny bounds, extreme variances, nearly singular full
covariances, unusable inputs (counted fallbacks, never NaN) and bad arguments (ValueError)."""

from __future__ import annotations

import math

import pytest
import torch

from trpl_ros.learning.projections import (cov_distance, mean_distance, project,
                                           project_with_stats)
from trpl_ros.learning.projections.kl_projection import solve_interpolation

F64 = torch.float64


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Batched small ops gain nothing from a second thread on the shared 2-core CI machine, and
    lose a lot when the other core is busy."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
KINDS = ("kl", "w2", "frob")


def _log_uniform(gen, lo, hi, *shape):
    return torch.exp(torch.empty(*shape, dtype=F64).uniform_(math.log(lo), math.log(hi), generator=gen))


@pytest.mark.parametrize("kind", KINDS)
def test_tiny_bounds_and_extreme_variances_diag(kind):
    """eps down to 1e-8, variances from 1e-10 to 1e4, new/old ratios up to 1e14."""
    gen = torch.Generator().manual_seed(21)
    n, dim = 4000, 6
    old_cov = _log_uniform(gen, 1e-10, 1e4, n, dim)
    cov = _log_uniform(gen, 1e-10, 1e4, n, dim)
    old_mean = torch.randn(n, dim, generator=gen, dtype=F64)
    mean = old_mean + old_cov.sqrt() * torch.randn(n, dim, generator=gen, dtype=F64)
    eps = _log_uniform(gen, 1e-8, 1e-1, n)
    pm, pc, stats = project_with_stats(kind, mean, cov, old_mean, old_cov, eps, eps, diag=True)
    assert bool(torch.isfinite(pm).all()) and bool(torch.isfinite(pc).all()) and bool((pc > 0).all())
    assert stats.fallbacks == 0 and stats.unconverged == 0
    mean_ratio = mean_distance(kind, pm, old_mean, old_cov, True) / eps
    cov_ratio = cov_distance(kind, pc, old_cov, True) / eps
    # Mean: shrinking an offset by k on top of mu_old costs one rounding of mu_old; with offsets
    # down to sqrt(1e-8 * 1e-10) = 1e-9 against |mu_old| ~ 1 that is 1e-7 relative, 2e-7 squared.
    assert float(mean_ratio.max()) <= 1 + 1e-6
    assert float(cov_ratio.max()) <= 1 + 1e-6


@pytest.mark.parametrize("kind", KINDS)
def test_nearly_singular_full_covariances(kind):
    """Condition numbers up to 1e8 for both new and old covariances."""
    gen = torch.Generator().manual_seed(22)
    n, dim = 1000, 7
    q_old, _ = torch.linalg.qr(torch.randn(n, dim, dim, generator=gen, dtype=F64))
    q_new, _ = torch.linalg.qr(torch.randn(n, dim, dim, generator=gen, dtype=F64))
    spectrum = lambda: _log_uniform(gen, 1e-8, 1.0, n, dim)  # noqa: E731
    old_cov = (q_old * spectrum().unsqueeze(-2)) @ q_old.transpose(-1, -2)
    cov = (q_new * spectrum().unsqueeze(-2)) @ q_new.transpose(-1, -2)
    old_cov, cov = 0.5 * (old_cov + old_cov.mT), 0.5 * (cov + cov.mT)
    zeros = torch.zeros(n, dim, dtype=F64)
    eps = _log_uniform(gen, 1e-6, 1e-1, n)
    pm, pc, stats = project_with_stats(kind, zeros, cov, zeros, old_cov, eps, eps, diag=False)
    assert bool(torch.isfinite(pc).all())
    assert bool((torch.linalg.cholesky_ex(pc).info == 0).all())  # SPD
    assert stats.fallbacks <= n // 100 and stats.unconverged <= n // 100
    ok = ~(torch.linalg.cholesky_ex(cov).info != 0)
    ratio = cov_distance(kind, pc[ok], old_cov[ok], diag=False) / eps[ok]
    # KL and Frobenius meet the bound to 1e-6. W2 is measured on sqrtm(Sigma~): an entry
    # rounding of 1e-16 moves a root sqrt(1e-8) by 1e-16 / (2 sqrt(1e-8)) = 5e-13, whitening by
    # ||L_o^-1|| <= 1e4 makes that 5e-9 against ||L_o^-1 (S~ - S_o)|| = sqrt(eps) >= 1e-3: 1e-5.
    tolerance = 1e-5 if kind == "w2" else 1e-6
    assert float(ratio.max()) <= 1 + tolerance


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("diag", [True, False])
def test_unusable_states_fall_back_to_old_and_are_counted(kind, diag):
    dim = 3
    old_mean = torch.zeros(3, dim, dtype=F64)
    old_cov = torch.ones(3, dim, dtype=F64) if diag else torch.eye(dim, dtype=F64).expand(3, dim, dim).clone()
    mean = old_mean + 0.5
    cov = 2.0 * old_cov.clone()
    mean[1, 0] = float("nan")
    if diag:
        cov[2, 1] = -1.0  # not a variance
    else:
        cov[2] = -torch.eye(dim, dtype=F64)  # not SPD
    mean.requires_grad_()
    cov.requires_grad_()
    pm, pc, stats = project_with_stats(kind, mean, cov, old_mean, old_cov, 0.1, 0.1, diag=diag)
    expected_fallbacks = 1 if (kind == "frob" and not diag) else 2  # Frobenius needs no SPD input
    assert stats.fallbacks == expected_fallbacks
    assert bool(torch.isfinite(pm).all()) and bool(torch.isfinite(pc).all())
    assert torch.equal(pm[1], old_mean[1]) and torch.equal(pc[1], old_cov[1])
    (pm.sum() + pc.sum()).backward()
    assert bool(torch.isfinite(mean.grad[0]).all()) and bool(torch.isfinite(cov.grad[0]).all())


def test_solver_converges_on_extreme_ratios_and_stays_feasible():
    """Precision ratios from 1e-14 to 1e14 and bounds down to 1e-10."""
    gen = torch.Generator().manual_seed(23)
    ratio = _log_uniform(gen, 1e-14, 1e14, 3000, 5)
    bound = _log_uniform(gen, 1e-10, 10.0, 3000)
    s, info = solve_interpolation(ratio, bound)
    assert info.unconverged == 0
    assert info.iterations <= 60
    t = (1 - s[:, None]) + s[:, None] * ratio
    x = t - 1
    kl = 0.5 * (torch.log1p(x) - x / t).sum(-1)
    active = s < 1
    assert bool(((kl[active] / bound[active] - 1).abs() <= 1e-9).all())
    assert bool((s > 0).all() & (s <= 1).all())


def test_bad_arguments_raise_value_error_naming_them():
    mean = torch.zeros(4, 3, dtype=F64)
    var = torch.ones(4, 3, dtype=F64)
    with pytest.raises(ValueError, match="kind"):
        project("hellinger", mean, var, mean, var, 0.1, 0.1)
    with pytest.raises(ValueError, match=r"cov: expected variances \[\*B, d\]"):
        project("kl", mean, var[:, :2], mean, var, 0.1, 0.1)
    with pytest.raises(ValueError, match=r"cov: expected SPD matrices \[\*B, d, d\]"):
        project("kl", mean, var, mean, var, 0.1, 0.1, diag=False)
    with pytest.raises(ValueError, match="old_mean"):
        project("w2", mean, var, mean[:3], var, 0.1, 0.1)
    with pytest.raises(ValueError, match="mean_bound"):
        project("frob", mean, var, mean, var, -0.1, 0.1)
    with pytest.raises(ValueError, match="cov_bound"):
        project("frob", mean, var, mean, var, 0.1, torch.ones(5, dtype=F64))
    with pytest.raises(ValueError, match="old_cov"):
        project("kl", mean, var, mean, -var, 0.1, 0.1)
    with pytest.raises(ValueError, match="kind"):
        mean_distance(mean, mean, var, True)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("diag", [True, False])
def test_empty_batch_gives_empty_outputs(kind, diag):
    """A minibatch can end up with no states of a kind (e.g. after masking): [0, d] in, [0, d] out."""
    dim = 3
    mean = torch.zeros(0, dim, dtype=F64)
    cov = torch.ones(0, dim, dtype=F64) if diag else torch.eye(dim, dtype=F64).expand(0, dim, dim)
    pm, pc, stats = project_with_stats(kind, mean, cov, mean, cov, 0.1, 0.1, diag=diag)
    assert pm.shape == mean.shape and pc.shape == cov.shape
    assert stats.n_states == 0 and stats.cov_projected == 0 and stats.solver_iterations == 0
