"""The full-covariance CPU path (``_small_full``: numba kernels in one fused autograd Function,
KL and Frobenius) against the general torch path: same values and gradients (to 1e-10), masks,
fallbacks and counters, states inside a bound bit-identical, the bounds met, at several batch
sizes; its rare-state completion (ill-conditioned, guard-rejected) and its eigenvalue kernel."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trpl_ros.learning.projections import (_full_kernels, _small_full, cov_distance, kl_dual_solver,
                                            mean_distance, project_with_stats)

F64 = torch.float64
KINDS = ("kl", "frob")


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _spd(gen, n, dim, spread=1.0):
    a = torch.randn(n, dim, dim, generator=gen, dtype=F64)
    return spread * (a @ a.mT) / dim + 0.3 * torch.eye(dim, dtype=F64)


def _inputs(n, dim, seed, scale=0.3):
    """Old and new Gaussians; ``scale [n]`` or float sets how far the new ones move."""
    gen = torch.Generator().manual_seed(seed)
    old_cov = _spd(gen, n, dim)
    scale = torch.as_tensor(scale, dtype=F64).reshape(-1, 1, 1)
    factor = torch.eye(dim, dtype=F64) + scale / math.sqrt(dim) * torch.randn(n, dim, dim, generator=gen,
                                                                             dtype=F64)
    cov = factor @ old_cov @ factor.mT
    old_mean = torch.randn(n, dim, generator=gen, dtype=F64)
    mean = old_mean + 0.3 * torch.randn(n, dim, generator=gen, dtype=F64)
    return mean, cov, old_mean, old_cov


def _both_paths(monkeypatch, kind, mean, cov, old_mean, old_cov, eps_mu, eps_cov):
    """``(proj_mean, proj_cov, stats, grad_mean, grad_cov)`` of the new path, then the general."""
    results = []
    for limit in (10 ** 9, -1):
        monkeypatch.setattr(_small_full, "SMALL_MAX_ENTRIES", limit)
        monkeypatch.setattr(_small_full, "ONE_THREAD_MAX_ENTRIES", limit)
        m, c = mean.clone().requires_grad_(), cov.clone().requires_grad_()
        pm, pc, stats = project_with_stats(kind, m, c, old_mean, old_cov, eps_mu, eps_cov, diag=False)
        gen = torch.Generator().manual_seed(5)
        gm = torch.randn(pm.shape, generator=gen, dtype=F64).to(pm.dtype)
        gc = torch.randn(pc.shape, generator=gen, dtype=F64).to(pc.dtype)
        (pm * gm).sum().add((pc * gc).sum()).backward()
        results.append((pm.detach(), pc.detach(), stats, m.grad, c.grad))
    return results


def _close(a, b, tol):
    assert a.dtype == b.dtype and a.shape == b.shape
    err = (a.double() - b.double()).abs()
    assert bool((err <= tol * b.double().abs() + tol * float(b.double().abs().max()) + 1e-13).all())


def _log_uniform(gen, lo, hi, n):
    return torch.exp(torch.empty(n, dtype=F64).uniform_(math.log(lo), math.log(hi), generator=gen))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n,dim", [(1, 1), (1, 17), (8, 7), (32, 17), (64, 5), (256, 3)])
def test_full_path_matches_general_path(monkeypatch, kind, n, dim):
    gen = torch.Generator().manual_seed(n + dim)
    mean, cov, old_mean, old_cov = _inputs(n, dim, seed=n * 100 + dim, scale=_log_uniform(gen, 0.01, 1.0, n))
    eps_cov = _log_uniform(gen, 1e-4, 1e-1, n)  # per state: some inside, some outside
    new, general = _both_paths(monkeypatch, kind, mean, cov, old_mean, old_cov, 0.05, eps_cov)
    assert new[2] == general[2]
    for a, b in zip(new[:2] + new[3:], general[:2] + general[3:]):
        _close(a, b, 1e-10)
    inside = ~(cov_distance(kind, cov, old_cov, diag=False) > eps_cov)
    assert torch.equal(new[1][inside], cov[inside])
    gen = torch.Generator().manual_seed(5)  # the upstream gradients of _both_paths
    torch.randn((n, dim), generator=gen, dtype=F64)
    assert torch.equal(new[4][inside], torch.randn((n, dim, dim), generator=gen, dtype=F64)[inside])
    ratio = cov_distance(kind, new[1], old_cov, diag=False) / eps_cov
    assert float(ratio.max()) <= 1 + 1e-10
    if kind == "kl" and bool((~inside).any()):
        assert float((ratio[~inside] - 1).abs().max()) <= 1e-10


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_full_path_fallbacks_batch_shape_and_dtype(monkeypatch, kind, dtype):
    mean, cov, old_mean, old_cov = _inputs(24, 4, seed=3)
    cov[2, 1, 1] = float("nan")
    cov[5] = -cov[5]  # not SPD: a KL fallback; Frobenius projects it (it never factorises Sigma)
    mean[7, 3] = float("inf")
    cov[9, 0, 3] = float("inf")
    mean, cov = mean.to(dtype).reshape(2, 12, 4), cov.to(dtype).reshape(2, 12, 4, 4)
    old_mean, old_cov = old_mean.reshape(2, 12, 4), old_cov.reshape(2, 12, 4, 4)
    new, general = _both_paths(monkeypatch, kind, mean, cov, old_mean, old_cov, 0.01, 0.005)
    bad = [2, 5, 7, 9] if kind == "kl" else [2, 7, 9]
    assert new[2] == general[2] and new[2].fallbacks == len(bad)
    for a, b in zip(new[:2] + new[3:], general[:2] + general[3:]):
        assert a.dtype == dtype and bool(torch.isfinite(a).all())
        _close(a, b, 1e-9 if dtype == F64 else 1e-5)
    flat = new[1].reshape(24, 4, 4)
    assert torch.equal(flat[bad], old_cov.reshape(24, 4, 4)[bad].to(dtype))
    assert bool((new[3].reshape(24, 4)[bad] == 0).all()) and bool((new[4].reshape(24, 4, 4)[bad] == 0).all())


@pytest.mark.parametrize("halley_steps", [2, 0])
def test_flagged_states_ill_conditioned_and_rejected(monkeypatch, halley_steps):
    """Condition numbers about 1e9 (the SVD branch) and, with no Halley steps, every active
    state rejected by the guard (the bracketing solver): both completed by the torch path."""
    monkeypatch.setattr(_small_full, "HALLEY_STEPS", halley_steps)
    monkeypatch.setattr(kl_dual_solver, "HALLEY_STEPS", halley_steps)
    n, dim = 40, 6
    mean, cov, old_mean, old_cov = _inputs(n, dim, seed=11)
    gen = torch.Generator().manual_seed(12)
    q, _ = torch.linalg.qr(torch.randn(n // 4, dim, dim, generator=gen, dtype=F64))
    spectrum = torch.logspace(0, 9, dim, dtype=F64) * 1e-4
    cov[: n // 4] = (q * spectrum) @ q.mT  # W with condition number ~1e9
    eps_cov = _log_uniform(gen, 1e-3, 1e-1, n)
    new, general = _both_paths(monkeypatch, "kl", mean, cov, old_mean, old_cov, 0.05, eps_cov)
    assert new[2] == general[2] and new[2].fallbacks == 0
    assert new[2].solver_iterations > halley_steps
    ill = slice(0, n // 4)
    fine = slice(n // 4, n)
    for a, b in zip(new[:2], general[:2]):
        _close(a, b, 1e-10)
    for a, b in zip(new[3:], general[3:]):
        _close(a[fine], b[fine], 1e-10)
        # two algebraically equal backward formulas; rounding grows with cond(W) = 1e9
        _close(a[ill], b[ill], 1e-6)
    ratio = cov_distance("kl", new[1], old_cov, diag=False) / eps_cov
    active = cov_distance("kl", cov, old_cov, diag=False) > eps_cov
    assert bool(active[ill].all())
    assert float((ratio[active] - 1).abs().max()) <= 1e-6  # the check's own Cholesky at cond 1e9
    assert float((ratio[fine][active[fine]] - 1).abs().max()) <= 1e-10


@pytest.mark.parametrize("kind", KINDS)
def test_full_path_gradcheck(kind):
    mean, cov, old_mean, old_cov = _inputs(6, 3, seed=9)
    mean[0] = old_mean[0] + 1e-3
    cov[1] = old_cov[1] * 1.001

    def layer(m, c):
        pm, pc, _ = project_with_stats(kind, m, c, old_mean, old_cov, 0.02, 0.01, diag=False)
        return pm, pc

    assert _small_full.applies(kind, mean, cov, old_mean, old_cov, False)
    assert torch.autograd.gradcheck(layer, (mean.requires_grad_(), cov.requires_grad_()))


def test_full_path_checks_and_double_backward():
    mean, cov, old_mean, old_cov = _inputs(4, 3, seed=2)
    bad = old_mean.clone()
    bad[1, 2] = float("nan")
    with pytest.raises(ValueError, match=r"old_mean: expected finite values"):
        project_with_stats("kl", mean, cov, bad, old_cov, 0.01, 0.01, diag=False)
    bad = old_cov.clone()
    bad[2] = -bad[2]
    for kind in KINDS:
        with pytest.raises(ValueError, match=r"old_cov: expected SPD matrices \[\*B, d, d\]; 1 are not"):
            project_with_stats(kind, mean, cov, old_mean, bad, 0.01, 0.01, diag=False)
    m, c = mean.clone().requires_grad_(), cov.clone().requires_grad_()
    pm, pc, _ = project_with_stats("kl", m, c, old_mean, old_cov, 1e-3, 1e-3, diag=False)
    grads = torch.autograd.grad((pm.square().sum() + pc.sum()), (m, c), create_graph=True)
    with pytest.raises(RuntimeError):  # the written-out backward is not differentiable
        grads[1].sum().backward()


def test_full_path_bounds_on_spread_inputs():
    """Violations over six orders of magnitude and bounds down to 1e-8, d = 17."""
    n, dim = 200, 17
    gen = torch.Generator().manual_seed(30)
    mean, cov, old_mean, old_cov = _inputs(n, dim, seed=31, scale=_log_uniform(gen, 1e-3, 2.0, n))
    eps = _log_uniform(gen, 1e-8, 1e-1, n)
    pm, pc, stats = project_with_stats("kl", mean, cov, old_mean, old_cov, eps, eps, diag=False)
    assert stats.fallbacks == 0 and stats.unconverged == 0 and stats.cov_projected > n // 2
    assert float((mean_distance("kl", pm, old_mean, old_cov, diag=False) / eps).max()) <= 1 + 1e-10
    ratio = cov_distance("kl", pc, old_cov, diag=False) / eps
    projected = cov_distance("kl", cov, old_cov, diag=False) > eps
    # Re-measuring KL of Sigma~ (a fresh Cholesky) has its own rounding, about 1e-16 / eps
    # relative: 1e-10 holds from eps = 1e-4 on, 1e-9 down to 1e-8 (the solver's guard: 1e-10).
    assert float(ratio.max()) <= 1 + 1e-9
    assert float((ratio[projected] - 1).abs().max()) <= 1e-9
    assert float((ratio[projected & (eps >= 1e-4)] - 1).abs().max()) <= 1e-10


@pytest.mark.parametrize("dim", [1, 2, 3, 17, 38])
def test_eigenvalue_kernel_matches_lapack(dim):
    rng = np.random.default_rng(dim)
    work, scratch, out = np.empty((dim, dim)), np.empty(3 * dim), np.empty(dim)
    mats = [np.eye(dim), 2.5 * np.eye(dim)]  # repeated eigenvalues
    for _ in range(20):
        a = rng.standard_normal((dim, dim))
        mats.append(a @ a.T + 1e-3 * np.eye(dim))
    q, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
    mats.append((q * np.repeat([1.0, 3.0], dim)[:dim]) @ q.T)  # two clusters
    for mat in mats:
        assert _full_kernels._eigvalsh(mat, work, scratch, out)
        ref = np.linalg.eigvalsh(mat)
        assert np.abs(out - ref).max() <= 1e-13 * np.abs(ref).max()


@pytest.mark.parametrize("dim", [2, 5, 17, 38])
def test_eigenvalue_kernel_on_ill_conditioned_and_graded_spectra(dim):
    """Prescribed spectra with condition numbers 1 to 1e12, near-identity matrices (the whitened
    covariances the layer sees), graded ones; only the lower triangle is read."""
    rng = np.random.default_rng(100 + dim)
    work, scratch, out = np.empty((dim, dim)), np.empty(3 * dim), np.empty(dim)
    for cond in (1.0 + 1e-3, 10.0, 1e4, 1e8, 1e12):
        for _ in range(5):
            q, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
            spectrum = np.exp(rng.uniform(0.0, math.log(cond), dim))
            spectrum[:2] = (1.0, cond)
            mat = (q * spectrum) @ q.T
            mat = 0.5 * (mat + mat.T)
            ref = np.linalg.eigvalsh(mat)
            garbage = mat + np.triu(rng.standard_normal((dim, dim)), 1)  # upper triangle unread
            assert _full_kernels._eigvalsh(garbage, work, scratch, out)
            assert np.all(np.diff(out) >= 0)
            assert np.abs(out - ref).max() <= 1e-13 * ref.max()
            if cond <= 10.0:  # well conditioned: every eigenvalue to 1e-12 relative
                assert np.abs(out / ref - 1.0).max() <= 1e-12
    near_identity = np.eye(dim) + 1e-6 * (lambda a: a + a.T)(rng.standard_normal((dim, dim)))
    scale = np.logspace(0, 6, dim)
    graded = scale[:, None] * (np.eye(dim) + 0.1 * (lambda a: a @ a.T)(rng.standard_normal((dim, dim))) / dim) * scale
    for mat in (near_identity, graded):
        ref = np.linalg.eigvalsh(mat)
        assert _full_kernels._eigvalsh(mat, work, scratch, out)
        assert np.abs(out - ref).max() <= 1e-13 * np.abs(ref).max()
