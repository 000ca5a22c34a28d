"""The on-policy batch the update consumes, and its minibatch split."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Iterator, Optional

import torch


@dataclass
class OnPolicyBatch:
    """Samples of the behaviour ("old") policy, flattened over time and environments.

    Attributes
    ----------
    obs : Tensor, shape [n, obs_dim]
        Raw (unnormalized) observations; the networks normalize inside.
    actions : Tensor, shape [n, act_dim]
        Sampled actions (for MP3: movement-primitive weights).
    log_probs : Tensor, shape [n]
        log pi_old(a | s).
    advantages : Tensor, shape [n]
    returns : Tensor, shape [n]
        Value targets.
    old_mean : Tensor, shape [n, act_dim]
    old_cov : Tensor, shape [n, act_dim] (variances) or [n, act_dim, act_dim]
        pi_old's distribution at ``obs`` (the trust-region centre for TRPL).
    values : Tensor, shape [n], optional
        V_old(s), needed for value clipping.
    """

    obs: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    old_mean: torch.Tensor
    old_cov: torch.Tensor
    values: Optional[torch.Tensor] = None

    def __post_init__(self) -> None:
        n = self.obs.shape[0]
        for f in dataclasses.fields(self):
            x = getattr(self, f.name)
            if x is not None and (x.ndim < 1 or x.shape[0] != n):
                raise ValueError(f"{f.name}: expected leading dimension {n} (samples), got {tuple(x.shape)}")
        for name in ("log_probs", "advantages", "returns"):
            if getattr(self, name).ndim != 1:
                raise ValueError(f"{name}: expected shape [{n}], got {tuple(getattr(self, name).shape)}")
        if self.actions.shape != self.old_mean.shape:
            raise ValueError(f"old_mean: expected shape {tuple(self.actions.shape)} like actions, "
                             f"got {tuple(self.old_mean.shape)}")

    def __len__(self) -> int:
        return self.obs.shape[0]

    def index(self, idx: torch.Tensor) -> "OnPolicyBatch":
        """The sub-batch at integer indices ``idx`` [m]."""
        return OnPolicyBatch(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[idx])
                                for f in dataclasses.fields(self)})

    def minibatches(self, num_minibatches: int, generator: torch.Generator | None = None
                    ) -> Iterator["OnPolicyBatch"]:
        """A random partition into ``num_minibatches`` near-equal parts (one pass)."""
        n = len(self)
        if not 1 <= num_minibatches <= n:
            raise ValueError(f"num_minibatches: expected 1..{n} (batch size), got {num_minibatches}")
        perm = torch.randperm(n, generator=generator)
        for idx in torch.tensor_split(perm, num_minibatches):
            yield self.index(idx)
