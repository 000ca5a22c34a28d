"""Probabilistic Dynamic Movement Primitives (Li et al. 2022; thesis appendix B.1), batched torch.

The DMP (B.1), per joint, in real time t (s):

    tau^2 y'' = alpha (beta (g - y) - tau y') + f(x),   beta = alpha / 4,
    f(x) = x sum_i phi_i(x) w_i / sum_i phi_i(x),       x(t) = exp(-alpha_phase t / tau).

With k = alpha / (2 tau) the homogeneous solutions are y1 = exp(-k t), y2 = t exp(-k t) (B.5) and

    y(t)  = c1 y1(t)  + c2 y2(t)  + Phi(t)^T  [w; g]        (B.6, B.10)
    y'(t) = c1 y1'(t) + c2 y2'(t) + Phi'(t)^T [w; g]        (B.7, B.10)

Conventions chosen here (docs/mp.md has the full list):
- Every derivative is d/dt in s: velocities are rad/s and no extra division by tau is needed; tau
  only enters through the ODE coefficients and the phase.
- Phi's weight columns, y2 p2 - y1 p1 with p1, p2 of (B.8), are tabulated once in float64 on a
  uniform grid over [0, max_time], together with their first and second time derivatives, and
  cubic-Hermite interpolated. The goal column, y2 q2 - y1 q1 = 1 - (1 + k t) exp(-k t) (B.9), is
  tabulated from its closed form the same way; y1, y2 are evaluated in closed form.
- Two exact forms of the initial condition (B.11): one t_b for the whole batch folds it into the
  basis (``state_response``, one GEMM); per-element t_b solves c1, c2 per element
  (``initial_condition_coefficients``).
- auto_scale_basis divides each position-basis column by its maximum |value| over
  [0, scale_horizon * tau] (default scale_horizon = 1: [0, tau]; 5 is MP_PyTorch 0.1.3's
  pre-compute range, 6 that of 0.1.4); then weights_scale / goal_scale multiply them. Both are
  folded into the tabulated basis, so params are the policy's raw outputs and the attractor is
  g_attr = goal_scale * g / max(goal column).
"""

from __future__ import annotations

import math
from collections import OrderedDict

import torch

from trpl_ros.learning.mp.apply_basis import apply_basis, apply_stacked_basis
from trpl_ros.learning.mp.basis import dmp_centres_and_bandwidths, exponential_phase, normalized_rbf
from trpl_ros.learning.mp.checks import (
    as_tensor,
    broadcast_batch,
    check_last_dim,
    check_values,
)
from trpl_ros.learning.mp.hermite import evaluate_hermite, hermite_coefficients

# Grid points per control period dt; with cubic Hermite interpolation the basis error is
# ~ (dt / 16)^4 / 384 * max|Phi''''|, far below the 1e-6 the tests ask of float64.
GRID_POINTS_PER_DT = 16
BASIS_CACHE_SIZE = 64
"""Conditioned bases a ProDMP keeps (one per replanning grid in use; the least recently used goes first)."""

# 4-point Gauss-Legendre rule on [-1, 1]: exact for polynomials of degree 7, so each grid
# interval of the cumulative integrals (B.8) is integrated to round-off.
_GAUSS_NODES = (-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526)
_GAUSS_WEIGHTS = (0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538)


