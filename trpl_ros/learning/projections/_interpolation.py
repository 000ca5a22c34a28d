"""The shared closed form of the mean, Frobenius and W2 projections: shrink towards the old value.

Each of these trust regions is a ball of a squared norm around the old parameter ``x_o``, and
each projection minimises the *same* norm to the unprojected ``x`` (thesis eqs. 3.6, 3.7, 3.9).
The minimiser lies on the segment between them,
``x~ = (x + w x_o) / (1 + w)`` with ``w = sqrt(dist / eps) - 1``,
i.e. ``x~ = (1 - k) x_o + k x`` with ``k = 1 / (1 + w) = sqrt(eps / dist)``: the distance then
scales by ``k^2`` and lands exactly on ``eps``.
"""

from __future__ import annotations

import torch


def shrink_factor(dist: torch.Tensor, bound: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``k = sqrt(eps / dist)`` where ``dist > eps``, else 1; and that mask. Both [*B].

    The inner ``where`` keeps ``dist = 0`` rows out of the division, so their gradient is 0
    rather than ``0 * inf = NaN``.
    """
    mask = dist > bound
    safe = torch.where(mask, dist, bound)
    return torch.where(mask, torch.sqrt(bound / safe), torch.ones_like(dist)), mask


def interpolate(new: torch.Tensor, old: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``(1 - k) old + k new`` with ``k [*B]`` broadcast over the trailing parameter axes."""
    k = factor.reshape(factor.shape + (1,) * (new.dim() - factor.dim()))
    return (1.0 - k) * old + k * new
