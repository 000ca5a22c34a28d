"""Input checks shared by ProMP and ProDMP: every failure is a ValueError naming the argument,
the shape or range it should have and what it got."""

from __future__ import annotations

import torch


def as_tensor(name: str, value, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Convert ``value`` to a tensor of the primitive's dtype/device (differentiably)."""
    if value is None:
        raise ValueError(f"{name}: expected a tensor, got None")
    if isinstance(value, torch.Tensor):
        return value.to(dtype=dtype, device=device)
    try:
        return torch.as_tensor(value, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as error:
        raise ValueError(f"{name}: expected a tensor or a number, got {type(value).__name__}") from error


def check_finite(name: str, value: torch.Tensor) -> None:
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name}: expected finite values, got NaN or inf (shape {list(value.shape)})")


def check_last_dim(name: str, value: torch.Tensor, size: int, layout: str) -> None:
    if value.dim() < 1 or value.shape[-1] != size:
        raise ValueError(f"{name}: expected shape [*batch, {size}] ({layout}), got {list(value.shape)}")


def check_times(
    times_s: torch.Tensor, max_time_s: float | None, max_time_name: str = "max_time"
) -> None:
    """``times`` must be [T] or [*batch, T], finite, strictly increasing, inside [0, max_time]."""
    if times_s.dim() < 1 or times_s.shape[-1] < 1:
        raise ValueError(f"times: expected shape [T] or [*batch, T] with T >= 1, got {list(times_s.shape)}")
    check_finite("times", times_s)
    if times_s.shape[-1] > 1 and not bool((times_s[..., 1:] > times_s[..., :-1]).all()):
        raise ValueError(
            f"times: expected strictly increasing absolute times in s along the last axis "
            f"(shape {list(times_s.shape)}), got a non-increasing step"
        )
    check_time_range("times", times_s, max_time_s, max_time_name)


def check_time_range(
    name: str, times_s: torch.Tensor, max_time_s: float | None, max_time_name: str = "max_time"
) -> None:
    low = float(times_s.min())
    if low < 0.0:
        raise ValueError(f"{name}: expected times >= 0 s, got {low:g} s")
    if max_time_s is not None:
        high = float(times_s.max())
        if high > max_time_s:
            raise ValueError(
                f"{name}: expected times <= {max_time_name} = {max_time_s:g} s (the tabulated range), "
                f"got {high:g} s; construct the primitive with a larger {max_time_name}"
            )


def broadcast_batch(shapes: dict[str, tuple[int, ...]]) -> torch.Size:
    """Broadcast the leading batch shapes of all inputs, or say which ones disagree."""
    try:
        return torch.broadcast_shapes(*shapes.values())
    except RuntimeError as error:
        listed = ", ".join(f"{name} batch {list(shape)}" for name, shape in shapes.items())
        raise ValueError(f"batch shapes do not broadcast: {listed}") from error
