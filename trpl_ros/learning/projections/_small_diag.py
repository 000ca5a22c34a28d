"""The diagonal projection layer on the CPU: one fused autograd Function over compiled loops.

Written for small batches, where the general path's cost is fixed, not per state:
some sixty torch ops (a few microseconds each), a dozen host synchronisations and an autograd
graph of twenty nodes, about 0.7 ms for KL at 32 x 17 against a few microseconds of arithmetic.
Here the same maths (the same formulas, float64, the same masks, fallbacks and counters) runs in
the numba kernels of :mod:`_diag_kernels` on NumPy views of the inputs: one forward call and one
backward call, each a single pass over the states (no host synchronisation, no graph; before
them, the same formulas as some hundred NumPy calls of about 1 us each), and mean and
covariance come out of one Function with the backward written out:

* mean, Frobenius (``x~ = (1 - k) x_o + k x``, ``k = sqrt(eps / d)``, ``d = c sum m (x - x_o)^2``
  with the metric ``m``): ``dL/dx = k g - k c (sum g (x - x_o)) m (x - x_o) / d``;
* W2: the same on the standard deviations, ``x = sigma``, ``Sigma~ = x~^2``;
* KL: ``kl_projection``'s implicit gradient of the solved dual.

States inside a bound get ``g`` (the output is the input there), fallback states 0.
The bracketing solver (torch) still takes the rare states the fast path's guard rejects.
numba is imported, and its kernels loaded from the cache (compiled on a machine's first use),
on the first call.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from trpl_ros.learning.projections.kl_dual_solver import (GUARD_TOL, HALLEY_STEPS,
                                                          solve_interpolation)

SMALL_MAX_ENTRIES = 1 << 17
"""Diagonal CPU batches of at most this many ``n d`` entries take this path whatever the thread
count (KL, one thread, forward + backward, min over repetitions on a loaded 2-core machine:
4,096 x 17 6.5 ms against 10.2 ms for the torch path; 32 x 17: 0.38 against 2.3 ms)."""
ONE_THREAD_MAX_ENTRIES = 1 << 24
"""With one torch thread, up to this many (65,536 x 17, KL, one thread: 127 ms against 209 ms);
the torch path may win beyond :data:`SMALL_MAX_ENTRIES` only by parallelising over threads."""

_DTYPES = (torch.float32, torch.float64)


def applies(mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor, old_cov: torch.Tensor,
            diag: bool) -> bool:
    return (diag and mean.dtype in _DTYPES and cov.dtype in _DTYPES and mean.is_cpu and cov.is_cpu
            and old_mean.is_cpu and old_cov.is_cpu
            and (mean.numel() <= SMALL_MAX_ENTRIES
                 or (mean.numel() <= ONE_THREAD_MAX_ENTRIES and torch.get_num_threads() == 1)))


def _np64(tensor: torch.Tensor) -> np.ndarray:
    tensor = tensor.detach()
    if tensor.dtype not in _DTYPES:
        tensor = tensor.to(torch.float64)
    array = tensor.numpy()
    return array if array.dtype == np.float64 else array.astype(np.float64)


def _rows64(tensor: torch.Tensor, dim: int) -> np.ndarray:
    """A C-contiguous float64 ``[n, d]`` array of ``tensor`` (a view where it already is one)."""
    if tensor.dtype != torch.float64:
        tensor = tensor.to(torch.float64)
    array = (tensor.detach() if tensor.requires_grad else tensor).numpy()
    if array.ndim != 2:
        array = array.reshape(-1, dim)
    return array if array.flags.c_contiguous else np.ascontiguousarray(array)


_NO_BOUNDS = np.empty(0)


def _bound(name: str, bound, batch_shape: torch.Size) -> tuple[np.ndarray, float]:
    """``check_bound`` without the tensors, as the kernels take it: ``(empty, value)`` for a
    float, ``(float64 [n], 0)`` for a tensor or other value."""
    if isinstance(bound, (float, int)) and not isinstance(bound, bool):
        if not (0.0 < float(bound) < float("inf")):
            raise ValueError(f"{name}: expected a finite bound > 0, got {bound!r}")
        return _NO_BOUNDS, float(bound)
    if isinstance(bound, torch.Tensor):
        value = _np64(bound.cpu())
    else:
        try:
            value = np.float64(float(bound))
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a positive float or a tensor [*B], got {bound!r}") from None
    try:
        value = np.broadcast_to(value, tuple(batch_shape))
    except ValueError:
        raise ValueError(f"{name}: expected a scalar or shape broadcastable to {tuple(batch_shape)}, "
                         f"got {tuple(value.shape)}") from None
    with np.errstate(invalid="ignore"):
        if not (np.all(value > 0) and np.all(np.isfinite(value))):
            raise ValueError(f"{name}: expected finite bounds > 0")
    # A writable float64 copy: a read-only view (broadcast_to) would be another numba signature,
    # compiled (~20 s) on first use instead of the one make warm compiles.
    return np.array(value.reshape(-1), dtype=np.float64), 0.0


_KERNELS = None


def _kernels():
    """The compiled kernels, imported (numba and, once per machine, compiled) on first use."""
    global _KERNELS
    if _KERNELS is None:
        from trpl_ros.learning.projections import _diag_kernels
        _KERNELS = _diag_kernels
    return _KERNELS


def _to_torch(array: np.ndarray, dtype: torch.dtype, shape: torch.Size) -> torch.Tensor:
    out = torch.from_numpy(array)
    out = out if out.dtype == dtype else out.to(dtype)
    return out if out.shape == shape else out.reshape(shape)


_KIND_CODES = {"kl": 0, "w2": 1, "frob": 2}  # _diag_kernels.KIND_*


class _Fused(torch.autograd.Function):
    """Outputs precomputed by :func:`project_small` (passed in ``fwd``); the backward by one
    kernel call from the saved work array."""

    @staticmethod
    def forward(ctx, mean, cov, fwd):
        ctx.fwd = fwd
        return fwd.out_mean, fwd.out_cov

    @staticmethod
    def backward(ctx, grad_mean, grad_cov):
        if torch.is_grad_enabled():  # create_graph=True: a second backward must raise
            return _Fused._backward_once(ctx, grad_mean, grad_cov)
        return _Fused._backward(ctx, grad_mean, grad_cov)

    @staticmethod
    def _backward(ctx, grad_mean, grad_cov):
        f = ctx.fwd
        want_mean = ctx.needs_input_grad[0] and grad_mean is not None
        want_cov = ctx.needs_input_grad[1] and grad_cov is not None
        # A part not wanted goes in (and comes back) as an empty [0, d] array.
        gm, gc = _KERNELS.backward(_KIND_CODES[f.kind],
                                   _rows64(grad_mean, f.dim) if want_mean else np.empty((0, f.dim)),
                                   _rows64(grad_cov, f.dim) if want_cov else np.empty((0, f.dim)), f.work)
        return (_to_torch(gm, f.mean_dtype, f.mean_shape) if want_mean else None,
                _to_torch(gc, f.cov_dtype, f.cov_shape) if want_cov else None, None)

    _backward_once = staticmethod(once_differentiable(_backward.__func__))


class _Forward:
    """What the forward computed and the backward needs (plain attributes)."""


def project_small(kind: str, mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor,
                  old_cov: torch.Tensor, mean_bound, cov_bound):
    """``project_with_stats`` for diagonal CPU batches; the same results, checks and counters.
    Returns ``(proj_mean, proj_cov, counts)`` with ``counts`` the ProjectionStats fields."""
    dim = mean.shape[-1]
    batch_shape = mean.shape[:-1]
    mu_a, mu_s = _bound("mean_bound", mean_bound, batch_shape)
    cov_a, cov_s = _bound("cov_bound", cov_bound, batch_shape)
    om, oc = _rows64(old_mean, dim), _rows64(old_cov, dim)
    m64, c64 = _rows64(mean, dim), _rows64(cov, dim)
    k = _kernels()
    if kind == "kl":
        out_mean, out_cov, work, status, n_mean, n_cov, fallbacks, any_cov, rejected = k.forward_kl(
            m64, c64, om, oc, mu_a, mu_s, cov_a, cov_s, HALLEY_STEPS, GUARD_TOL)
    else:
        out_mean, out_cov, work, status, n_mean, n_cov, fallbacks, any_cov, rejected = k.forward_shrink(
            kind == "frob", m64, c64, om, oc, mu_a, mu_s, cov_a, cov_s)
    if status:
        if status == k.STATUS_OLD_MEAN:
            raise ValueError("old_mean: expected finite values [*B, d]")
        raise ValueError("old_cov: expected positive variances [*B, d]")
    iterations = unconverged = 0
    if any_cov and kind == "kl":
        iterations = HALLEY_STEPS
        if rejected:  # the rare states the guard rejects: the bracketing solver
            n = om.shape[0]
            rows = work[k.N_SAVE_KL * n * dim:].reshape(k.N_ROWS, n)
            idx = np.flatnonzero(rows[k.R_REJ])
            a = work[:k.N_SAVE_KL * n * dim].reshape(k.N_SAVE_KL, n, dim)[k.S_W][idx]
            eps = cov_a[idx] if cov_a.shape[0] else np.full(idx.shape, cov_s)
            s_slow, info = solve_interpolation(torch.from_numpy(a + 1.0), torch.from_numpy(eps),
                                               torch.from_numpy(rows[k.R_DC][idx]))
            more_mean, more_cov, more_fallbacks = k.kl_finish(
                idx, np.ascontiguousarray(s_slow.numpy()), c64, om, oc, out_mean, out_cov, work)
            n_mean, n_cov, fallbacks = n_mean + more_mean, n_cov + more_cov, fallbacks + more_fallbacks
            iterations, unconverged = iterations + info.iterations, info.unconverged
    f = _Forward()
    f.kind, f.dim, f.work = kind, dim, work
    f.mean_shape, f.cov_shape, f.mean_dtype, f.cov_dtype = mean.shape, cov.shape, mean.dtype, cov.dtype
    f.out_mean = _to_torch(out_mean, mean.dtype, mean.shape)
    f.out_cov = _to_torch(out_cov, cov.dtype, cov.shape)
    counts = dict(n_states=om.shape[0], mean_projected=n_mean, cov_projected=n_cov,
                  fallbacks=fallbacks, unconverged=unconverged, solver_iterations=iterations)
    if torch.is_grad_enabled() and (mean.requires_grad or cov.requires_grad):
        proj_mean_t, proj_cov_t = _Fused.apply(mean, cov, f)
    else:
        proj_mean_t, proj_cov_t = f.out_mean, f.out_cov
    f.out_mean = f.out_cov = None  # ctx -> f -> outputs -> ctx would be a reference cycle
    return proj_mean_t, proj_cov_t, counts


class _TRLoss(torch.autograd.Function):
    """``trust_region_loss`` for diagonal CPU batches: the value and its gradient arrays come
    precomputed from :func:`trust_region_loss_small`."""

    @staticmethod
    def forward(ctx, mean, cov, fwd):
        ctx.fwd = fwd
        return fwd.value

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        f = ctx.fwd
        g = float(grad)
        gm = _to_torch(f.grad_mean * g, f.mean_dtype, f.mean_shape) if ctx.needs_input_grad[0] else None
        gc = _to_torch(f.grad_cov * g, f.cov_dtype, f.cov_shape) if ctx.needs_input_grad[1] else None
        return gm, gc, None


def trust_region_loss_small(kind: str, mean: torch.Tensor, cov: torch.Tensor, proj_mean: torch.Tensor,
                            proj_cov: torch.Tensor) -> torch.Tensor:
    """``mean_s [d_mean + d_cov](pi_theta(s), stopgrad pi~(s))`` (diagonal, CPU), the formulas
    of ``distances`` with their gradients written out:
    mean ``c sum (mu - mu~)^2 / sigma~^2`` (c = 1/2 for KL, else 1), covariance KL
    ``0.5 sum (r - 1 - log r)`` (``r = sigma^2 / sigma~^2``), W2 ``sum (sigma - sigma~)^2 /
    sigma~^2``, Frobenius ``sum (sigma^2 - sigma~^2)^2``."""
    dim = mean.shape[-1]
    m64 = _np64(mean).reshape(-1, dim)
    c64 = _np64(cov).reshape(-1, dim)
    pm = _np64(proj_mean).reshape(-1, dim)
    pc = _np64(proj_cov).reshape(-1, dim)
    n = m64.shape[0]
    with np.errstate(all="ignore"):
        if not (pc.size == 0 or pc.min() > 0) or not np.isfinite(pc.sum()):
            raise ValueError("old_cov: expected positive variances [*B, d]")
        if not (c64.size == 0 or c64.min() > 0):
            raise ValueError("cov: expected positive variances [*B, d]")
        inv_pc = 1.0 / pc
        delta = m64 - pm
        md = delta * inv_pc
        coef = 0.5 if kind == "kl" else 1.0
        total = coef * np.einsum("ij,ij->", delta, md)
        grad_mean = (2.0 * coef / n) * md
        if kind == "kl":
            y = c64 * inv_pc - 1.0
            total += 0.5 * (y - np.log1p(y)).sum()
            grad_cov = (0.5 / n) * (inv_pc - 1.0 / c64)
        elif kind == "w2":
            std = np.sqrt(c64)
            ds = std - np.sqrt(pc)
            dsw = ds * inv_pc
            total += np.einsum("ij,ij->", ds, dsw)
            grad_cov = dsw / (n * std)
        else:
            dc = c64 - pc
            total += np.einsum("ij,ij->", dc, dc)
            grad_cov = (2.0 / n) * dc
        value = total / n if n else np.nan
    f = _Forward()
    f.mean_dtype, f.cov_dtype, f.mean_shape, f.cov_shape = mean.dtype, cov.dtype, mean.shape, cov.shape
    f.grad_mean, f.grad_cov = grad_mean, grad_cov
    f.value = torch.tensor(float(value), dtype=mean.dtype)
    if torch.is_grad_enabled() and (mean.requires_grad or cov.requires_grad):
        return _TRLoss.apply(mean, cov, f)
    return f.value


def warm_up() -> float:
    """Load (or, on a machine's first use, compile: about 20 s) every kernel of the diagonal
    path, so that no training step or test pays for it; returns the seconds it took.
    ``trust_region_layer.warm_up`` (``make warm``) calls it with ``_small_full``'s."""
    import time

    t0 = time.perf_counter()
    k = _kernels()
    g = torch.Generator().manual_seed(0)
    old_mean, old_cov = torch.zeros(4, 3, dtype=torch.float64), torch.ones(4, 3, dtype=torch.float64)
    for kind in ("kl", "w2", "frob"):
        mean = (old_mean + torch.randn(4, 3, generator=g, dtype=torch.float64)).requires_grad_()
        cov = (old_cov * torch.exp(torch.randn(4, 3, generator=g, dtype=torch.float64))).requires_grad_()
        proj_mean, proj_cov, _ = project_small(kind, mean, cov, old_mean, old_cov, 1e-3, 1e-3)
        (proj_mean.sum() + proj_cov.sum()).backward()
    # The guard's rejected states are rare: their kernel is compiled here, on no states.
    m = np.ones((1, 3))
    work = np.zeros(k.N_SAVE_KL * 3 + k.N_ROWS)
    k.kl_finish(np.zeros(0, dtype=np.int64), np.zeros(0), m, m, m, m.copy(), m.copy(), work)
    return time.perf_counter() - t0
