"""Exactness of the trust-region projections on 10,000 random (new, old) pairs per kind, per
covariance representation and per dimension (issue 5).

Every projected state must satisfy the bounds (mean: relative 1e-9; covariance: relative 1e-6),
measured by reference formulas written here independently of the package (the issue's literal
formulas: inverses, slogdet/eigvals, eigh roots); states inside a bound must come back
bit-identical. Violations span about six orders of magnitude, so both branches are exercised.
"""

from __future__ import annotations

import math

import pytest
import torch

from trpl_ros.learning.projections import cov_distance, mean_distance, project, project_with_stats

N_PAIRS = 10_000
F64 = torch.float64


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Batched small ops gain nothing from a second thread on the shared 2-core CI machine, and
    lose a lot when the other core is busy."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _random_spd(gen: torch.Generator, n: int, dim: int) -> torch.Tensor:
    """SPD matrices with eigenvalues in about [0.05, 5]: random rotation, log-uniform spectrum."""
    q, _ = torch.linalg.qr(torch.randn(n, dim, dim, generator=gen, dtype=F64))
    eig = torch.exp(torch.empty(n, dim, dtype=F64).uniform_(math.log(0.05), math.log(5.0), generator=gen))
    return (q * eig.unsqueeze(-2)) @ q.transpose(-1, -2)


def random_pairs(seed: int, n: int, dim: int, diag: bool):
    """(mean, cov, old_mean, old_cov, mean_bound [n], cov_bound [n]) with log-uniform violations."""
    gen = torch.Generator().manual_seed(seed)
    log_uniform = lambda lo, hi, *shape: torch.exp(  # noqa: E731
        torch.empty(*shape, dtype=F64).uniform_(math.log(lo), math.log(hi), generator=gen))
    eps_mu = log_uniform(1e-4, 1e-1, n)
    eps_cov = log_uniform(1e-4, 1e-1, n)
    old_mean = torch.randn(n, dim, generator=gen, dtype=F64)
    if diag:
        old_cov = log_uniform(0.05, 5.0, n, dim)
        old_std = old_cov.sqrt()
    else:
        old_cov = _random_spd(gen, n, dim)
        old_std = torch.linalg.cholesky(old_cov)
    # Mean offsets from 0.03 to 30 times the bound's radius: some inside, most outside.
    direction = torch.randn(n, dim, generator=gen, dtype=F64)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    radius = eps_mu.sqrt() * log_uniform(0.03, 30.0, n)
    offset = radius[:, None] * direction
    mean = old_mean + (old_std * offset if diag else (old_std @ offset[..., None]).squeeze(-1))
    # Covariance perturbations exp(sigma Z) with sigma from 1e-3 to 1.
    sigma = log_uniform(1e-3, 1.0, n)
    if diag:
        cov = old_cov * torch.exp(2.0 * sigma[:, None] * torch.randn(n, dim, generator=gen, dtype=F64))
    else:
        z = torch.randn(n, dim, dim, generator=gen, dtype=F64) / math.sqrt(dim)
        factor = torch.linalg.matrix_exp(sigma[:, None, None] * z)
        cov = factor @ old_cov @ factor.transpose(-1, -2)
        cov = 0.5 * (cov + cov.transpose(-1, -2))
    return mean, cov, old_mean, old_cov, eps_mu, eps_cov


# --- reference distances, written from the formulas ----------------------------------

def ref_mean_distance(kind, mean, old_mean, old_cov, diag):
    delta = mean - old_mean
    if diag:
        maha = (delta * delta / old_cov).sum(-1)
    else:
        maha = (delta * torch.linalg.solve(old_cov, delta[..., None]).squeeze(-1)).sum(-1)
    return 0.5 * maha if kind == "kl" else maha


def _ref_sqrt(cov):
    eig, vec = torch.linalg.eigh(cov)
    return (vec * eig.clamp_min(0).sqrt().unsqueeze(-2)) @ vec.transpose(-1, -2)


def ref_cov_distance(kind, cov, old_cov, diag):
    if diag:
        ratio = cov / old_cov
        if kind == "kl":
            return 0.5 * ((ratio - 1.0) - torch.log1p(ratio - 1.0)).sum(-1)
        if kind == "w2":
            return (1.0 + ratio - 2.0 * (cov / old_cov).sqrt()).sum(-1)
        return ((cov - old_cov) ** 2).sum(-1)
    dim = cov.shape[-1]
    if kind == "kl":
        # eigenvalues of Sigma_o^-1 Sigma~ (real, positive); 0.5 sum(l - 1 - log l)
        lam = torch.linalg.eigvals(torch.linalg.solve(old_cov, cov)).real
        return 0.5 * ((lam - 1.0) - torch.log1p(lam - 1.0)).sum(-1)
    if kind == "w2":
        eye = torch.eye(dim, dtype=F64)
        old_inv_sqrt = torch.linalg.inv(_ref_sqrt(old_cov))
        inner = eye + torch.linalg.solve(old_cov, cov) - 2.0 * old_inv_sqrt @ _ref_sqrt(cov)
        return torch.diagonal(inner, dim1=-2, dim2=-1).sum(-1)
    return ((cov - old_cov) ** 2).sum((-2, -1))


