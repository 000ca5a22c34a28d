"""What a policy surrogate returns (the one thing PPO and TRPL differ by)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass
class SurrogateOutput:
    """Loss to minimize plus the distribution the loss optimizes.

    Attributes
    ----------
    loss : Tensor, shape []
    mean, cov : Tensor, shape [n, d] and [n, d] or [n, d, d]
        The distribution whose ratio enters the loss (raw for PPO, projected for TRPL); the
        trust-region diagnostics (``policy/kl_max``) are measured on it.
    metrics : dict of str to Tensor (scalars)
        Namespaced diagnostics, e.g. ``losses/policy``.
    """

    loss: torch.Tensor
    mean: torch.Tensor
    cov: torch.Tensor
    metrics: dict = field(default_factory=dict)
