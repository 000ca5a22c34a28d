"""ProDMP against the DMP ODE it solves: RK4 integration, closed forms, replanning, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trpl_ros.learning.mp import ProDMP

F64 = torch.float64


def dmp_forcing(times_s, weights, tau, alpha_phase, num_basis, bandwidth_factor):
    """f(x(t)) of (B.1) written straight from the formula: x * sum phi_i w_i / sum phi_i.

    Gaussians exp(-h/2 (x - c)^2), centres equally spaced in time over [0, tau], mapped to phase,
    h_i = factor / (c_{i+1} - c_i)^2 (the last reuses the previous spacing); docs/mp.md.
    weights: [R, N]; returns [len(times), R].
    """
    x = np.exp(-alpha_phase * np.asarray(times_s) / tau)[:, None]
    if num_basis == 0:
        return np.zeros((x.shape[0], weights.shape[0]))
    centres = np.exp(-alpha_phase * np.linspace(0.0, tau, num_basis) / tau)
    if num_basis > 1:
        spacing = np.diff(centres)
        h = bandwidth_factor / np.append(spacing, spacing[-1]) ** 2
    else:
        h = np.ones(1)
    log_phi = -0.5 * h * (x - centres) ** 2
    phi = np.exp(log_phi - log_phi.max(axis=1, keepdims=True))
    phi /= phi.sum(axis=1, keepdims=True)
    return x * (phi @ weights.T)


def rk4_dmp(y0, v0, weights, goal, t0, t1, tau, alpha, alpha_phase, bandwidth_factor, dt=1e-4):
    """RK4 of tau^2 y'' = alpha (alpha/4 (g - y) - tau y') + f(x); returns times, y, y' [S, R]."""
    steps = int(round((t1 - t0) / dt))
    times = t0 + dt * np.arange(steps + 1)
    num_basis = weights.shape[1]
    f_nodes = dmp_forcing(times, weights, tau, alpha_phase, num_basis, bandwidth_factor)
    f_mid = dmp_forcing(times[:-1] + 0.5 * dt, weights, tau, alpha_phase, num_basis, bandwidth_factor)
    beta = alpha / 4.0

    def accel(y, v, f):
        return (alpha * (beta * (goal - y) - tau * v) + f) / tau**2

    ys, vs = [y0.copy()], [v0.copy()]
    y, v = y0.copy(), v0.copy()
    for n in range(steps):
        k1y, k1v = v, accel(y, v, f_nodes[n])
        k2y, k2v = v + 0.5 * dt * k1v, accel(y + 0.5 * dt * k1y, v + 0.5 * dt * k1v, f_mid[n])
        k3y, k3v = v + 0.5 * dt * k2v, accel(y + 0.5 * dt * k2y, v + 0.5 * dt * k2v, f_mid[n])
        k4y, k4v = v + dt * k3v, accel(y + dt * k3y, v + dt * k3v, f_nodes[n + 1])
        y = y + dt / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        v = v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        ys.append(y)
        vs.append(v)
    return times, np.stack(ys), np.stack(vs)


# (tau s, alpha, alpha_phase, bandwidth factor, num_basis, t_b s, t_end s, dt s of the MP grid)
RK4_CASES = [
    (2.0, 25.0, 3.0, 3.0, 4, 0.5, 2.0, 0.01),
    (1.0, 10.0, 2.0, 2.0, 6, 0.0, 1.6, 0.01),
    (3.0, 40.0, 5.0, 3.0, 3, 1.1, 3.0, 0.017),
    (0.7, 15.0, 1.0, 3.0, 1, 0.2, 0.9, 0.005),
]


@pytest.mark.parametrize("tau, alpha, alpha_phase, factor, num_basis, t_b, t_end, dt", RK4_CASES)
def test_matches_rk4_integration_of_the_dmp_ode(tau, alpha, alpha_phase, factor, num_basis, t_b, t_end, dt):
    rng = np.random.default_rng(int(alpha * 10 + num_basis))
    num_dof = 3
    mp = ProDMP(num_dof, num_basis, tau, alpha=alpha, alpha_phase=alpha_phase,
                basis_bandwidth_factor=factor, dt=dt, dtype=F64)
    params = rng.normal(size=(num_dof, num_basis + 1))
    params[:, :num_basis] *= 60.0  # forcing comparable to alpha beta (g - y): O(1) rad motion
    y0, v0 = rng.normal(size=num_dof), 2.0 * rng.normal(size=num_dof)
    times, y_ref, v_ref = rk4_dmp(y0, v0, params[:, :num_basis], params[:, num_basis],
                                  t_b, t_end, tau, alpha, alpha_phase, factor)
    # Every 37th RK4 step: 3.7 ms apart, so most query times fall between grid nodes.
    pick = np.arange(0, len(times), 37)
    # RK4 global error ~ (k dt)^4 ~ 1e-11 and Hermite error ~ (dt/16)^4 |Phi''''| / 384 ~ 1e-12 here;
    # 1e-8 of the motion's size leaves margin and is far inside the 1e-6 the issue asks for.
    scale_pos = 1.0 + np.abs(y_ref).max()
    scale_vel = 1.0 + np.abs(v_ref).max()
    query = torch.tensor(times[pick])
    # times [T] with one t_b takes the folded-basis path, times [1, T] the per-element c1, c2 path.
    for times_arg in (query, query.unsqueeze(0)):
        pos, vel = mp.trajectory(torch.tensor(params.reshape(-1)), times_arg,
                                 t_b, torch.tensor(y0), torch.tensor(v0))
        assert np.abs(pos.reshape(-1, num_dof).numpy() - y_ref[pick]).max() <= 1e-8 * scale_pos
        assert np.abs(vel.reshape(-1, num_dof).numpy() - v_ref[pick]).max() <= 1e-8 * scale_vel


def test_zero_weights_follow_the_critically_damped_closed_form_to_the_goal():
    tau, alpha = 2.0, 25.0
    mp = ProDMP(2, 4, tau, alpha=alpha, alpha_phase=3.0)
    goal = torch.tensor([0.7, -1.2], dtype=F64)
    params = torch.zeros(2, 5, dtype=F64)
    params[:, 4] = goal
    y0 = torch.tensor([0.1, 0.4], dtype=F64)
    v0 = torch.tensor([1.5, -0.5], dtype=F64)
    times = torch.linspace(0.0, 2.0 * tau, 401, dtype=F64)
    pos, vel = mp.trajectory(params.reshape(-1), times, 0.0, y0, v0)
    k = alpha / (2.0 * tau)
    t = times.unsqueeze(-1)
    slope = v0 + k * (y0 - goal)
    expected_pos = goal + torch.exp(-k * t) * ((y0 - goal) + slope * t)
    expected_vel = torch.exp(-k * t) * (slope - k * ((y0 - goal) + slope * t))
    assert torch.allclose(pos, expected_pos, rtol=0.0, atol=1e-12)
    assert torch.allclose(vel, expected_vel, rtol=0.0, atol=1e-11)
    # Converged: |y - g| <= (|y0 - g| + |slope| t) e^{-kt} at t = 2 tau, about 7e-10 here.
    bound = ((y0 - goal).abs() + slope.abs() * 2 * tau) * math.exp(-k * 2 * tau)
    assert bool(((pos[-1] - goal).abs() <= bound + 1e-15).all())
    assert float(bound.max()) < 1e-8


def _random_params(mp, batch, seed):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(*batch, mp.num_params, generator=gen, dtype=F64)


def box_pushing_mp():
    return ProDMP(num_dof=7, num_basis=4, tau=2.0, alpha=10.0, alpha_phase=3.0,
                  basis_bandwidth_factor=3.0, weights_scale=0.3, goal_scale=0.3,
                  auto_scale_basis=True, dt=0.01, dtype=F64)


def test_replanned_segment_starts_exactly_at_the_given_state():
    mp = box_pushing_mp()
    y0 = torch.linspace(-1.0, 1.0, 7, dtype=F64)
    first = _random_params(mp, (5,), 1) * 3.0
    t_b = torch.tensor([0.0, 0.31, 0.73, 1.5, 1.999], dtype=F64)  # mostly off-grid
    pos_b, vel_b = mp.trajectory(first, t_b, 0.0, y0, torch.zeros(7, dtype=F64))
    yb, vb = pos_b[torch.arange(5), torch.arange(5)], vel_b[torch.arange(5), torch.arange(5)]
    second = _random_params(mp, (5,), 2) * 3.0
    steps = torch.linspace(0.0, 0.5, 26, dtype=F64)
    # Query starting at t_b (t_b is the shifted reference time) ...
    pos, vel = mp.trajectory(second, t_b.unsqueeze(-1) + steps, t_b, yb, vb)
    assert torch.allclose(pos[:, 0], yb, rtol=0.0, atol=1e-10)
    assert torch.allclose(vel[:, 0], vb, rtol=0.0, atol=1e-10)
    # ... and a window that starts 0.2 s earlier and passes through t_b at column 10.
    later = slice(1, None)
    times = t_b[later].unsqueeze(-1) - 0.2 + steps
    times[:, 10] = t_b[later]
    pos, vel = mp.trajectory(second[later], times, t_b[later], yb[later], vb[later])
    assert torch.allclose(pos[:, 10], yb[later], rtol=0.0, atol=1e-10)
    assert torch.allclose(vel[:, 10], vb[later], rtol=0.0, atol=1e-10)


def _chain(mp, params_per_segment, starts, steps, y0, v0):
    """Thesis box-pushing schedule: each segment conditioned on the last desired state."""
    segments = []
    y, v = y0, v0
    for params, start in zip(params_per_segment, starts):
        times = torch.linspace(start, start + 0.5, steps, dtype=F64)
        pos, vel = mp.trajectory(params, times, start, y, v)
        segments.append((times, pos, vel))
        y, v = pos[-1], vel[-1]
    return segments


def test_four_segment_replanning_chain_is_c1_and_self_consistent():
    mp = box_pushing_mp()
    starts = [0.0, 0.5, 1.0, 1.5]
    y0 = torch.linspace(-0.5, 0.5, 7, dtype=F64)
    v0 = torch.zeros(7, dtype=F64)
    new_params = [_random_params(mp, (), 10 + i) * 3.0 for i in range(4)]
    segments = _chain(mp, new_params, starts, 51, y0, v0)
    for (_, pos_a, vel_a), (_, pos_b, vel_b) in zip(segments[:-1], segments[1:]):
        assert torch.allclose(pos_b[0], pos_a[-1], rtol=0.0, atol=1e-10)
        assert torch.allclose(vel_b[0], vel_a[-1], rtol=0.0, atol=1e-10)
        # The segments really differ (otherwise C1 would be trivial): the acceleration jumps.
        assert float((vel_b[1] - vel_b[0] - (vel_a[-1] - vel_a[-2])).abs().max()) > 1e-3
    # Replanning with unchanged weights from the plan's own state must reproduce the plan.
    same = [new_params[0]] * 4
    for times, pos, vel in _chain(mp, same, starts, 51, y0, v0):
        single_pos, single_vel = mp.trajectory(new_params[0], times, 0.0, y0, v0)
        assert torch.allclose(pos, single_pos, rtol=0.0, atol=1e-10)
        assert torch.allclose(vel, single_vel, rtol=0.0, atol=1e-10)


def test_velocity_is_the_time_derivative_of_position():
    mp = box_pushing_mp()
    params = _random_params(mp, (3,), 3) * 3.0
    y0 = torch.randn(3, 7, dtype=F64, generator=torch.Generator().manual_seed(4))
    t = torch.linspace(0.55, 1.9, 40, dtype=F64)
    h = 1e-5
    times = torch.stack([t - h, t, t + h], -1).reshape(-1)
    pos, vel = mp.trajectory(params, times, 0.5, y0, torch.zeros(3, 7, dtype=F64))
    pos = pos.unflatten(-2, (40, 3))
    central = (pos[..., 2, :] - pos[..., 0, :]) / (2 * h)
    # Central-difference error h^2/6 |y'''| (|y'''| < 1e3 rad/s^3 here) plus round-off 1e-16/h.
    assert torch.allclose(central, vel.unflatten(-2, (40, 3))[..., 1, :], rtol=0.0, atol=1e-6)


def test_auto_scale_makes_every_position_column_peak_at_its_scale():
    mp = box_pushing_mp()
    dense = torch.linspace(0.0, mp.tau, 200_001, dtype=F64)
    pos_basis, _ = mp.basis(dense)
    peaks = pos_basis.abs().max(dim=0).values
    # Dense sampling misses a peak by at most (5e-6 s)^2 |Phi''| / 2 relative to ~1: < 1e-9.
    expected = torch.tensor([0.3] * 4 + [0.3], dtype=F64)
    assert torch.allclose(peaks, expected, rtol=1e-8, atol=0.0)


def test_goal_only_primitive_with_zero_basis_functions():
    mp = ProDMP(2, 0, 1.0, alpha=20.0)
    assert mp.num_params == 2
    pos, _ = mp.trajectory(torch.tensor([0.5, -0.5], dtype=F64), torch.linspace(0, 2, 5, dtype=F64),
                           0.0, torch.zeros(2, dtype=F64), torch.zeros(2, dtype=F64))
    k = 10.0
    expected = torch.tensor([0.5, -0.5], dtype=F64) * (1 - (1 + k * 2.0) * math.exp(-k * 2.0))
    assert torch.allclose(pos[-1], expected, rtol=0.0, atol=1e-14)


def test_gradcheck_through_trajectory():
    mp = ProDMP(2, 3, 1.0, alpha=12.0, alpha_phase=2.0, auto_scale_basis=True, weights_scale=0.5)
    gen = torch.Generator().manual_seed(5)
    params = torch.randn(2, mp.num_params, dtype=F64, generator=gen, requires_grad=True)
    init_pos = torch.randn(2, 2, dtype=F64, generator=gen, requires_grad=True)
    init_vel = torch.randn(2, 2, dtype=F64, generator=gen, requires_grad=True)
    times = torch.linspace(0.3, 1.4, 6, dtype=F64)
    init_time = torch.tensor([0.3, 0.55], dtype=F64)

    def per_batch(p, y, v):
        return mp.trajectory(p, times, init_time, y, v)

    def shared(p, y, v):  # one t_b: the folded-basis path
        return mp.trajectory(p, times, 0.55, y, v)

    assert torch.autograd.gradcheck(per_batch, (params, init_pos, init_vel))
    assert torch.autograd.gradcheck(shared, (params, init_pos, init_vel))


def test_leading_batch_dims_broadcast_like_separate_calls():
    mp = ProDMP(3, 2, 1.5, alpha=15.0)
    gen = torch.Generator().manual_seed(6)
    params = torch.randn(2, 1, mp.num_params, dtype=F64, generator=gen)
    init_time = torch.tensor([0.0, 0.2, 0.4, 0.6], dtype=F64)
    init_pos = torch.randn(2, 4, 3, dtype=F64, generator=gen)
    init_vel = torch.randn(3, dtype=F64, generator=gen)
    times = torch.linspace(0.6, 1.5, 10, dtype=F64)
    pos, vel = mp.trajectory(params, times, init_time, init_pos, init_vel)
    assert pos.shape == vel.shape == (2, 4, 10, 3)
    # Equal condition times take the shared path; their batch shape still counts.
    pos_eq, _ = mp.trajectory(params[0, 0], times, torch.full((4,), 0.2, dtype=F64), init_pos[0, 1], init_vel)
    assert pos_eq.shape == (4, 10, 3)
    assert torch.allclose(pos_eq[2], pos[0, 1], rtol=0.0, atol=1e-13)
    per_batch_times = times + 0.01 * torch.arange(4, dtype=F64).unsqueeze(-1)  # [4, T]
    pos_bt, vel_bt = mp.trajectory(params, per_batch_times, init_time, init_pos, init_vel)
    assert pos_bt.shape == (2, 4, 10, 3)
    for i in range(2):
        for j in range(4):
            p1, v1 = mp.trajectory(params[i, 0], times, float(init_time[j]), init_pos[i, j], init_vel)
            p2, v2 = mp.trajectory(params[i, 0], per_batch_times[j], float(init_time[j]),
                                   init_pos[i, j], init_vel)
            assert p1.shape == (10, 3)
            assert torch.allclose(pos[i, j], p1, rtol=0.0, atol=1e-13)
            assert torch.allclose(vel[i, j], v1, rtol=0.0, atol=1e-12)
            assert torch.allclose(pos_bt[i, j], p2, rtol=0.0, atol=1e-13)
            assert torch.allclose(vel_bt[i, j], v2, rtol=0.0, atol=1e-12)


def test_float32_agrees_with_float64_to_single_precision():
    kwargs = dict(num_dof=7, num_basis=4, tau=2.0, alpha=10.0, auto_scale_basis=True,
                  weights_scale=0.3, goal_scale=0.3)
    mp64, mp32 = ProDMP(**kwargs, dtype=F64), ProDMP(**kwargs, dtype=torch.float32)
    params = _random_params(mp64, (16,), 7) * 3.0
    times = torch.linspace(1.5, 2.0, 26, dtype=F64)
    y0 = torch.full((16, 7), 0.3, dtype=F64)
    pos64, vel64 = mp64.trajectory(params, times, 1.5, y0, y0)
    pos32, vel32 = mp32.trajectory(params.float(), times.float(), 1.5, y0.float(), y0.float())
    assert pos32.dtype == torch.float32
    # float32 round-off (6e-8) amplified by the homogeneous terms' cancellation (~k t_b, ~10 here).
    assert torch.allclose(pos32.double(), pos64, rtol=0.0, atol=2e-5 * (1 + float(pos64.abs().max())))
    assert torch.allclose(vel32.double(), vel64, rtol=0.0, atol=2e-5 * (1 + float(vel64.abs().max())))


def _call(mp, **override):
    args = dict(params=torch.zeros(mp.num_params, dtype=F64), times=torch.linspace(0, 1, 5, dtype=F64),
                init_time=0.0, init_pos=torch.zeros(mp.num_dof, dtype=F64),
                init_vel=torch.zeros(mp.num_dof, dtype=F64))
    args.update(override)
    return mp.trajectory(**args)


@pytest.mark.parametrize("override, message", [
    (dict(params=torch.zeros(3, 14, dtype=F64)), r"params: expected shape \[\*batch, 15\]"),
    (dict(params=torch.full((15,), float("nan"), dtype=F64)), "params: expected finite"),
    (dict(times=torch.tensor([0.0, 0.2, 0.2, 0.5], dtype=F64)), "times: expected strictly increasing"),
    (dict(times=torch.tensor([0.0, 4.5], dtype=F64)), "times: expected times <= max_time = 4"),
    (dict(times=torch.tensor([-0.1, 0.5], dtype=F64)), "times: expected times >= 0"),
    (dict(init_time=float("nan")), "init_time: expected finite"),
    (dict(init_time=torch.tensor([0.5, 4.2], dtype=F64)), "init_time: expected times <= max_time"),
    (dict(init_pos=torch.zeros(2, dtype=F64)), r"init_pos: expected shape \[\*batch, 3\]"),
    (dict(init_vel=torch.tensor([0.0, float("inf"), 0.0], dtype=F64)), "init_vel: expected finite"),
    (dict(params=torch.zeros(2, 15, dtype=F64), init_pos=torch.zeros(3, 3, dtype=F64)),
     r"batch shapes do not broadcast: params batch \[2\]"),
])
def test_bad_input_raises_value_error_naming_the_argument(override, message):
    mp = ProDMP(3, 4, 2.0)
    with pytest.raises(ValueError, match=message):
        _call(mp, **override)


@pytest.mark.parametrize("kwargs, message", [
    (dict(num_basis=-1), "num_basis: expected an integer >= 0"),
    (dict(tau=0.0), "tau: expected a finite value > 0"),
    (dict(max_time=1.0), "max_time: expected a finite time >= tau"),
    (dict(alpha=100.0, dtype=torch.float32), "overflows torch.float32"),
    (dict(scale_horizon=0.0), "scale_horizon: expected a finite value > 0"),
    (dict(alpha=300.0, auto_scale_basis=True, scale_horizon=6.0), "scale_horizon: alpha \\* scale_horizon / 2"),
])
def test_bad_construction_raises_value_error(kwargs, message):
    args = dict(num_dof=2, num_basis=3, tau=2.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        ProDMP(**args)


# --- scale_horizon: the auto-scale window [0, L tau] (L = 1 default, 5 = MP_PyTorch 0.1.3) ---

BOX = dict(tau=2.0, alpha=10.0, alpha_phase=3.0, basis_bandwidth_factor=3.0, num_basis=4, dt=0.02)


def ode_column_maxima(tau, alpha, alpha_phase, basis_bandwidth_factor, num_basis, horizon, dt=5e-4):
    """max over [0, horizon * tau] of each weight column, from RK4 of the DMP ODE (B.1).

    Column i is the zero-state response to w = e_i, g = 0 (B.6). The grid maximum is refined by
    the parabola through it and its neighbours (error O(dt^3), far below the tolerances)."""
    zeros = np.zeros(num_basis)
    _, ys, _ = rk4_dmp(zeros, zeros, np.eye(num_basis), zeros, 0.0, horizon * tau, tau, alpha,
                       alpha_phase, basis_bandwidth_factor, dt=dt)
    peaks = []
    for column in ys.T:
        j = int(np.argmax(column))
        if 0 < j < len(column) - 1:
            left, mid, right = column[j - 1], column[j], column[j + 1]
            peaks.append(mid + (right - left) ** 2 / (8.0 * (2.0 * mid - left - right)))
        else:
            peaks.append(column[j])
    return np.array(peaks)


def goal_column_maximum(alpha, horizon):
    # Goal column 1 - (1 + k t) e^{-k t} (B.9), increasing: its maximum is at t = L tau, k t = alpha L / 2.
    return 1.0 - (1.0 + 0.5 * alpha * horizon) * math.exp(-0.5 * alpha * horizon)


@pytest.mark.parametrize("case, horizon", [
    (BOX, 1.0), (BOX, 5.0), (BOX, 6.0),
    (dict(tau=1.0, alpha=25.0, alpha_phase=2.0, basis_bandwidth_factor=2.0, num_basis=5, dt=0.01), 2.5),
])
def test_scale_horizon_normalizes_to_the_maxima_of_the_ode_response(case, horizon):
    case = dict(case)
    dt = case.pop("dt")
    mp = ProDMP(2, weights_scale=0.3, goal_scale=0.7, auto_scale_basis=True, dt=dt,
                scale_horizon=horizon, **case)
    expected = ode_column_maxima(horizon=horizon, **case)
    # RK4 (k dt)^4 <= 4e-8 relative and the parabola error are far below 1e-6.
    np.testing.assert_allclose(0.3 / mp.weight_column_scale.numpy(), expected, rtol=1e-6, atol=0.0)
    assert mp.goal_column_scale == pytest.approx(0.7 / goal_column_maximum(case["alpha"], horizon), rel=1e-12)


def test_scaled_basis_peaks_at_its_scale_over_the_whole_window():
    mp = ProDMP(7, weights_scale=0.3, goal_scale=0.3, auto_scale_basis=True, scale_horizon=5.0,
                max_time=10.0, **BOX)
    pos_basis, _ = mp.basis(torch.linspace(0.0, 10.0, 200_001, dtype=F64))
    peaks = pos_basis.abs().max(dim=0).values
    torch.testing.assert_close(peaks, torch.full((5,), 0.3, dtype=F64), rtol=1e-8, atol=0.0)


@pytest.mark.parametrize("kwargs", [
    dict(num_dof=7, num_basis=4, tau=2.0, alpha=10.0, alpha_phase=3.0, basis_bandwidth_factor=3.0,
         weights_scale=0.3, goal_scale=0.3, auto_scale_basis=True, dt=0.01),
    dict(num_dof=2, num_basis=3, tau=1.0, alpha=12.0, alpha_phase=2.0, auto_scale_basis=True,
         weights_scale=0.5, dt=0.017, max_time=3.0),
    dict(num_dof=3, num_basis=4, tau=2.0),
])
def test_scale_horizon_one_is_the_default_bit_for_bit(kwargs):
    default, explicit = ProDMP(**kwargs), ProDMP(**kwargs, scale_horizon=1.0)
    assert torch.equal(default._coefficients, explicit._coefficients)
    assert torch.equal(default.weight_column_scale, explicit.weight_column_scale)
    assert default.goal_column_scale == explicit.goal_column_scale


def test_scale_horizon_one_keeps_the_numbers_from_before_the_option():
    # Column scales of the box-pushing primitive printed by the code before scale_horizon existed.
    mp = box_pushing_mp()
    before = torch.tensor([28.300534329086204, 47.21640721262255, 164.91537859526053, 361.07060353635137],
                          dtype=F64)
    torch.testing.assert_close(mp.weight_column_scale, before, rtol=1e-14, atol=0.0)
    assert mp.goal_column_scale == pytest.approx(0.3126392814494306, rel=1e-14)


def test_mp_pytorch_horizon_changes_only_the_last_weight_column_and_the_goal_on_box_pushing():
    short, long = (ProDMP(7, auto_scale_basis=True, scale_horizon=h, **BOX) for h in (1.0, 5.0))
    ratio = (short.weight_column_scale / long.weight_column_scale).numpy()
    # Columns 1-3 peak before tau and decay after it: same maxima. Column 4 (centre at tau) keeps
    # rising to its peak at ~1.25 tau, 1.380 times its value at tau; the goal column rises from
    # 1 - 6 e^{-5} = 0.9596 at tau to ~1 at 5 tau (factor 1.0421).
    np.testing.assert_allclose(ratio[:3], 1.0, rtol=1e-12, atol=0.0)
    assert ratio[3] == pytest.approx(1.37998, abs=1e-5)
    goal_ratio = short.goal_column_scale / long.goal_column_scale
    assert goal_ratio == pytest.approx(1.0 / 0.9595723, rel=1e-7)
    # On trajectories: parameters on columns 1-3 only give the same motion; the last weight and
    # the goal are rescaled by exactly those factors.
    times = torch.linspace(0.0, 2.0, 101, dtype=F64)
    zero = torch.zeros(7, dtype=F64)
    gen = torch.Generator().manual_seed(3)
    params = torch.randn(7, 5, dtype=F64, generator=gen)
    for keep, factor in (([0, 1, 2], 1.0), ([3], ratio[3]), ([4], goal_ratio)):
        masked = torch.zeros_like(params)
        masked[:, keep] = params[:, keep]
        pos_short = short.trajectory(masked.flatten(), times, 0.0, zero, zero)[0]
        pos_long = long.trajectory(masked.flatten(), times, 0.0, zero, zero)[0]
        torch.testing.assert_close(pos_short, factor * pos_long, rtol=1e-10, atol=1e-13)


def mp_pytorch_013_column_maxima(tau, alpha, alpha_phase, basis_bandwidth_factor, num_basis, dt, horizon=5):
    """The scale MP_PyTorch 0.1.3 divides by, re-derived from its documented procedure: basis in
    scaled time s = t / tau on a grid of step dt / tau over its pre-compute range [0, 5], the
    integrals (B.8) by cumulative trapezoid, each column's (signed) maximum on that grid."""
    steps = horizon * round(tau / dt)
    s = np.linspace(0.0, horizon, steps + 1)
    x = np.exp(-alpha_phase * s)
    centres = np.exp(-alpha_phase * np.linspace(0.0, 1.0, num_basis))
    spacing = np.diff(centres)
    h = basis_bandwidth_factor / np.append(spacing, spacing[-1]) ** 2
    phi = np.exp(-0.5 * h * (x[:, None] - centres) ** 2)
    forcing = x[:, None] * phi / phi.sum(axis=1, keepdims=True)
    growth = np.exp(0.5 * alpha * s)[:, None]

    def cumulative_trapezoid(f):
        return np.concatenate([np.zeros((1, f.shape[1])), np.cumsum(0.5 * (f[1:] + f[:-1]) * (s[1] - s[0]), 0)])

    p1 = cumulative_trapezoid(s[:, None] * growth * forcing)
    p2 = cumulative_trapezoid(growth * forcing)
    y1 = np.exp(-0.5 * alpha * s)[:, None]
    return (p2 * s[:, None] * y1 - p1 * y1).max(axis=0)


def test_horizon_five_reproduces_mp_pytorch_013_up_to_its_trapezoid_error():
    case = dict(BOX)
    ours = {h: ProDMP(7, auto_scale_basis=True, scale_horizon=h, **case).weight_column_scale.numpy()
            for h in (1.0, 5.0)}
    theirs = mp_pytorch_013_column_maxima(**case)
    # Their trapezoid on the 20 ms grid is O(dt^2): measured 0.8e-4 .. 2.8e-4 relative here.
    np.testing.assert_allclose(1.0 / ours[5.0], theirs, rtol=5e-4, atol=0.0)
    # The [0, tau] window misses their last column by 38 %.
    assert theirs[3] * ours[1.0][3] == pytest.approx(1.38, abs=0.01)


def test_reused_time_grid_gives_the_floats_of_a_fresh_primitive_and_keeps_gradients():
    """The conditioned basis kept per (t_b, times) changes nothing: the same floats as a
    primitive that never saw the grid, gradients through params and state as before, and times
    that need a gradient are not served from the cache."""
    kwargs = dict(num_dof=7, num_basis=4, tau=1.5, alpha=25.0, weights_scale=0.3, goal_scale=0.3,
                  auto_scale_basis=True, dt=0.02)
    gen = torch.Generator().manual_seed(3)
    times = torch.arange(26, dtype=torch.float64) * 0.02 + 0.5
    args = [torch.randn(3, 35, generator=gen, dtype=torch.float64), times, 0.5,
            torch.randn(3, 7, generator=gen, dtype=torch.float64), torch.randn(3, 7, generator=gen, dtype=torch.float64)]
    warm = ProDMP(**kwargs)
    warm.trajectory(torch.zeros(1, 35, dtype=torch.float64), *args[1:3], torch.zeros(1, 7, dtype=torch.float64),
                    torch.zeros(1, 7, dtype=torch.float64))  # fills the cache for this grid
    assert len(warm._basis_cache) == 1
    for out_cached, out_fresh in zip(warm.trajectory(*args), ProDMP(**kwargs).trajectory(*args)):
        assert torch.equal(out_cached, out_fresh)
    params, q_b, qd_b = (a.clone().requires_grad_(True) for a in (args[0], args[3], args[4]))
    grads = []
    for mp in (warm, ProDMP(**kwargs)):
        pos, vel = mp.trajectory(params, times, 0.5, q_b, qd_b)
        grads.append(torch.autograd.grad((pos.square().sum() + vel.sum()), (params, q_b, qd_b)))
    for cached, fresh in zip(*grads):
        assert torch.equal(cached, fresh)
    t = times.clone().requires_grad_(True)
    pos, _ = warm.trajectory(args[0], t, 0.5, args[3], args[4])
    (dt,) = torch.autograd.grad(pos.sum(), t)
    assert torch.isfinite(dt).all() and dt.abs().sum() > 0
    assert len(warm._basis_cache) == 1


def test_basis_cache_keeps_the_recent_grids_and_is_not_pickled():
    import copy
    import pickle

    from trpl_ros.learning.mp import prodmp

    mp = ProDMP(num_dof=2, num_basis=3, tau=1.0, dt=0.02)
    zeros = torch.zeros(1, mp.num_params, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64)
    grids = [torch.arange(5, dtype=torch.float64) * 0.02 + 0.01 * i for i in range(prodmp.BASIS_CACHE_SIZE + 6)]
    for t in grids:
        mp.trajectory(zeros[0], t, float(t[0]), zeros[1], zeros[1])
    assert len(mp._basis_cache) == prodmp.BASIS_CACHE_SIZE  # the oldest six went out, one at a time
    assert [k[0] for k in mp._basis_cache][0] == float(grids[6][0])
    for clone in (copy.deepcopy(mp), pickle.loads(pickle.dumps(mp))):
        assert len(clone._basis_cache) == 0
        for a, b in zip(clone.trajectory(zeros[0] + 0.3, grids[-1], float(grids[-1][0]), zeros[1], zeros[1]),
                        mp.trajectory(zeros[0] + 0.3, grids[-1], float(grids[-1][0]), zeros[1], zeros[1])):
            assert torch.equal(a, b)
