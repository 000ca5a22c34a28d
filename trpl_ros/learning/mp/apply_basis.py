"""The one matrix product every movement primitive ends with: basis x coefficients -> trajectory."""

from __future__ import annotations

import torch


def apply_basis(
    pos_basis: torch.Tensor, vel_basis: torch.Tensor, coefficients: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """pos = basis @ coefficients^T for position and velocity bases.

    Parameters
    ----------
    pos_basis, vel_basis : Tensor, shape [T, K] or [*batch, T, K]
    coefficients : Tensor, shape [*batch, D, K]

    Returns
    -------
    pos, vel : Tensor, shape [*batch, T, D]
        With shared times [T] both come from ONE matrix product [2T, K] x [K, batch*D], the
        fastest form measured (bench/bench_mp.py); they are then views with memory layout
        [T, *batch, D], so pos[..., t, :] over the batch is contiguous (what a rollout reads
        each control step). Call .contiguous() before .view() if needed.
    """
    if pos_basis.dim() == 2:
        return apply_stacked_basis(torch.cat([pos_basis, vel_basis], 0), coefficients)
    transposed = coefficients.transpose(-1, -2)
    return torch.matmul(pos_basis, transposed), torch.matmul(vel_basis, transposed)


def apply_stacked_basis(stacked: torch.Tensor, coefficients: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``apply_basis`` of shared times [T] with the two bases already stacked: ``stacked`` [2T, K]
    is ``cat([pos_basis, vel_basis])`` (a caller that reuses one time grid keeps it); the same
    product, so the same floats."""
    batch, num_dof, width = coefficients.shape[:-2], coefficients.shape[-2], coefficients.shape[-1]
    num_times = stacked.shape[0] // 2
    flat = coefficients.reshape(-1, width)  # [batch*D, K]
    out = stacked @ flat.transpose(0, 1)  # [2T, batch*D]
    out = out.view(2, num_times, *batch, num_dof).movedim(1, -2)  # [2, *batch, T, D]
    return out[0], out[1]
