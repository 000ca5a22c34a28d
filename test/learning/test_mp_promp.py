"""ProMP against the normalized-Gaussian formula, its exact velocity, fit, shapes and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trpl_ros.learning.mp import ProMP

F64 = torch.float64


def promp_reference(times_s, weights, tau, num_basis_zero_start, bandwidth_factor, weights_scale):
    """pos = sum_i b_i(t / tau) w_i from the formula: normalized exp(-h/2 (z - c)^2), centres
    equally spaced over [0, 1] (zero-start ones first), h = factor / spacing^2 (docs/mp.md).
    weights: [D, N]; returns [T, D]."""
    total = num_basis_zero_start + weights.shape[1]
    centres = np.linspace(0.0, 1.0, total)
    h = bandwidth_factor / (centres[1] - centres[0]) ** 2 if total > 1 else 1.0
    z = np.asarray(times_s)[:, None] / tau
    phi = np.exp(-0.5 * h * (z - centres) ** 2)
    phi /= phi.sum(axis=1, keepdims=True)
    return phi[:, num_basis_zero_start:] @ (weights_scale * weights).T


def test_positions_match_the_formula_and_velocity_is_its_exact_derivative():
    tau, zero_start, factor, scale = 2.0, 1, 3.0, 0.7
    mp = ProMP(3, 5, tau, basis_bandwidth_factor=factor, num_basis_zero_start=zero_start,
               weights_scale=scale)
    rng = np.random.default_rng(0)
    weights = rng.normal(size=(3, 5))
    times = np.linspace(0.0, tau, 57)
    pos, vel = mp.trajectory(torch.tensor(weights.reshape(-1)), torch.tensor(times))
    expected = promp_reference(times, weights, tau, zero_start, factor, scale)
    assert np.abs(pos.numpy() - expected).max() <= 1e-13
    h = 1e-6
    central = (promp_reference(times + h, weights, tau, zero_start, factor, scale)
               - promp_reference(times - h, weights, tau, zero_start, factor, scale)) / (2 * h)
    # Central-difference error h^2/6 |y'''| (|y'''| < 1e4 here) plus round-off ~1e-16/h.
    assert np.abs(vel.numpy() - central).max() <= 1e-8


def test_fit_recovers_known_weights():
    mp = ProMP(7, 5, 2.0, num_basis_zero_start=1, weights_scale=2.0)
    gen = torch.Generator().manual_seed(1)
    params = torch.randn(4, mp.num_params, dtype=F64, generator=gen)
    times = torch.linspace(0.0, 2.0, 101, dtype=F64)
    pos, _ = mp.trajectory(params, times)
    fitted = mp.fit(times, pos, ridge=0.0)
    assert fitted.shape == (4, 35)
    assert torch.allclose(fitted, params, rtol=0.0, atol=1e-9)
    # A ridge term biases the solution by at most ridge / lambda_min(Phi^T Phi) relative.
    design, _ = mp.basis(times)
    lambda_min = float(torch.linalg.eigvalsh(design.T @ design).min())
    ridge = 1e-6
    bias = (mp.fit(times, pos, ridge=ridge) - params).abs().max()
    assert float(bias) <= ridge / lambda_min * float(params.abs().max()) * 5.0 + 1e-12


def test_init_state_is_accepted_and_ignored_and_batches_broadcast():
    mp = ProMP(2, 4, 1.0)
    gen = torch.Generator().manual_seed(2)
    params = torch.randn(3, 1, mp.num_params, dtype=F64, generator=gen)
    times = torch.linspace(0.0, 1.0, 9, dtype=F64).expand(5, 9)
    pos, vel = mp.trajectory(params, times)
    pos2, vel2 = mp.trajectory(params, times, torch.zeros(5, dtype=F64),
                               torch.ones(5, 2, dtype=F64), torch.ones(2, dtype=F64))
    assert pos.shape == vel.shape == (3, 5, 9, 2)
    assert torch.equal(pos, pos2) and torch.equal(vel, vel2)
    single, _ = mp.trajectory(params[1, 0], times[0])
    assert torch.allclose(pos[1, 3], single, rtol=0.0, atol=1e-15)


def test_gradcheck_through_trajectory():
    mp = ProMP(2, 3, 1.0, num_basis_zero_start=1)
    params = torch.randn(2, mp.num_params, dtype=F64, requires_grad=True,
                         generator=torch.Generator().manual_seed(3))
    times = torch.linspace(0.0, 1.0, 5, dtype=F64)
    assert torch.autograd.gradcheck(lambda p: mp.trajectory(p, times), (params,))


@pytest.mark.parametrize("call, message", [
    (lambda mp: mp.trajectory(torch.zeros(7, dtype=F64), torch.linspace(0, 1, 4)),
     r"params: expected shape \[\*batch, 8\]"),
    (lambda mp: mp.trajectory(torch.full((8,), float("nan")), torch.linspace(0, 1, 4)),
     "params: expected finite"),
    (lambda mp: mp.trajectory(torch.zeros(8), torch.tensor([0.0, 0.5, 0.4])),
     "times: expected strictly increasing"),
    (lambda mp: mp.trajectory(torch.zeros(8), torch.linspace(0, 1, 4), init_pos=torch.zeros(3)),
     r"init_pos: expected shape \[\*batch, 2\]"),
    (lambda mp: mp.fit(torch.linspace(0, 1, 4), torch.zeros(5, 2)),
     r"pos: expected shape \[\*batch, T=4, num_dof=2\]"),
])
def test_bad_input_raises_value_error_naming_the_argument(call, message):
    mp = ProMP(2, 4, 1.0)
    with pytest.raises(ValueError, match=message):
        call(mp)


def test_huge_finite_params_are_not_mistaken_for_nan():
    # The finiteness check sums each input first; 1e308 + 1e308 overflows to inf, which must
    # fall back to an element-wise check instead of raising.
    mp = ProMP(1, 2, 1.0)
    pos, _ = mp.trajectory(torch.tensor([1e308, 1e308], dtype=F64), torch.tensor([0.0], dtype=F64))
    assert pos.shape == (1, 1)


def test_float32_agrees_with_float64():
    kwargs = dict(num_dof=7, num_basis=5, tau=2.0, num_basis_zero_start=1)
    mp64, mp32 = ProMP(**kwargs, dtype=F64), ProMP(**kwargs, dtype=torch.float32)
    params = torch.randn(8, 35, dtype=F64, generator=torch.Generator().manual_seed(4))
    times = torch.linspace(0.0, 2.0, 50, dtype=F64)
    pos64, vel64 = mp64.trajectory(params, times)
    pos32, vel32 = mp32.trajectory(params.float(), times.float())
    assert pos32.dtype == torch.float32
    # Normalized basis sums to 1, so |pos| <= max|w|: float32 round-off is a few 1e-7 of that.
    assert torch.allclose(pos32.double(), pos64, rtol=0.0, atol=1e-5)
    assert torch.allclose(vel32.double(), vel64, rtol=0.0, atol=1e-4)
