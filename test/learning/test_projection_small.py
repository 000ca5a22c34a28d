"""The small-batch diagonal path (``_small_diag``: numba-compiled kernels in one fused autograd
Function) against the general torch path: same values (to rounding), gradients, masks,
fallbacks and counters, and the bounds met to 1e-10 on extreme inputs, at every batch size it
takes."""

from __future__ import annotations

import math

import pytest
import torch

from trpl_ros.learning.projections import (_small_diag, cov_distance, kl_dual_solver, mean_distance,
                                            project_with_stats, trust_region_loss)

F64 = torch.float64
KINDS = ("kl", "w2", "frob")


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _log_uniform(gen, lo, hi, *shape):
    return torch.exp(torch.empty(*shape, dtype=F64).uniform_(math.log(lo), math.log(hi), generator=gen))


def _inputs(n, dim, seed, extreme=False):
    gen = torch.Generator().manual_seed(seed)
    if extreme:
        old_cov = _log_uniform(gen, 1e-10, 1e4, n, dim)
        cov = _log_uniform(gen, 1e-10, 1e4, n, dim)
    else:
        old_cov = _log_uniform(gen, 0.01, 2.0, n, dim)
        cov = old_cov * torch.exp(0.3 * torch.randn(n, dim, generator=gen, dtype=F64))
    old_mean = torch.randn(n, dim, generator=gen, dtype=F64)
    mean = old_mean + 0.3 * old_cov.sqrt() * torch.randn(n, dim, generator=gen, dtype=F64)
    return mean, cov, old_mean, old_cov


def _both_paths(monkeypatch, kind, mean, cov, old_mean, old_cov, eps_mu, eps_cov):
    results = []
    for limit in (10 ** 9, -1):  # small path, then the general one
        monkeypatch.setattr(_small_diag, "SMALL_MAX_ENTRIES", limit)
        monkeypatch.setattr(_small_diag, "ONE_THREAD_MAX_ENTRIES", limit)
        m, c = mean.clone().requires_grad_(), cov.clone().requires_grad_()
        pm, pc, stats = project_with_stats(kind, m, c, old_mean, old_cov, eps_mu, eps_cov)
        gen = torch.Generator().manual_seed(5)
        gm = torch.randn(pm.shape, generator=gen, dtype=F64).to(pm.dtype)
        gc = torch.randn(pc.shape, generator=gen, dtype=F64).to(pc.dtype)
        (pm * gm).sum().add((pc * gc).sum()).backward()
        results.append((pm.detach(), pc.detach(), stats, m.grad, c.grad))
    return results


def _close(a, b, tol):
    assert a.dtype == b.dtype and a.shape == b.shape
    # Per entry, or against the largest entry (gradients that vanish analytically, e.g. d = 1 KL).
    err = (a.double() - b.double()).abs()
    assert bool((err <= tol * b.double().abs() + tol * float(b.double().abs().max()) + 1e-13).all())


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n,dim", [(1, 1), (1, 17), (8, 7), (32, 17), (64, 7), (256, 6), (4096, 17)])
def test_small_path_matches_general_path(monkeypatch, kind, n, dim):
    mean, cov, old_mean, old_cov = _inputs(n, dim, seed=n * 100 + dim)
    gen = torch.Generator().manual_seed(n)
    eps_cov = _log_uniform(gen, 1e-4, 1e-1, n)  # per state: some inside, some outside
    small, general = _both_paths(monkeypatch, kind, mean, cov, old_mean, old_cov, 0.05, eps_cov)
    assert small[2] == general[2]
    for a, b in zip(small[:2] + small[3:], general[:2] + general[3:]):
        _close(a, b, 1e-9)
    inside = ~(cov_distance(kind, cov, old_cov) > eps_cov)
    assert torch.equal(small[1][inside], cov[inside])


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_small_path_fallbacks_batch_shape_and_dtype(monkeypatch, kind, dtype):
    mean, cov, old_mean, old_cov = _inputs(24, 4, seed=3)
    cov[2, 1] = float("nan")
    cov[5, 0] = -1.0
    mean[7, 3] = float("inf")
    mean, cov = mean.to(dtype).reshape(2, 12, 4), cov.to(dtype).reshape(2, 12, 4)
    old_mean, old_cov = old_mean.reshape(2, 12, 4), old_cov.reshape(2, 12, 4)
    small, general = _both_paths(monkeypatch, kind, mean, cov, old_mean, old_cov, 0.01, 0.005)
    assert small[2] == general[2] and small[2].fallbacks == 3
    for a, b in zip(small[:2] + small[3:], general[:2] + general[3:]):
        assert bool(torch.isfinite(a).all())
        _close(a, b, 1e-9 if dtype == F64 else 1e-5)
    flat = small[1].reshape(24, 4)
    assert torch.equal(flat[2], old_cov.reshape(24, 4)[2].to(dtype))
    assert bool((small[4].reshape(24, 4)[[2, 5, 7]] == 0).all())


