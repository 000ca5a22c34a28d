"""Input validation shared by the public projection functions.

Every public function takes Gaussians as ``mean [*B, d]`` and ``cov`` either as variances
``[*B, d]`` (``diag=True``) or as full SPD matrices ``[*B, d, d]`` (``diag=False``). These helpers
check those shapes and raise ``ValueError`` naming the argument and the expected shape, so a
caller never sees a bare broadcasting traceback from deep inside the maths.
"""

from __future__ import annotations

import torch

KINDS = ("kl", "w2", "frob")


def check_kind(kind) -> str:
    if not isinstance(kind, str) or kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    return kind


def _check_tensor(name: str, value) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    if not value.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got dtype {value.dtype}")
    return value


def check_mean(name: str, mean) -> torch.Tensor:
    """A mean ``[*B, d]`` with d >= 1."""
    mean = _check_tensor(name, mean)
    if mean.dim() < 1 or mean.shape[-1] < 1:
        raise ValueError(f"{name}: expected shape [*B, d] with d >= 1, got {tuple(mean.shape)}")
    return mean


def check_cov(name: str, cov, batch_shape: torch.Size, dim: int, diag: bool) -> torch.Tensor:
    """Variances ``[*B, d]`` (diag) or matrices ``[*B, d, d]`` matching a mean's ``[*B, d]``."""
    cov = _check_tensor(name, cov)
    expected = (*batch_shape, dim) if diag else (*batch_shape, dim, dim)
    if tuple(cov.shape) != expected:
        what = "variances [*B, d]" if diag else "SPD matrices [*B, d, d]"
        raise ValueError(f"{name}: expected {what} = {expected} (diag={diag}), "
                         f"got {tuple(cov.shape)}")
    return cov


def check_same_shape(name: str, value, reference: torch.Tensor) -> torch.Tensor:
    value = _check_tensor(name, value)
    if value.shape != reference.shape:
        raise ValueError(f"{name}: expected shape {tuple(reference.shape)}, got {tuple(value.shape)}")
    return value


def check_bound(name: str, bound, batch_shape: torch.Size, like: torch.Tensor) -> torch.Tensor:
    """A positive bound, a float or a tensor broadcastable to ``[*B]``; returned as float64 [*B]."""
    if isinstance(bound, (float, int)) and not isinstance(bound, bool):
        if not (0.0 < float(bound) < float("inf")):
            raise ValueError(f"{name}: expected a finite bound > 0, got {bound!r}")
        return torch.full(batch_shape, float(bound), dtype=torch.float64, device=like.device)
    if isinstance(bound, torch.Tensor):
        value = bound.to(device=like.device, dtype=torch.float64)
    else:
        try:
            value = torch.tensor(float(bound), dtype=torch.float64, device=like.device)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a positive float or a tensor [*B], got {bound!r}") from None
    try:
        value = torch.broadcast_to(value, batch_shape)
    except RuntimeError:
        raise ValueError(f"{name}: expected a scalar or shape broadcastable to {tuple(batch_shape)}, "
                         f"got {tuple(value.shape)}") from None
    if not bool(torch.all(value > 0)) or not bool(torch.all(torch.isfinite(value))):
        raise ValueError(f"{name}: expected finite bounds > 0")
    return value
