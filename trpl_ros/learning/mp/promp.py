"""Probabilistic Movement Primitives (Paraschos et al. 2013) as a batched, stateless generator.

pos(t) = Phi(z(t))^T (weights_scale * w), z = t / tau (linear phase), Phi = normalized
Gaussians over z in [0, 1]; vel(t) = dPhi/dz / tau ^T (weights_scale * w), exact, not a finite
difference. The first ``num_basis_zero_start`` Gaussians carry weights fixed to zero, which
pulls the start of every trajectory towards 0 (the MP3-BB box-pushing setting uses 1).

A ProMP has no initial-condition term: it is the black-box (MP3-BB) primitive that starts from
its own weights. ``trajectory`` therefore accepts init_time, init_pos, init_vel only to share
the ProDMP call; they are shape-checked and their values do not change the result.
"""

from __future__ import annotations

import math

import torch

from trpl_ros.learning.mp.apply_basis import apply_basis
from trpl_ros.learning.mp.basis import linear_centres_and_bandwidths, normalized_rbf_and_derivative
from trpl_ros.learning.mp.checks import (
    as_tensor,
    broadcast_batch,
    check_last_dim,
    check_values,
)


class ProMP:
    """Batched ProMP trajectory generator and ridge-regression fit.

    Parameters
    ----------
    num_dof : int
        Number of joints D.
    num_basis : int
        Learnable basis functions N per joint (>= 1).
    tau : float
        Duration in s: the linear phase z = t / tau runs over [0, 1] in [0, tau].
    basis_bandwidth_factor : float
        h = factor / spacing^2, Gaussians exp(-h / 2 (z - c)^2).
    num_basis_zero_start : int
        Extra Gaussians at the start whose weights are fixed to zero; all
        num_basis_zero_start + num_basis centres are equally spaced over [0, 1].
    weights_scale : float
        Multiplies the weights: pos = Phi^T (weights_scale * w).
    dtype, device
        Of every output; inputs are converted to them.
    """

    def __init__(
        self,
        num_dof: int,
        num_basis: int,
        tau: float,
        basis_bandwidth_factor: float = 3.0,
        num_basis_zero_start: int = 0,
        weights_scale: float = 1.0,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> None:
        if int(num_dof) != num_dof or num_dof < 1:
            raise ValueError(f"num_dof: expected an integer >= 1, got {num_dof}")
        if int(num_basis) != num_basis or num_basis < 1:
            raise ValueError(f"num_basis: expected an integer >= 1, got {num_basis}")
        if int(num_basis_zero_start) != num_basis_zero_start or num_basis_zero_start < 0:
            raise ValueError(f"num_basis_zero_start: expected an integer >= 0, got {num_basis_zero_start}")
        for name, value in (("tau", tau), ("basis_bandwidth_factor", basis_bandwidth_factor)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a finite value > 0, got {value}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        self.num_dof = int(num_dof)
        self.num_basis = int(num_basis)
        self.num_basis_zero_start = int(num_basis_zero_start)
        self.tau = float(tau)
        self.basis_bandwidth_factor = float(basis_bandwidth_factor)
        self.weights_scale = float(weights_scale)
        self.dtype = dtype
        self.device = torch.device(device)
        centres, bandwidths = linear_centres_and_bandwidths(self.num_basis_zero_start + self.num_basis)
        self._centres = centres.to(dtype=dtype, device=self.device)
        self._bandwidths = bandwidths.to(dtype=dtype, device=self.device)

    @property
    def num_params(self) -> int:
        """Parameters per trajectory: num_dof * num_basis, per joint (w_1..w_N)."""
        return self.num_dof * self.num_basis

    def basis(self, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Scaled position and velocity basis of the learnable weights.

        Parameters
        ----------
        times : Tensor, shape [*any]
            Absolute times in s.

        Returns
        -------
        pos_basis, vel_basis : Tensor, shape [*any, num_basis]
            Units 1 and 1/s per unit parameter (weights_scale included).
        """
        basis, dbasis = normalized_rbf_and_derivative(
            times / self.tau, self._centres, self._bandwidths, self.basis_bandwidth_factor
        )
        z = self.num_basis_zero_start
        return basis[..., z:] * self.weights_scale, dbasis[..., z:] * (self.weights_scale / self.tau)

    def trajectory(
        self,
        params: torch.Tensor,
        times: torch.Tensor,
        init_time: torch.Tensor | float | None = None,
        init_pos: torch.Tensor | None = None,
        init_vel: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and velocities of the ProMP with weights ``params``.

        Parameters
        ----------
        params : Tensor, shape [*batch, num_dof * num_basis]
            Per joint (w_1..w_N), joint-major.
        times : Tensor, shape [T] or [*batch, T]
            Absolute, strictly increasing times in s, >= 0.
        init_time : Tensor, shape [*batch], optional
        init_pos, init_vel : Tensor, shape [*batch, num_dof], optional
            Shape-checked (their batch shapes broadcast into the output's); values ignored:
            a ProMP starts from its own weights.

        Returns
        -------
        pos, vel : Tensor, shape [*batch, T, num_dof]
            rad and rad/s; differentiable in params.
            With times [T] these are views with memory layout [T, *batch, D] (see apply_basis).
        """
        dtype, device = self.dtype, self.device
        params = as_tensor("params", params, dtype, device)
        check_last_dim("params", params, self.num_params,
                       f"num_dof={self.num_dof} x num_basis={self.num_basis} weights")
        times = as_tensor("times", times, dtype, device)
        finite = {"params": params}
        batches = {"params": params.shape[:-1], "times": times.shape[:-1]}
        if init_time is not None:
            init_time = as_tensor("init_time", init_time, dtype, device)
            finite["init_time"] = init_time
            batches["init_time"] = init_time.shape
        for name, value in (("init_pos", init_pos), ("init_vel", init_vel)):
            if value is not None:
                value = as_tensor(name, value, dtype, device)
                check_last_dim(name, value, self.num_dof, "per joint")
                batches[name] = value.shape[:-1]
        check_values(finite, times, None, init_time)
        batch = broadcast_batch(batches)

        weights = params.unflatten(-1, (self.num_dof, self.num_basis))  # [*batch, D, N]
        pos_basis, vel_basis = self.basis(times)  # [*bt, T, N]
        weights = weights.expand(*batch, -1, -1)
        return apply_basis(pos_basis, vel_basis, weights)

    def fit(self, times: torch.Tensor, pos: torch.Tensor, ridge: float = 1e-10) -> torch.Tensor:
        """Ridge least-squares weights that reproduce ``pos`` at ``times`` (imitation learning).

        Solves min_w ||Phi w - pos||^2 + ridge ||w||^2 per joint, in params space (so
        ``trajectory(fit(times, pos), times)`` reproduces pos up to the basis' reach).

        Parameters
        ----------
        times : Tensor, shape [T] or [*batch, T]
            Absolute, strictly increasing times in s.
        pos : Tensor, shape [*batch, T, num_dof]
            Demonstrated positions in rad.
        ridge : float
            Tikhonov weight (>= 0), in units of the squared basis values.

        Returns
        -------
        params : Tensor, shape [*batch, num_dof * num_basis]
        """
        dtype, device = self.dtype, self.device
        times = as_tensor("times", times, dtype, device)
        pos = as_tensor("pos", pos, dtype, device)
        check_values({"pos": pos}, times, None)
        if pos.dim() < 2 or pos.shape[-1] != self.num_dof or pos.shape[-2] != times.shape[-1]:
            raise ValueError(
                f"pos: expected shape [*batch, T={times.shape[-1]}, num_dof={self.num_dof}], "
                f"got {list(pos.shape)}"
            )
        if not (math.isfinite(ridge) and ridge >= 0.0):
            raise ValueError(f"ridge: expected a finite value >= 0, got {ridge}")
        broadcast_batch({"times": times.shape[:-1], "pos": pos.shape[:-2]})
        design, _ = self.basis(times)  # [*bt, T, N]
        gram = design.transpose(-1, -2) @ design
        gram = gram + ridge * torch.eye(self.num_basis, dtype=dtype, device=device)
        weights = torch.linalg.solve(gram, design.transpose(-1, -2) @ pos)  # [*batch, N, D]
        return weights.transpose(-1, -2).flatten(-2)