def tabulate_weight_basis(
    num_basis: int,
    tau_s: float,
    alpha: float,
    alpha_phase: float,
    basis_bandwidth_factor: float,
    spacing_s: float,
    num_nodes: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Position basis y2 p2 - y1 p1 of the weights (B.6, B.8) and its 1st/2nd time derivatives.

    p1, p2 are cumulative integrals: each grid interval is integrated with Gauss-Legendre and
    the intervals are summed with one cumsum (O(G)). The velocity column is y2' p2 - y1' p1
    (the terms y2 p2' - y1 p1' cancel exactly), and the acceleration follows from the ODE the
    column solves with zero initial state: Phi'' = u - 2 k Phi' - k^2 Phi, u = x phi~ / tau^2.

    Returns
    -------
    position, velocity, acceleration : Tensor, shape [G, num_basis], float64
        At node times j * spacing_s, j = 0 .. G-1; units 1, 1/s, 1/s^2 per unit weight.
    """
    k = alpha / (2.0 * tau_s)
    centres, bandwidths = dmp_centres_and_bandwidths(num_basis, tau_s, alpha_phase)
    node_times = torch.arange(num_nodes, dtype=torch.float64) * spacing_s

    def forcing(times_s: torch.Tensor) -> torch.Tensor:
        phase = exponential_phase(times_s, tau_s, alpha_phase)
        basis = normalized_rbf(phase, centres, bandwidths, basis_bandwidth_factor)
        return phase.unsqueeze(-1) * basis / tau_s**2

    nodes = torch.tensor(_GAUSS_NODES, dtype=torch.float64)
    weights = torch.tensor(_GAUSS_WEIGHTS, dtype=torch.float64)
    midpoints = node_times[:-1] + 0.5 * spacing_s
    quad_times = midpoints.unsqueeze(-1) + 0.5 * spacing_s * nodes  # [G-1, 4]
    growth = torch.exp(k * quad_times).unsqueeze(-1)  # exp(+k t') of (B.8)
    u = forcing(quad_times)  # [G-1, 4, N]
    quad_weights = (0.5 * spacing_s * weights).unsqueeze(-1)
    step_p2 = (quad_weights * growth * u).sum(dim=1)
    step_p1 = (quad_weights * quad_times.unsqueeze(-1) * growth * u).sum(dim=1)
    zero = torch.zeros(1, num_basis, dtype=torch.float64)
    p2 = torch.cat([zero, step_p2.cumsum(dim=0)])  # tau^2 factor is inside u
    p1 = torch.cat([zero, step_p1.cumsum(dim=0)])

    decay = torch.exp(-k * node_times).unsqueeze(-1)
    t = node_times.unsqueeze(-1)
    position = decay * (t * p2 - p1)
    velocity = decay * ((1.0 - k * t) * p2 + k * p1)
    acceleration = forcing(node_times) - 2.0 * k * velocity - k * k * position
    return position, velocity, acceleration


def goal_basis(times_s: torch.Tensor, k: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Goal column y2 q2 - y1 q1 of (B.6, B.9) and its 1st/2nd time derivatives, closed form.

    Returns
    -------
    position, velocity, acceleration : Tensor, shape like ``times_s``
        1 - (1 + k t) exp(-k t), k^2 t exp(-k t) and k^2 (1 - k t) exp(-k t).
    """
    decay = torch.exp(-k * times_s)
    return 1.0 - (1.0 + k * times_s) * decay, k * k * times_s * decay, k * k * (1.0 - k * times_s) * decay


def initial_condition_coefficients(
    k: float,
    init_time_s: torch.Tensor,
    reference_time_s: torch.Tensor,
    init_pos: torch.Tensor,
    init_vel: torch.Tensor,
    basis_at_init: torch.Tensor,
    weights_goal: torch.Tensor,
) -> torch.Tensor:
    """c1, c2 of the initial value problem (B.11) for y(t_b) = y_b, y'(t_b) = y_b'.

    The homogeneous part is written with complementary functions shifted to a reference time
    t0 (the first query time): y1 = exp(-k (t - t0)), y2 = (t - t0) exp(-k (t - t0)). Solving
    (B.11) for these gives, with dy = y_b - Phi_b^T w_g, dv = y_b' - Phi_b'^T w_g, d = t_b - t0,
    s = dv + k dy:

        c1 = exp(k d) (dy - s d),   c2 = exp(k d) s.

    This is (B.11) exactly (the Wronskian is exp(-2 k d) here), but exp(k d) stays O(1) when a
    segment is queried from its own start, where the unshifted form needs exp(k t_b), which
    overflows float32 for large alpha t_b / tau.

    Parameters
    ----------
    init_time_s, reference_time_s : Tensor, shape [*batch]
    init_pos, init_vel : Tensor, shape [*batch, dof]
        y_b in rad and y_b' in rad/s.
    basis_at_init : Tensor, shape [*batch, K, 2]
        Columns Phi(t_b), Phi'(t_b) (K = num_basis + 1).
    weights_goal : Tensor, shape [*batch, dof, K]

    Returns
    -------
    Tensor, shape [*batch, dof, 2]
        (c1, c2) per joint.
    """
    at_init = torch.matmul(weights_goal, basis_at_init)  # [*batch, dof, 2]: Phi_b^T w_g, Phi_b'^T w_g
    dy = init_pos - at_init[..., 0]
    dv = init_vel - at_init[..., 1]
    delay = (init_time_s - reference_time_s).unsqueeze(-1)
    slope = dv + k * dy
    growth = torch.exp(k * delay)
    return torch.stack([growth * (dy - slope * delay), growth * slope], -1)


def state_response(k: float, times_s: torch.Tensor, init_time_s: float) -> tuple[torch.Tensor, ...]:
    """Homogeneous response to a unit position / velocity offset at t_b (B.11 rewritten).

    With tau_b = t - t_b the homogeneous part of (B.10) that meets y(t_b) = y_b, y'(t_b) = y_b' is
    h1(t) dy + h2(t) dv (dy, dv as in ``initial_condition_coefficients``), where

        h1 = (1 + k tau_b) exp(-k tau_b),   h2 = tau_b exp(-k tau_b),
        h1' = -k^2 tau_b exp(-k tau_b),     h2' = (1 - k tau_b) exp(-k tau_b).

    Returns
    -------
    h1, h2, dh1, dh2 : Tensor, shape like ``times_s``
    """
    delay = times_s - init_time_s
    decay = torch.exp(-k * delay)
    h2 = delay * decay
    return decay + k * h2, h2, -k * k * h2, decay - k * h2


class ProDMP:
    """Batched, stateless ProDMP trajectory generator.

    Parameters
    ----------
    num_dof : int
        Number of joints D.
    num_basis : int
        Basis functions N per joint (0 allowed: goal only).
    tau : float
        Duration of the primitive in s: basis centres span [0, tau], the phase decays over it.
        Replanned segments keep this global time base; they are only conditioned at t_b.
    alpha, alpha_phase : float
        Spring constant of the DMP (beta = alpha / 4) and phase decay rate.
    basis_bandwidth_factor : float
        h_i = factor / (c_{i+1} - c_i)^2 with Gaussians exp(-h_i / 2 (x - c_i)^2).
    weights_scale, goal_scale : float
        Multiply the weight / goal columns of the basis (after auto scaling).
    auto_scale_basis : bool
        Divide each position-basis column by its maximum |value| over [0, scale_horizon * tau].
    scale_horizon : float
        End of the auto-scale window in units of tau (default 1: [0, tau]). MP_PyTorch takes the
        maximum over its whole pre-compute range: 5 reproduces its 0.1.3 scaling, 6 that of 0.1.4.
        The end is rounded to the nearest grid node (exact for integers). Ignored without
        auto_scale_basis.
    dt : float
        Control period in s; the basis is tabulated with spacing tau / ceil(16 tau / dt).
    dtype, device
        Of the tabulated basis and of every output; inputs are converted to them.
    max_time : float, optional
        Latest time in s a trajectory may be asked for (default 2 tau).
    """

    def __init__(
        self,
        num_dof: int,
        num_basis: int,
        tau: float,
        alpha: float = 10.0,
        alpha_phase: float = 3.0,
        basis_bandwidth_factor: float = 3.0,
        weights_scale: float = 1.0,
        goal_scale: float = 1.0,
        auto_scale_basis: bool = False,
        dt: float = 0.01,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
        max_time: float | None = None,
        scale_horizon: float = 1.0,
    ) -> None:
        if int(num_dof) != num_dof or num_dof < 1:
            raise ValueError(f"num_dof: expected an integer >= 1, got {num_dof}")
        if int(num_basis) != num_basis or num_basis < 0:
            raise ValueError(f"num_basis: expected an integer >= 0, got {num_basis}")
        for name, value in (("tau", tau), ("alpha", alpha), ("alpha_phase", alpha_phase),
                            ("basis_bandwidth_factor", basis_bandwidth_factor), ("dt", dt),
                            ("scale_horizon", scale_horizon)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a finite value > 0, got {value}")
        max_time = 2.0 * tau if max_time is None else float(max_time)
        if not (math.isfinite(max_time) and max_time >= tau):
            raise ValueError(f"max_time: expected a finite time >= tau = {tau} s, got {max_time}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        # The condition scales the homogeneous part by exp(k |t - t_b|) <= exp(k max_time).
        growth_exponent = alpha * max_time / (2.0 * tau)
        if growth_exponent > 0.9 * math.log(torch.finfo(dtype).max):
            raise ValueError(
                f"alpha * max_time / (2 tau) = {growth_exponent:g}: exp of it overflows {dtype}; "
                f"lower alpha or max_time, or use torch.float64"
            )
        # The basis is tabulated in float64 up to the scale window too: exp(k t) up to k L tau.
        scale_exponent = alpha * scale_horizon / 2.0
        if auto_scale_basis and scale_exponent > 0.9 * math.log(torch.finfo(torch.float64).max):
            raise ValueError(f"scale_horizon: alpha * scale_horizon / 2 = {scale_exponent:g} overflows "
                             f"the float64 tabulation; lower scale_horizon")

        self.num_dof = int(num_dof)
        self.num_basis = int(num_basis)
        self.tau = float(tau)
        self.alpha = float(alpha)
        self.alpha_phase = float(alpha_phase)
        self.max_time = max_time
        self.scale_horizon = float(scale_horizon)
        self.dtype = dtype
        self.device = torch.device(device)
        self._k = self.alpha / (2.0 * self.tau)

        # tau is a node, so the auto-scale maximum over [0, L tau] (L = scale_horizon) uses
        # exactly the nodes up to it when L is an integer; otherwise L tau rounds to a node.
        nodes_per_tau = math.ceil(GRID_POINTS_PER_DT * self.tau / dt)
        self.spacing_s = self.tau / nodes_per_tau
        num_nodes = math.ceil(max_time / self.spacing_s - 1e-9) + 1
        last_scale_node = max(1, round(self.scale_horizon * nodes_per_tau)) if auto_scale_basis else 0
        position, velocity, acceleration = tabulate_weight_basis(
            self.num_basis, self.tau, self.alpha, self.alpha_phase,
            basis_bandwidth_factor, self.spacing_s, max(num_nodes, last_scale_node + 1),
        )
        weight_scale = torch.full((self.num_basis,), float(weights_scale), dtype=torch.float64)
        goal_scale_total = float(goal_scale)
        if auto_scale_basis:
            weight_scale = weight_scale / _column_maxima(position, velocity, acceleration, last_scale_node)
            # The goal column rises monotonically (its derivative k^2 t e^{-kt} > 0): max at L tau.
            window_end = torch.tensor(last_scale_node * self.spacing_s, dtype=torch.float64)
            goal_scale_total /= float(goal_basis(window_end, self._k)[0])
        # Rows past max_time only served the scale window.
        position, velocity, acceleration = position[:num_nodes], velocity[:num_nodes], acceleration[:num_nodes]
        self.weight_column_scale = weight_scale
        self.goal_column_scale = goal_scale_total
        # The goal column is tabulated too (its closed form makes the nodes exact): a query is
        # then one interpolation of all 2 (N + 1) position and velocity columns.
        node_times = torch.arange(num_nodes, dtype=torch.float64) * self.spacing_s
        goal = [goal_scale_total * column.unsqueeze(-1) for column in goal_basis(node_times, self._k)]
        scale = weight_scale.unsqueeze(0)
        values = torch.cat([position * scale, goal[0], velocity * scale, goal[1]], -1)
        derivatives = torch.cat([velocity * scale, goal[1], acceleration * scale, goal[2]], -1)
        self._coefficients = hermite_coefficients(values, derivatives, self.spacing_s).to(
            dtype=dtype, device=self.device
        )
        self._basis_cache: OrderedDict[tuple, torch.Tensor] = OrderedDict()  # see _conditioned_basis

    def __getstate__(self) -> dict:
        """Pickled (deepcopy, multiprocessing) without the conditioned-basis cache."""
        return {**self.__dict__, "_basis_cache": OrderedDict()}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.__dict__.setdefault("_basis_cache", OrderedDict())

    @property
    def num_params(self) -> int:
        """Parameters per trajectory: num_dof * (num_basis + 1), per joint (w_1..w_N, g)."""
        return self.num_dof * (self.num_basis + 1)

    def basis(self, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Scaled position and velocity basis Phi(t), Phi'(t) of (B.10), columns (w_1..w_N, g).

        Parameters
        ----------
        times : Tensor, shape [*any]
            Absolute times in s inside [0, max_time] (not checked here; ``trajectory`` checks).

        Returns
        -------
        pos_basis, vel_basis : Tensor, shape [*any, num_basis + 1]
            Units 1 and 1/s per unit parameter.
        """
        both = evaluate_hermite(times, self.spacing_s, self._coefficients)
        return both[..., : self.num_basis + 1], both[..., self.num_basis + 1 :]

    def trajectory(
        self,
        params: torch.Tensor,
        times: torch.Tensor,
        init_time: torch.Tensor | float,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Desired positions and velocities that start from (init_pos, init_vel) at init_time.

        Parameters
        ----------
        params : Tensor, shape [*batch, num_dof * (num_basis + 1)]
            Per joint (w_1..w_N, g), joint-major: joint d owns params[..., d*(N+1):(d+1)*(N+1)].
        times : Tensor, shape [T] or [*batch, T]
            Absolute, strictly increasing times in s inside [0, max_time].
        init_time : Tensor, shape [*batch] (or a number)
            Condition time t_b in s inside [0, max_time]; the same global basis over [0, tau]
            is used for every segment.
        init_pos, init_vel : Tensor, shape [*batch, num_dof]
            State (rad, rad/s) the trajectory passes through at init_time.

        Returns
        -------
        pos, vel : Tensor, shape [*batch, T, num_dof]
            rad and rad/s; differentiable in params, init_pos and init_vel.
            With times [T] these are views with memory layout [T, *batch, D] (see apply_basis).

        Raises
        ------
        ValueError
            Wrong shapes, NaN/inf, non-increasing times or times outside [0, max_time].
        """
        dtype, device = self.dtype, self.device
        params = as_tensor("params", params, dtype, device)
        check_last_dim("params", params, self.num_params,
                       f"num_dof={self.num_dof} x (num_basis={self.num_basis} weights + goal)")
        times = as_tensor("times", times, dtype, device)
        init_time = as_tensor("init_time", init_time, dtype, device)
        init_pos = as_tensor("init_pos", init_pos, dtype, device)
        check_last_dim("init_pos", init_pos, self.num_dof, "rad per joint")
        init_vel = as_tensor("init_vel", init_vel, dtype, device)
        check_last_dim("init_vel", init_vel, self.num_dof, "rad/s per joint")
        ranges = check_values({"params": params, "init_time": init_time, "init_pos": init_pos,
                               "init_vel": init_vel}, times, self.max_time, init_time)
        batch = broadcast_batch({
            "params": params.shape[:-1], "times": times.shape[:-1], "init_time": init_time.shape,
            "init_pos": init_pos.shape[:-1], "init_vel": init_vel.shape[:-1],
        })
        weights_goal = params.unflatten(-1, (self.num_dof, self.num_basis + 1))
        first_init, last_init = ranges["init_time"]
        if times.dim() == 1 and first_init == last_init:
            return self._shared_start(weights_goal, times, first_init, init_pos, init_vel, batch)
        return self._per_batch_start(weights_goal, times, init_time, init_pos, init_vel, batch)

    def _shared_start(
        self,
        weights_goal: torch.Tensor,
        times: torch.Tensor,
        init_time_s: float,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
        batch: tuple[int, ...],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One t_b and one time vector for the whole batch (rollouts, one replanning step).

        The condition then folds into the basis, batch-independent:
        y(t) = [Phi(t) - h1(t) Phi_b - h2(t) Phi_b'] w_g + h1(t) y_b + h2(t) y_b',
        so the whole batch is one matrix product with coefficients [w_g, y_b, y_b'].
        """
        coefficients = torch.cat([
            weights_goal.expand(*batch, -1, -1), init_pos.unsqueeze(-1).expand(*batch, -1, -1),
            init_vel.unsqueeze(-1).expand(*batch, -1, -1),
        ], -1)  # [*batch, D, K+2]
        return apply_stacked_basis(self._conditioned_basis(times, init_time_s), coefficients)

    def _conditioned_basis(self, times: torch.Tensor, init_time_s: float) -> torch.Tensor:
        """[pos_full; vel_full] [2T, K+2] of ``_shared_start`` for the times and t_b.

        Rollouts and planner_node replan on the same few time grids (one per replanning step),
        so the matrices are kept per (t_b, times) and reused: the same tensors, so the same
        trajectories, without the basis evaluation each call. Times that need a gradient are
        computed afresh."""
        key = None
        if not (times.requires_grad or torch.is_inference_mode_enabled()):
            key = (init_time_s, times.dtype, str(times.device), times.detach().cpu().numpy().tobytes())
            hit = self._basis_cache.get(key)
            if hit is not None:
                self._basis_cache.move_to_end(key)
                return hit
        num_query = times.shape[0]
        at_init = torch.full((1,), init_time_s, dtype=times.dtype, device=times.device)
        pos_basis, vel_basis = self.basis(torch.cat([times, at_init]))
        h1, h2, dh1, dh2 = (h.unsqueeze(-1) for h in state_response(self._k, times, init_time_s))
        at_pos, at_vel = pos_basis[num_query:], vel_basis[num_query:]  # [1, K]
        pos_basis, vel_basis = pos_basis[:num_query], vel_basis[:num_query]
        pos_full = torch.cat([pos_basis - h1 * at_pos - h2 * at_vel, h1, h2], -1)  # [T, K+2]
        vel_full = torch.cat([vel_basis - dh1 * at_pos - dh2 * at_vel, dh1, dh2], -1)
        stacked = torch.cat([pos_full, vel_full], 0)
        if key is not None:
            if len(self._basis_cache) >= BASIS_CACHE_SIZE:
                self._basis_cache.popitem(last=False)  # the least recently used grid
            self._basis_cache[key] = stacked
        return stacked

    def _per_batch_start(
        self,
        weights_goal: torch.Tensor,
        times: torch.Tensor,
        init_time: torch.Tensor,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
        batch: tuple[int, ...],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Condition times (or time vectors) that differ across the batch: c1, c2 per element."""
        # One basis evaluation for the query times and the condition times together.
        num_query, width = times.numel(), self.num_basis + 1
        both = evaluate_hermite(torch.cat([times.reshape(-1), init_time.reshape(-1)]),
                                self.spacing_s, self._coefficients)  # [Q, 2K]: pos then vel
        pos_basis = both[:num_query, :width].view(*times.shape, width)  # [*bt, T, K]
        vel_basis = both[:num_query, width:].view(*times.shape, width)
        at_init = both[num_query:].view(*init_time.shape, 2, width).transpose(-1, -2)  # [*bi, K, 2]
        reference = times[..., 0]
        c = initial_condition_coefficients(
            self._k, init_time, reference, init_pos, init_vel, at_init, weights_goal
        )  # [*batch, D, 2]
        shifted = times - reference.unsqueeze(-1)
        y1 = torch.exp(-self._k * shifted)
        y2 = shifted * y1
        dy1 = -self._k * y1
        dy2 = y1 - self._k * y2
        pos_full = torch.cat([y1.unsqueeze(-1), y2.unsqueeze(-1), pos_basis], -1)  # [*bt, T, K+2]
        vel_full = torch.cat([dy1.unsqueeze(-1), dy2.unsqueeze(-1), vel_basis], -1)
        coefficients = torch.cat([c.expand(*batch, -1, -1), weights_goal.expand(*batch, -1, -1)], -1)
        return apply_basis(pos_full, vel_full, coefficients)


def _column_maxima(
    position: torch.Tensor, velocity: torch.Tensor, acceleration: torch.Tensor, last_node: int
) -> torch.Tensor:
    """max_t |Phi_i(t)| over the nodes 0 .. last_node per column, refined between nodes.

    At an interior node maximum the extremum lies within one spacing; a Newton step on
    Phi' = 0 gives its value, Phi - Phi'^2 / (2 Phi''), to O(h^3) instead of O(h^2).
    """
    window = position[: last_node + 1].abs()
    index = window.argmax(dim=0)
    columns = torch.arange(position.shape[1])
    value = position[index, columns]
    slope = velocity[index, columns]
    curvature = acceleration[index, columns]
    interior = (index > 0) & (index < last_node) & (curvature != 0)
    refined = value - slope**2 / (2.0 * torch.where(interior, curvature, torch.ones_like(curvature)))
    maxima = torch.where(interior, refined, value).abs()
    if bool((maxima == 0).any()):
        raise ValueError("auto_scale_basis: a basis column is zero over the scale window "
                         "[0, scale_horizon * tau]; cannot normalize")
    return maxima
