"""Optimality of the projections against an independent constrained solver (scipy SLSQP), the
thesis' Theorem 1 on entropies, entropy control, and the analytic KL / entropy.

Each projection solves ``argmin d(x~, x)  s.t.  d(x~, x_old) <= eps`` in its own parametrisation:
the mean (Mahalanobis under Sigma_o), Sigma~ (Frobenius), the symmetric root S~ (W2, norm
``||L_o^-1 (S~ - S)||_F^2``), and Sigma~ = L L^T (KL, objective ``KL(Sigma~ || Sigma)``).
SLSQP, started from the old and the new point, must find no feasible point with a smaller
objective than ours (relative 1e-6).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import torch

from trpl_ros.learning.projections import (entropy_control, gaussian_entropy, gaussian_kl, project,
                                           target_entropy)

F64 = torch.float64


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Batched small ops gain nothing from a second thread on the shared 2-core CI machine, and
    lose a lot when the other core is busy."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _sym_from_vech(vec: np.ndarray, dim: int) -> np.ndarray:
    mat = np.zeros((dim, dim))
    mat[np.tril_indices(dim)] = vec
    return mat + np.tril(mat, -1).T


def _kl_cov(p: np.ndarray, q: np.ndarray) -> float:
    """Covariance part of KL(N(0, p) || N(0, q))."""
    dim = p.shape[0]
    qinv_p = np.linalg.solve(q, p)
    return 0.5 * (np.trace(qinv_p) - dim - np.linalg.slogdet(qinv_p)[1])


def _problem(kind: str, cov: np.ndarray, old: np.ndarray, diag: bool):
    """(parametrisation -> Sigma~, objective(x), constraint(x), x_new, x_old) for scipy."""
    dim = cov.shape[0]
    l_old_inv = np.linalg.inv(np.linalg.cholesky(old))
    if kind == "frob":
        to_cov = (lambda x: np.diag(x)) if diag else (lambda x: _sym_from_vech(x, dim))
        obj = lambda x: np.sum((to_cov(x) - cov) ** 2)  # noqa: E731
        con = lambda x: np.sum((to_cov(x) - old) ** 2)  # noqa: E731
        pack = (lambda m: np.diag(m)) if diag else (lambda m: m[np.tril_indices(dim)])
        return to_cov, obj, con, pack(cov), pack(old)
    if kind == "w2":
        root, old_root = np.real(scipy.linalg.sqrtm(cov)), np.real(scipy.linalg.sqrtm(old))
        to_root = (lambda x: np.diag(x)) if diag else (lambda x: _sym_from_vech(x, dim))
        obj = lambda x: np.sum((l_old_inv @ (to_root(x) - root)) ** 2)  # noqa: E731
        con = lambda x: np.sum((l_old_inv @ (to_root(x) - old_root)) ** 2)  # noqa: E731
        pack = (lambda m: np.diag(m)) if diag else (lambda m: m[np.tril_indices(dim)])
        to_cov = lambda x: to_root(x) @ to_root(x)  # noqa: E731
        return to_cov, obj, con, pack(root), pack(old_root)

    # KL: Sigma~ = L L^T, L lower triangular with log-diagonal (diag: log-variances)
    def to_cov(x):
        if diag:
            return np.diag(np.exp(x))
        low = np.zeros((dim, dim))
        low[np.tril_indices(dim)] = x
        low[np.diag_indices(dim)] = np.exp(low[np.diag_indices(dim)])
        return low @ low.T

    def pack(m):
        if diag:
            return np.log(np.diag(m))
        low = np.linalg.cholesky(m)
        low[np.diag_indices(dim)] = np.log(low[np.diag_indices(dim)])
        return low[np.tril_indices(dim)]

    return (to_cov, lambda x: _kl_cov(to_cov(x), cov), lambda x: _kl_cov(to_cov(x), old),
            pack(cov), pack(old))


def _scipy_best(obj, con, eps, starts):
    best = math.inf
    for start in starts:
        res = scipy.optimize.minimize(obj, start, method="SLSQP",
                                      constraints=[{"type": "ineq", "fun": lambda x: eps - con(x)}],
                                      options={"ftol": 1e-15, "maxiter": 1000})
        if con(res.x) <= eps * (1 + 1e-9):
            best = min(best, obj(res.x))
    assert math.isfinite(best), "scipy found no feasible point"
    return best


def _pair(seed, dim, diag):
    rng = np.random.default_rng(seed)
    if diag:
        old = np.diag(rng.uniform(0.3, 2.0, dim))
        cov = np.diag(np.diag(old) * np.exp(rng.normal(0, 0.5, dim)))
    else:
        a = rng.normal(size=(dim, dim))
        old = a @ a.T / dim + 0.5 * np.eye(dim)
        f = scipy.linalg.expm(0.4 * rng.normal(size=(dim, dim)))
        cov = f @ old @ f.T
    return cov, old


@pytest.mark.parametrize("kind", ["kl", "w2", "frob"])
@pytest.mark.parametrize("diag,dim", [(True, 1), (True, 4), (False, 2), (False, 3)])
def test_no_feasible_point_closer_than_the_projection(kind, diag, dim):
    for seed in range(3):
        cov, old = _pair(seed, dim, diag)
        to_cov, obj, con, x_new, x_old = _problem(kind, cov, old, diag)
        eps = 0.2 * con(x_new)  # the projection is active, the bound 5x tighter than the step
        t = lambda m: torch.from_numpy(np.diag(m).copy() if diag else m)  # noqa: E731
        zeros = torch.zeros(1, dim, dtype=F64)
        _, proj = project(kind, zeros, t(cov)[None], zeros, t(old)[None], 1.0, eps, diag=diag)
        proj = np.diag(proj[0].numpy()) if diag else proj[0].numpy()
        _, obj_p, con_p, _, _ = _problem(kind, cov, old, diag)
        ours_x = _problem(kind, proj, old, diag)[3]  # our Sigma~ in the same parametrisation
        ours, ours_con = obj_p(ours_x), con_p(ours_x)
        assert ours_con <= eps * (1 + 1e-6)
        best = _scipy_best(obj, con, eps, [x_old, x_new, 0.5 * (x_old + x_new)])
        assert ours <= best * (1 + 1e-6) + 1e-12, (ours, best)


def test_mean_projection_is_the_closest_feasible_mean():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 3))
    old_cov = a @ a.T + 0.5 * np.eye(3)
    prec = np.linalg.inv(old_cov)
    old_mean, mean = rng.normal(size=3), rng.normal(size=3) * 3
    for kind, eps in (("kl", 0.05), ("w2", 0.1)):
        scale = 0.5 if kind == "kl" else 1.0
        obj = lambda x: (x - mean) @ prec @ (x - mean)  # noqa: E731
        con = lambda x: scale * (x - old_mean) @ prec @ (x - old_mean)  # noqa: E731
        best = _scipy_best(obj, con, eps, [old_mean, mean])
        t = lambda v: torch.from_numpy(v)[None]  # noqa: E731
        pm, _ = project(kind, t(mean), t(old_cov), t(old_mean), t(old_cov), eps, 1.0, diag=False)
        ours = obj(pm[0].numpy())
        assert con(pm[0].numpy()) <= eps * (1 + 1e-9)
        assert ours <= best * (1 + 1e-6)


@pytest.mark.parametrize("diag", [True, False])
def test_theorem_1_entropy_of_projection(diag):
    """Frobenius / W2: H~ >= min(H, H_old); KL: H~ <= max(H, H_old) (thesis Theorem 1)."""
    gen = torch.Generator().manual_seed(3)
    n, dim = 2000, 5
    if diag:
        old = torch.exp(torch.randn(n, dim, generator=gen, dtype=F64))
        cov = old * torch.exp(torch.randn(n, dim, generator=gen, dtype=F64))
    else:
        a = torch.randn(n, dim, dim, generator=gen, dtype=F64)
        old = a @ a.transpose(-1, -2) / dim + 0.1 * torch.eye(dim, dtype=F64)
        f = torch.linalg.matrix_exp(0.7 * torch.randn(n, dim, dim, generator=gen, dtype=F64))
        cov = f @ old @ f.transpose(-1, -2)
    zeros = torch.zeros(n, dim, dtype=F64)
    h_new, h_old = gaussian_entropy(cov, diag), gaussian_entropy(old, diag)
    for kind in ("frob", "w2", "kl"):
        _, proj = project(kind, zeros, cov, zeros, old, 1.0, 0.05, diag=diag)
        h_proj = gaussian_entropy(proj, diag)
        if kind == "kl":
            assert bool((h_proj <= torch.maximum(h_new, h_old) + 1e-10).all())
        else:
            assert bool((h_proj >= torch.minimum(h_new, h_old) - 1e-10).all())


def test_entropy_control_reaches_target_exactly():
    gen = torch.Generator().manual_seed(4)
    var = torch.exp(torch.randn(100, 6, generator=gen, dtype=F64))
    a = torch.randn(100, 6, 6, generator=gen, dtype=F64)
    full = a @ a.transpose(-1, -2) + 0.1 * torch.eye(6, dtype=F64)
    for cov, diag in ((var, True), (full, False)):
        h = gaussian_entropy(cov, diag)
        beta = float(h.median())
        out = entropy_control(cov, beta, diag=diag)
        h_out = gaussian_entropy(out, diag)
        below = h < beta
        torch.testing.assert_close(h_out[below], torch.full_like(h_out[below], beta), rtol=0, atol=1e-12)
        assert torch.equal(out[~below], cov[~below])
        # The shape is kept: the covariance is scaled, not deformed.
        ratio = out[below] / cov[below]
        torch.testing.assert_close(ratio, ratio.flatten(1)[:, :1].reshape(-1, *([1] * (ratio.dim() - 1))).expand_as(ratio))
        out_eq = entropy_control(cov, beta, diag=diag, equality=True)
        torch.testing.assert_close(gaussian_entropy(out_eq, diag), torch.full_like(h, beta), rtol=0, atol=1e-12)


def test_target_entropy_schedule():
    assert target_entropy(0, 100, 5.0, -2.0, 0.5) == 5.0
    assert target_entropy(100, 100, 5.0, -2.0, 0.5) == pytest.approx(-2.0 + 7.0 * 0.5 ** 10, rel=1e-15)
    assert target_entropy(30, 100, 5.0, -2.0, 0.5) == pytest.approx(-2.0 + 7.0 * 0.5 ** 3, rel=1e-15)
    with pytest.raises(ValueError, match="temperature"):
        target_entropy(0, 10, 1.0, 0.0, 1.5)


def test_gaussian_kl_is_forward_kl_and_matches_1d_closed_form():
    mu_o, s_o, mu, s = 0.3, 0.7, -0.4, 1.9
    expected = math.log(s / s_o) + (s_o ** 2 + (mu_o - mu) ** 2) / (2 * s ** 2) - 0.5
    t = lambda x: torch.tensor([[x]], dtype=F64)  # noqa: E731
    kl = gaussian_kl(t(mu), t(s ** 2), t(mu_o), t(s_o ** 2), diag=True)
    assert float(kl) == pytest.approx(expected, rel=1e-14)
    kl_full = gaussian_kl(t(mu), t(s ** 2)[..., None], t(mu_o), t(s_o ** 2)[..., None], diag=False)
    assert float(kl_full) == pytest.approx(expected, rel=1e-14)
    # Full covariance against slogdet/trace/solve.
    gen = torch.Generator().manual_seed(9)
    a, b = torch.randn(2, 4, 4, generator=gen, dtype=F64)
    cov, old = a @ a.T + torch.eye(4, dtype=F64), b @ b.T + torch.eye(4, dtype=F64)
    m, om = torch.randn(2, 4, generator=gen, dtype=F64)
    d = m - om
    ref = 0.5 * (d @ torch.linalg.solve(cov, d) + torch.trace(torch.linalg.solve(cov, old)) - 4
                 + torch.logdet(cov) - torch.logdet(old))
    torch.testing.assert_close(gaussian_kl(m[None], cov[None], om[None], old[None], diag=False)[0], ref,
                               rtol=1e-12, atol=0)


def test_gaussian_entropy_closed_form():
    var = torch.tensor([[0.5, 2.0, 3.0]], dtype=F64)
    expected = 0.5 * math.log((2 * math.pi * math.e) ** 3 * 3.0)
    assert float(gaussian_entropy(var, diag=True)) == pytest.approx(expected, rel=1e-14)
    assert float(gaussian_entropy(torch.diag_embed(var), diag=False)) == pytest.approx(expected, rel=1e-14)
