"""Cubic Hermite interpolation of tabulated functions on a uniform time grid.

The ProDMP tabulates each basis column together with its exact time derivative, so a cubic
Hermite interpolant has error at most h^4 / 384 * max|f''''| (h = grid spacing) instead of the
O(h^2) of linear interpolation, and a grid of a few thousand points reaches float64 round-off.
The cubic of each interval is stored in the local coordinate s in [0, 1] as four coefficients,
so an evaluation is one gather and a Horner step (the fewest tensor ops per call).
"""

from __future__ import annotations

import torch


def hermite_coefficients(values: torch.Tensor, derivatives: torch.Tensor, spacing_s: float) -> torch.Tensor:
    """Per-interval cubic f(t_j + s h) = a0 + a1 s + a2 s^2 + a3 s^3 matching f, f' at both ends.

    Parameters
    ----------
    values, derivatives : Tensor, shape [G, K]
        f(t_j) and df/dt(t_j) at nodes t_j = j * spacing_s.

    Returns
    -------
    Tensor, shape [G - 1, 4, K]
        (a0, a1, a2, a3) per interval.
    """
    f0, f1 = values[:-1], values[1:]
    d0, d1 = derivatives[:-1] * spacing_s, derivatives[1:] * spacing_s
    a2 = 3.0 * (f1 - f0) - 2.0 * d0 - d1
    a3 = 2.0 * (f0 - f1) + d0 + d1
    return torch.stack([f0, d0, a2, a3], dim=1)


def evaluate_hermite(times_s: torch.Tensor, spacing_s: float, coefficients: torch.Tensor) -> torch.Tensor:
    """Evaluate the piecewise cubic at ``times_s``.

    Parameters
    ----------
    times_s : Tensor, shape [*any]
        Query times in s inside [0, spacing_s * (G - 1)] (the caller checks the range).
    spacing_s : float
        Grid spacing h in s.
    coefficients : Tensor, shape [G - 1, 4, K]
        From ``hermite_coefficients``.

    Returns
    -------
    Tensor, shape [*any, K]
    """
    scaled = times_s / spacing_s
    # The last interval is closed on the right, so t = t_end uses s = 1 of interval G - 2.
    index = scaled.floor().clamp(0, coefficients.shape[0] - 1)
    s = (scaled - index).unsqueeze(-1)
    # index_select on the flattened index: several times faster than advanced indexing here.
    rows = coefficients.index_select(0, index.long().reshape(-1))
    a0, a1, a2, a3 = rows.view(*index.shape, *coefficients.shape[1:]).unbind(-2)
    return a0 + s * (a1 + s * (a2 + s * a3))
