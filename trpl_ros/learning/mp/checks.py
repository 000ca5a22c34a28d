"""Input checks shared by ProMP and ProDMP: every failure is a ValueError naming the argument,
the shape or range it should have and what it got."""

from __future__ import annotations

import math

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


def check_values(
    finite: dict[str, torch.Tensor],
    times_s: torch.Tensor,
    max_time_s: float | None,
    init_time_s: torch.Tensor | None = None,
) -> dict[str, tuple[float, float]]:
    """Finite inputs; ``times`` [T] or [*batch, T] strictly increasing; times and init_time in
    [0, max_time] (s). Returns the (min, max) of ``times`` and ``init_time`` (key names as
    the arguments), which callers use to pick a code path. One device sync for all of it: the summary statistics go to the host in
    a single ``tolist``; only when a sum is not finite is the argument itself inspected (a sum
    can also overflow from huge finite values, which is not an error).
    """
    if times_s.dim() < 1 or times_s.shape[-1] < 1:
        raise ValueError(f"times: expected shape [T] or [*batch, T] with T >= 1, got {list(times_s.shape)}")
    named = dict(finite, times=times_s)
    summary = [value.sum() for value in named.values()]
    summary += [times_s.min(), times_s.max()]
    if init_time_s is not None:
        summary += [init_time_s.min(), init_time_s.max()]
    increasing = (times_s[..., 1:] > times_s[..., :-1]).all()
    stats = torch.stack([x.to(times_s.dtype) for x in summary] + [increasing.to(times_s.dtype)]).tolist()
    for (name, value), total in zip(named.items(), stats):
        if not math.isfinite(total):
            check_finite(name, value)
    if stats[-1] != 1.0:
        raise ValueError(
            f"times: expected strictly increasing absolute times in s along the last axis "
            f"(shape {list(times_s.shape)}), got a non-increasing step"
        )
    ranges = [("times", *stats[len(named):len(named) + 2])]
    if init_time_s is not None:
        ranges.append(("init_time", *stats[len(named) + 2:len(named) + 4]))
    for name, low, high in ranges:
        if low < 0.0:
            raise ValueError(f"{name}: expected times >= 0 s, got {low:g} s")
        if max_time_s is not None and high > max_time_s:
            raise ValueError(
                f"{name}: expected times <= max_time = {max_time_s:g} s (the tabulated range), "
                f"got {high:g} s; construct the primitive with a larger max_time"
            )
    return {name: (low, high) for name, low, high in ranges}


def broadcast_batch(shapes: dict[str, tuple[int, ...]]) -> tuple[int, ...]:
    """Broadcast the leading batch shapes of all inputs, or say which ones disagree.

    Plain Python: torch.broadcast_shapes costs tens of microseconds per call, a visible part
    of a whole small-batch trajectory.
    """
    ndim = max((len(shape) for shape in shapes.values()), default=0)
    out = [1] * ndim
    for shape in shapes.values():
        for axis, size in enumerate(shape, start=ndim - len(shape)):
            if size != 1:
                if out[axis] not in (1, size):
                    listed = ", ".join(f"{name} batch {list(s)}" for name, s in shapes.items())
                    raise ValueError(f"batch shapes do not broadcast: {listed}")
                out[axis] = size
    return tuple(out)
