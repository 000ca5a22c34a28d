"""Phase variables and normalized Gaussian (RBF) basis functions shared by ProMP and ProDMP.

Convention (also in docs/mp.md): a Gaussian is ``exp(-h_i / 2 * (x - c_i)^2)`` with bandwidth
``h_i = basis_bandwidth_factor / (c_{i+1} - c_i)^2``; the last basis reuses the spacing of the
one before it. Normalization is computed as a softmax of the log-Gaussians so that it never turns
into 0/0 where every Gaussian underflows (narrow bases, phases far from all centres).
"""

from __future__ import annotations

import math

import torch


def exponential_phase(times_s: torch.Tensor, tau_s: float, alpha_phase: float) -> torch.Tensor:
    """DMP phase ``x(t) = exp(-alpha_phase * t / tau)``.

    Parameters
    ----------
    times_s : Tensor, shape [*any]
        Absolute times in s.
    tau_s, alpha_phase : float
        Time constant in s and phase decay rate (dimensionless).

    Returns
    -------
    Tensor, shape [*any]
        Phase in (0, 1], equal to 1 at t = 0.
    """
    return torch.exp(-alpha_phase * times_s / tau_s)


def dmp_centres_and_bandwidths(
    num_basis: int, tau_s: float, alpha_phase: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Centres equally spaced in time over [0, tau], mapped to phase, and their bandwidths.

    Returns
    -------
    centres, bandwidths : Tensor, shape [num_basis], float64
        Centres in phase units (decreasing, from 1 to exp(-alpha_phase)); bandwidths in 1/phase^2.
    """
    centre_times = torch.linspace(0.0, tau_s, num_basis, dtype=torch.float64)
    centres = exponential_phase(centre_times, tau_s, alpha_phase)
    return centres, _bandwidths(centres, phase_span=1.0 - math.exp(-alpha_phase))


def linear_centres_and_bandwidths(num_basis: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Centres equally spaced over the linear phase [0, 1] (ProMP) and their bandwidths.

    Returns
    -------
    centres, bandwidths : Tensor, shape [num_basis], float64
    """
    centres = torch.linspace(0.0, 1.0, num_basis, dtype=torch.float64)
    return centres, _bandwidths(centres, phase_span=1.0)


def _bandwidths(centres: torch.Tensor, phase_span: float) -> torch.Tensor:
    # One basis has no neighbour; its normalized value is 1 whatever the width, so any positive
    # width gives the same forcing. The phase span keeps it finite and documented.
    if centres.numel() <= 1:
        return torch.full_like(centres, 1.0 / phase_span**2)
    spacing = centres[1:] - centres[:-1]
    spacing = torch.cat([spacing, spacing[-1:]])
    return 1.0 / spacing**2


def normalized_rbf(
    phase: torch.Tensor, centres: torch.Tensor, bandwidths: torch.Tensor, bandwidth_factor: float
) -> torch.Tensor:
    """Normalized Gaussian basis ``phi_i(x) / sum_j phi_j(x)``.

    Parameters
    ----------
    phase : Tensor, shape [*any]
    centres, bandwidths : Tensor, shape [N]
        From ``*_centres_and_bandwidths``; bandwidths are multiplied by ``bandwidth_factor``.

    Returns
    -------
    Tensor, shape [*any, N]
        Rows sum to one.
    """
    return torch.softmax(_log_gaussians(phase, centres, bandwidths * bandwidth_factor), dim=-1)


def normalized_rbf_and_derivative(
    phase: torch.Tensor, centres: torch.Tensor, bandwidths: torch.Tensor, bandwidth_factor: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalized Gaussian basis and its exact derivative with respect to the phase.

    With b_i = phi_i / sum_j phi_j and d log phi_i / dz = -h_i (z - c_i),
    d b_i / dz = b_i (d log phi_i / dz - sum_j b_j d log phi_j / dz).

    Returns
    -------
    basis, dbasis_dphase : Tensor, shape [*any, N]
    """
    h = bandwidths * bandwidth_factor
    basis = torch.softmax(_log_gaussians(phase, centres, h), dim=-1)
    dlog = -h * (phase.unsqueeze(-1) - centres)
    dbasis = basis * (dlog - (basis * dlog).sum(dim=-1, keepdim=True))
    return basis, dbasis


def _log_gaussians(phase: torch.Tensor, centres: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    return -0.5 * h * (phase.unsqueeze(-1) - centres) ** 2