def _mixed_rows(n, dim, seed):
    """Inactive, active (mildly to extremely) and unusable rows, per-state tensor bounds."""
    mean, cov, old_mean, old_cov = _inputs(n, dim, seed)
    gen = torch.Generator().manual_seed(seed + 1)
    scale = _log_uniform(gen, 1e-3, 30.0, n, 1)  # from far inside to far outside both bounds
    mean = old_mean + scale.sqrt() * (mean - old_mean)
    cov = old_cov * (cov / old_cov) ** scale
    cov[3, 0] = float("nan")
    cov[5, dim - 1] = 0.0
    mean[7, 0] = float("-inf")
    return mean, cov, old_mean, old_cov, _log_uniform(gen, 1e-4, 0.1, n), _log_uniform(gen, 1e-5, 0.1, n)


@pytest.mark.parametrize("kind,halley_steps", [("kl", 2), ("kl", 0), ("w2", 2), ("frob", 2)])
@pytest.mark.parametrize("dim", [1, 17])
def test_compiled_kernels_match_general_path_on_mixed_rows(monkeypatch, kind, dim, halley_steps):
    """Tight agreement (1e-12, gradients 1e-10) of the compiled path with the torch one on rows
    of every kind; with no Halley steps every active KL state is left to the bracketing solver
    (the compiled path's rejected-state completion)."""
    monkeypatch.setattr(_small_diag, "HALLEY_STEPS", halley_steps)
    monkeypatch.setattr(kl_dual_solver, "HALLEY_STEPS", halley_steps)
    n = 96
    mean, cov, old_mean, old_cov, eps_mu, eps_cov = _mixed_rows(n, dim, seed=dim + 10 * halley_steps)
    small, general = _both_paths(monkeypatch, kind, mean, cov, old_mean, old_cov, eps_mu, eps_cov)
    stats = small[2]
    assert stats == general[2] and stats.fallbacks == 3
    assert 0 < stats.mean_projected < n - 3 and 0 < stats.cov_projected < n - 3
    if kind == "kl":
        assert stats.solver_iterations > halley_steps if halley_steps == 0 else stats.solver_iterations >= 2
    for a, b in zip(small[:2], general[:2]):
        _close(a, b, 1e-12)
    for a, b in zip(small[3:], general[3:]):
        _close(a, b, 1e-10)
    pm, pc, _, gm, gc = small
    drop = torch.zeros(n, dtype=torch.bool)
    drop[[3, 5, 7]] = True
    assert torch.equal(pm[drop], old_mean[drop]) and torch.equal(pc[drop], old_cov[drop])
    assert bool((gm[drop] == 0).all()) and bool((gc[drop] == 0).all())
    keep = ~drop
    usable_mean = torch.where(drop[:, None], old_mean, mean)
    usable_cov = torch.where(drop[:, None], old_cov, cov)
    mean_inside = ~(mean_distance(kind, usable_mean, old_mean, old_cov) > eps_mu) & keep
    cov_inside = ~(cov_distance(kind, usable_cov, old_cov) > eps_cov) & keep
    assert bool(mean_inside.any()) and bool(cov_inside.any())
    assert torch.equal(pm[mean_inside], mean[mean_inside]) and torch.equal(pc[cov_inside], cov[cov_inside])
    assert float((mean_distance(kind, pm, old_mean, old_cov) / eps_mu)[keep].max()) <= 1 + 1e-10
    ratio = (cov_distance(kind, pc, old_cov) / eps_cov)[keep]
    assert float(ratio.max()) <= 1 + 1e-10
    if kind == "kl":
        active = ~cov_inside & keep
        assert float((ratio[active[keep]] - 1).abs().max()) <= 1e-10