CASES = [(kind, diag, dim) for kind in ("kl", "w2", "frob") for diag in (True, False) for dim in (1, 7, 17)]


@pytest.mark.parametrize("kind,diag,dim", CASES)
def test_every_state_meets_bounds_and_inside_states_are_untouched(kind, diag, dim):
    seed = 1000 * dim + 10 * ("kl", "w2", "frob").index(kind) + int(diag)
    mean, cov, old_mean, old_cov, eps_mu, eps_cov = random_pairs(seed, N_PAIRS, dim, diag)
    proj_mean, proj_cov, stats = project_with_stats(kind, mean, cov, old_mean, old_cov, eps_mu,
                                                    eps_cov, diag=diag)
    assert stats.fallbacks == 0 and stats.unconverged == 0

    mean_before = ref_mean_distance(kind, mean, old_mean, old_cov, diag)
    cov_before = ref_cov_distance(kind, cov, old_cov, diag)
    inside_mean, inside_cov = mean_before < eps_mu * (1 - 1e-9), cov_before < eps_cov * (1 - 1e-9)
    # Both branches are exercised, and the package's notion of "violated" matches the reference.
    assert 0.02 < inside_mean.double().mean() < 0.98
    assert 0.02 < inside_cov.double().mean() < 0.98
    assert stats.mean_projected == int((mean_before > eps_mu).sum())
    assert stats.cov_projected == int((cov_before > eps_cov).sum())

    mean_after = ref_mean_distance(kind, proj_mean, old_mean, old_cov, diag)
    cov_after = ref_cov_distance(kind, proj_cov, old_cov, diag)
    assert bool((mean_after <= eps_mu * (1 + 1e-9)).all()), (mean_after / eps_mu).max()
    assert bool((cov_after <= eps_cov * (1 + 1e-6)).all()), (cov_after / eps_cov).max()
    # Projected states land on the boundary (the projection is not merely feasible).
    projected_cov = ~inside_cov & (cov_before > eps_cov)
    assert torch.allclose(cov_after[projected_cov], eps_cov[projected_cov], rtol=1e-6, atol=0)
    projected_mean = ~inside_mean & (mean_before > eps_mu)
    assert torch.allclose(mean_after[projected_mean], eps_mu[projected_mean], rtol=1e-9, atol=0)

    assert torch.equal(proj_mean[inside_mean], mean[inside_mean])
    assert torch.equal(proj_cov[inside_cov], cov[inside_cov])
    if not diag:
        assert bool((torch.linalg.cholesky_ex(proj_cov).info == 0).all())
        assert torch.equal(proj_cov, proj_cov.transpose(-1, -2))


@pytest.mark.parametrize("kind", ["kl", "w2", "frob"])
@pytest.mark.parametrize("diag", [True, False])
def test_package_distances_match_reference(kind, diag):
    mean, cov, old_mean, old_cov, _, _ = random_pairs(7, 500, 5, diag)
    torch.testing.assert_close(mean_distance(kind, mean, old_mean, old_cov, diag),
                               ref_mean_distance(kind, mean, old_mean, old_cov, diag), rtol=1e-10, atol=0)
    torch.testing.assert_close(cov_distance(kind, cov, old_cov, diag),
                               ref_cov_distance(kind, cov, old_cov, diag), rtol=1e-8, atol=1e-14)


def test_batch_shape_and_scalar_bounds():
    """[*B] batch axes are kept, and a float bound means the same as a tensor of it."""
    mean, cov, old_mean, old_cov, _, _ = random_pairs(3, 24, 4, diag=False)
    shaped = [x.reshape(2, 3, 4, *x.shape[1:]) for x in (mean, cov, old_mean, old_cov)]
    pm, pc = project("kl", *shaped, 0.01, 0.02, diag=False)
    assert pm.shape == (2, 3, 4, 4) and pc.shape == (2, 3, 4, 4, 4)
    flat_m, flat_c = project("kl", mean, cov, old_mean, old_cov, torch.full((24,), 0.01, dtype=F64),
                             torch.full((24,), 0.02, dtype=F64), diag=False)
    assert torch.equal(pm.reshape(24, 4), flat_m) and torch.equal(pc.reshape(24, 4, 4), flat_c)
