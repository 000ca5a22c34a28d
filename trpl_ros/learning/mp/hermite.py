"""Cubic Hermite interpolation of tabulated functions on a uniform time grid.

The ProDMP tabulates each basis column together with its exact time derivative, so a cubic
Hermite interpolant has error at most h^4 / 384 * max|f''''| (h = grid spacing) instead of the
O(h^2) of linear interpolation, and a grid of a few thousand points reaches float64 round-off.
"""

from __future__ import annotations

import torch


def hermite_interpolate(
    times_s: torch.Tensor,
    spacing_s: float,
    values: torch.Tensor,
    derivatives: torch.Tensor,
) -> torch.Tensor:
    """Evaluate the piecewise cubic Hermite interpolant at ``times_s``.

    Parameters
    ----------
    times_s : Tensor, shape [*any]
        Query times in s, inside [0, spacing_s * (G - 1)] (the caller checks the range).
    spacing_s : float
        Grid spacing h in s; node j lies at j * h.
    values, derivatives : Tensor, shape [G, K]
        f(t_j) and df/dt(t_j) for K functions at the G nodes.

    Returns
    -------
    Tensor, shape [*any, K]
    """
    num_nodes = values.shape[0]
    scaled = times_s / spacing_s
    # The last interval is closed on the right, so t = t_end uses s = 1 of interval G - 2.
    index = scaled.floor().clamp(0, num_nodes - 2)
    s = (scaled - index).unsqueeze(-1)
    index = index.long()
    s2 = s * s
    s3 = s2 * s
    h00 = 2.0 * s3 - 3.0 * s2 + 1.0
    h10 = (s3 - 2.0 * s2 + s) * spacing_s
    h01 = -2.0 * s3 + 3.0 * s2
    h11 = (s3 - s2) * spacing_s
    return (
        h00 * values[index]
        + h10 * derivatives[index]
        + h01 * values[index + 1]
        + h11 * derivatives[index + 1]
    )