def test_small_path_checks_and_double_backward():
    mean, cov, old_mean, old_cov = _inputs(4, 3, seed=2)
    bad = old_mean.clone()
    bad[1, 2] = float("nan")
    with pytest.raises(ValueError, match=r"old_mean: expected finite values"):
        project_with_stats("kl", mean, cov, bad, old_cov, 0.01, 0.01)
    bad = old_cov.clone()
    bad[2, 0] = 0.0
    with pytest.raises(ValueError, match=r"old_cov: expected positive variances"):
        project_with_stats("w2", mean, cov, old_mean, bad, 0.01, 0.01)
    m, c = mean.clone().requires_grad_(), cov.clone().requires_grad_()
    pm, pc, _ = project_with_stats("kl", m, c, old_mean, old_cov, 1e-3, 1e-3)
    grads = torch.autograd.grad((pm.square().sum() + pc.sum()), (m, c), create_graph=True)
    with pytest.raises(RuntimeError):  # the written-out backward is not differentiable
        grads[0].sum().backward()


@pytest.mark.parametrize("kind", KINDS)
def test_small_path_extreme_inputs_meet_the_bounds(kind):
    mean, cov, old_mean, old_cov = _inputs(2000, 4, seed=21, extreme=True)
    gen = torch.Generator().manual_seed(22)
    eps = _log_uniform(gen, 1e-8, 1e-1, 2000)
    assert mean.numel() <= _small_diag.SMALL_MAX_ENTRIES
    pm, pc, stats = project_with_stats(kind, mean, cov, old_mean, old_cov, eps, eps)
    assert stats.fallbacks == 0 and stats.unconverged == 0
    assert float((mean_distance(kind, pm, old_mean, old_cov) / eps).max()) <= 1 + 1e-6
    ratio = cov_distance(kind, pc, old_cov) / eps
    assert float(ratio.max()) <= 1 + 1e-6
    projected = cov_distance(kind, cov, old_cov) > eps
    if kind == "kl":
        assert float((ratio[projected] - 1).abs().max()) <= 1e-10


@pytest.mark.parametrize("kind", KINDS)
def test_small_path_gradcheck(kind):
    mean, cov, old_mean, old_cov = _inputs(6, 3, seed=9)
    mean[0] = old_mean[0] + 1e-3
    cov[1] = old_cov[1] * 1.001

    def layer(m, c):
        pm, pc, _ = project_with_stats(kind, m, c, old_mean, old_cov, 0.02, 0.01)
        return pm, pc

    assert torch.autograd.gradcheck(layer, (mean.requires_grad_(), cov.requires_grad_()))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_trust_region_loss_fast_path_matches_distances(kind, dtype):
    mean, cov, old_mean, old_cov = _inputs(40, 6, seed=4)
    pm, pc = project_with_stats(kind, mean, cov, old_mean, old_cov, 0.05, 0.005)[:2]
    mean, cov = mean.to(dtype).requires_grad_(), cov.to(dtype).requires_grad_()
    loss = trust_region_loss(kind, mean, cov, pm, pc)
    loss.backward()
    m2, c2 = mean.detach().clone().requires_grad_(), cov.detach().clone().requires_grad_()
    ref = (mean_distance(kind, m2, pm.detach(), pc.detach())
           + cov_distance(kind, c2, pc.detach()).to(dtype)).mean()
    ref.backward()
    assert loss.dtype == dtype
    tol = 1e-12 if dtype == F64 else 1e-5
    _close(loss.detach(), ref.detach(), tol)
    _close(mean.grad, m2.grad, tol)
    _close(cov.grad, c2.grad, tol)
    with pytest.raises(ValueError, match="cov"):
        trust_region_loss(kind, mean, -cov.detach(), pm, pc)
