"""Gradients of the projection layer: gradcheck (float64) for every kind, diagonal and full, with
states inside and outside the bounds, including the KL's implicit gradient; gap-free backward at
repeated eigenvalues; the regression loss's stop-gradient.
"""

from __future__ import annotations

import pytest
import torch

from trpl_ros.learning.projections import cov_distance, project, trust_region_loss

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


def _states(diag: bool, dim: int = 3):
    """Four states: inside both bounds, mean-only violation, cov-only violation, both violated."""
    gen = torch.Generator().manual_seed(11)
    old_mean = torch.randn(4, dim, generator=gen, dtype=F64)
    scale = torch.tensor([0.01, 2.0, 0.01, 2.0], dtype=F64)[:, None]
    mean = old_mean + scale * torch.randn(4, dim, generator=gen, dtype=F64)
    spread = torch.tensor([0.01, 0.01, 0.6, 0.6], dtype=F64)
    if diag:
        old_cov = 0.5 + torch.rand(4, dim, generator=gen, dtype=F64)
        cov = old_cov * torch.exp(spread[:, None] * torch.randn(4, dim, generator=gen, dtype=F64))
    else:
        a = torch.randn(4, dim, dim, generator=gen, dtype=F64)
        old_cov = a @ a.transpose(-1, -2) / dim + 0.5 * torch.eye(dim, dtype=F64)
        z = torch.randn(4, dim, dim, generator=gen, dtype=F64)
        factor = torch.linalg.matrix_exp(spread[:, None, None] * z)
        cov = factor @ old_cov @ factor.transpose(-1, -2)
    return mean, cov, old_mean, old_cov


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("diag", [True, False])
def test_gradcheck_inside_and_outside(kind, diag):
    mean, cov, old_mean, old_cov = _states(diag)
    eps_mu, eps_cov = 0.05, 0.02
    from trpl_ros.learning.projections import mean_distance
    md = mean_distance(kind, mean, old_mean, old_cov, diag)
    cd = cov_distance(kind, cov, old_cov, diag)
    assert (md > eps_mu).tolist() == [False, True, False, True]
    assert (cd > eps_cov).tolist() == [False, False, True, True]

    def layer(m, c):
        if not diag:  # gradcheck perturbs entries one at a time; project the symmetric part
            c = 0.5 * (c + c.transpose(-1, -2))
        return project(kind, m, c, old_mean, old_cov, eps_mu, eps_cov, diag=diag)

    inputs = (mean.clone().requires_grad_(), cov.clone().requires_grad_())
    assert torch.autograd.gradcheck(layer, inputs, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("kind", ["kl", "w2"])
def test_full_backward_is_finite_and_exact_at_repeated_eigenvalues(kind):
    """Isotropic covariances: differentiating through eigh would divide by zero gaps here."""
    dim = 4
    old_cov = torch.eye(dim, dtype=F64).expand(3, dim, dim).clone()
    cov = torch.tensor([3.0, 0.2, 1.0 + 1e-3], dtype=F64)[:, None, None] * old_cov
    mean = torch.zeros(3, dim, dtype=F64)

    def layer(c):
        c = 0.5 * (c + c.transpose(-1, -2))
        return project(kind, mean, c, mean, old_cov, 0.1, 0.01, diag=False)[1]

    assert torch.autograd.gradcheck(layer, (cov.clone().requires_grad_(),), atol=1e-6, rtol=1e-5)


def test_inside_states_have_identity_jacobian():
    mean, cov, old_mean, old_cov = _states(diag=True)
    mean, cov = mean[:1].requires_grad_(), cov[:1].requires_grad_()
    for kind in KINDS:
        pm, pc = project(kind, mean, cov, old_mean[:1], old_cov[:1], 0.05, 0.02)
        jac_m = torch.autograd.functional.jacobian(lambda m: project(kind, m, cov, old_mean[:1], old_cov[:1], 0.05, 0.02)[0], mean)
        jac_c = torch.autograd.functional.jacobian(lambda c: project(kind, mean, c, old_mean[:1], old_cov[:1], 0.05, 0.02)[1], cov)
        assert torch.equal(jac_m.reshape(3, 3), torch.eye(3, dtype=F64))
        assert torch.equal(jac_c.reshape(3, 3), torch.eye(3, dtype=F64))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("diag", [True, False])
def test_trust_region_loss_value_and_stop_gradient(kind, diag):
    mean, cov, old_mean, old_cov = _states(diag)
    mean, cov = mean.requires_grad_(), cov.requires_grad_()
    proj_mean, proj_cov = project(kind, mean, cov, old_mean, old_cov, 0.05, 0.02, diag=diag)
    loss = trust_region_loss(kind, mean, cov, proj_mean, proj_cov, diag=diag)
    from trpl_ros.learning.projections import mean_distance
    expected = (mean_distance(kind, mean, proj_mean.detach(), proj_cov.detach(), diag)
                + cov_distance(kind, cov, proj_cov.detach(), diag)).mean()
    torch.testing.assert_close(loss, expected, rtol=1e-12, atol=1e-15)
    # States inside both bounds are their own projection: they add nothing.
    assert float(mean_distance(kind, mean[:1].detach(), proj_mean[:1].detach(), proj_cov[:1].detach(), diag)) == 0.0
    # The gradient reaches the network outputs only through the distances, not the projection:
    # with the projection held fixed, d loss / d mean is the distance gradient alone.
    grad_mean, = torch.autograd.grad(loss, mean)
    fixed_m, fixed_c = proj_mean.detach(), proj_cov.detach()
    m2 = mean.detach().clone().requires_grad_()
    direct = (mean_distance(kind, m2, fixed_m, fixed_c, diag)).mean()
    grad_direct, = torch.autograd.grad(direct, m2)
    torch.testing.assert_close(grad_mean, grad_direct, rtol=1e-12, atol=1e-15)


def test_float32_inputs_come_back_float32_and_inside_states_bit_identical():
    mean, cov, old_mean, old_cov = _states(diag=False)
    mean32, cov32 = mean.float().requires_grad_(), cov.float().requires_grad_()
    pm, pc = project("kl", mean32, cov32, old_mean.float(), old_cov.float(), 0.05, 0.02, diag=False)
    assert pm.dtype == torch.float32 and pc.dtype == torch.float32
    assert torch.equal(pm[0], mean32[0]) and torch.equal(pc[0], cov32[0])
    # The bound holds up to the float32 rounding of the output (relative 2^-24 per entry).
    dist = cov_distance("kl", pc.detach().double(), old_cov, diag=False)
    assert float(dist.max()) <= 0.02 * (1 + 1e-4)
    (pm.sum() + pc.sum()).backward()
    assert mean32.grad.dtype == torch.float32 and torch.isfinite(cov32.grad).all()


def test_full_kl_closed_form_gradient_on_spread_spectra():
    """The written-out full-KL backward (s Lambda (H - c P) Lambda) against finite differences,
    d = 6, eigenvalue ratios up to ~50, a state inside the bound among them."""
    gen = torch.Generator().manual_seed(17)
    n, dim = 5, 6
    q, _ = torch.linalg.qr(torch.randn(n, dim, dim, generator=gen, dtype=F64))
    spectrum = torch.exp(torch.linspace(-2.0, 2.0, dim, dtype=F64)).expand(n, dim)
    old_cov = (q * spectrum.unsqueeze(-2)) @ q.transpose(-1, -2)
    z = torch.randn(n, dim, dim, generator=gen, dtype=F64)
    spread = torch.tensor([0.001, 0.05, 0.1, 0.2, 0.3], dtype=F64)[:, None, None]
    factor = torch.linalg.matrix_exp(spread * 0.5 * (z + z.transpose(-1, -2)))
    cov = factor @ old_cov @ factor.transpose(-1, -2)
    mean = torch.zeros(n, dim, dtype=F64)
    assert bool((cov_distance("kl", cov, old_cov, False) > 0.01).any())
    assert not bool((cov_distance("kl", cov, old_cov, False)[0] > 0.01))

    def layer(c):
        c = 0.5 * (c + c.transpose(-1, -2))
        return project("kl", mean, c, mean, old_cov, 0.1, 0.01, diag=False)[1]

    assert torch.autograd.gradcheck(layer, (cov.clone().requires_grad_(),), atol=1e-6, rtol=1e-5)
