"""The diagonal projection layer on the CPU: one fused autograd Function in NumPy.

Written for small batches, where the general path's cost is fixed, not per state:
some sixty torch ops (a few microseconds each), a dozen host synchronisations and an autograd
graph of twenty nodes, about 0.7 ms for KL at 32 x 17 against a few microseconds of arithmetic.
Here the same maths (the same formulas, float64, the same masks, fallbacks and counters) runs on
NumPy views of the inputs (an op costs about 1 us, no host synchronisation, no graph), and mean
and covariance come out of one Function with the backward written out:

* mean, Frobenius (``x~ = (1 - k) x_o + k x``, ``k = sqrt(eps / d)``, ``d = c sum m (x - x_o)^2``
  with the metric ``m``): ``dL/dx = k g - k c (sum g (x - x_o)) m (x - x_o) / d``;
* W2: the same on the standard deviations, ``x = sigma``, ``Sigma~ = x~^2``;
* KL: ``kl_projection``'s implicit gradient of the solved dual.

States inside a bound get ``g`` (the output is the input there), fallback states 0.
The bracketing solver (torch) still takes the rare states the fast path's guard rejects.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from trpl_ros.learning.projections.kl_dual_solver import (_LOG_HALF, GUARD_TOL, HALLEY_STEPS,
                                                          solve_interpolation)

SMALL_MAX_ENTRIES = 1 << 17
"""Diagonal CPU batches of at most this many ``n d`` entries take this path whatever the thread
count (one thread, 4,096 x 17 forward + backward: 4.0 ms here against 5.9 ms for the torch path;
32 x 17: 0.22 against 0.7 ms)."""
ONE_THREAD_MAX_ENTRIES = 1 << 24
"""With one torch thread, up to this many (65,536 x 17, one thread: 85 ms against 128 ms); the
torch path may win beyond :data:`SMALL_MAX_ENTRIES` only by parallelising over threads."""

_DTYPES = (torch.float32, torch.float64)
_TINY = np.finfo(np.float64).tiny


def applies(mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor, old_cov: torch.Tensor,
            diag: bool) -> bool:
    return (diag and mean.dtype in _DTYPES and cov.dtype in _DTYPES and mean.device.type == "cpu" and cov.device.type == "cpu"
            and old_mean.device.type == "cpu" and old_cov.device.type == "cpu"
            and (mean.numel() <= SMALL_MAX_ENTRIES
                 or (mean.numel() <= ONE_THREAD_MAX_ENTRIES and torch.get_num_threads() == 1)))


def _np64(tensor: torch.Tensor) -> np.ndarray:
    tensor = tensor.detach()
    if tensor.dtype not in _DTYPES:
        tensor = tensor.to(torch.float64)
    array = tensor.numpy()
    return array if array.dtype == np.float64 else array.astype(np.float64)


def _bound(name: str, bound, batch_shape: torch.Size) -> np.ndarray | float:
    """``check_bound`` without the tensors: a float stays a float, a tensor becomes [n]."""
    if isinstance(bound, (float, int)) and not isinstance(bound, bool):
        if not (0.0 < float(bound) < float("inf")):
            raise ValueError(f"{name}: expected a finite bound > 0, got {bound!r}")
        return float(bound)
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
    return value.reshape(-1)


def _shrink(dist: np.ndarray, bound) -> tuple[np.ndarray, np.ndarray]:
    """``shrink_factor``: ``k = sqrt(eps / dist)`` where ``dist > eps`` (else exactly 1:
    ``sqrt(eps / eps)``), and the mask."""
    mask = dist > bound
    return np.sqrt(bound / np.where(mask, dist, bound)), mask


def _solve_kl(a: np.ndarray, bound, kl_full: np.ndarray, active: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """``solve_dual`` for ``a [n, d]``: ``s* [n]`` (1 where not ``active``), ``1 / t`` there
    [n, d], iterations and unconverged states (those of the bracketing fallback). Every row is iterated (no gathers:
    at these sizes an op costs the same for all rows or a few); inactive ones are discarded."""
    log_eps = np.log(bound)
    sum_a2 = np.maximum(np.einsum("ij,ij->i", a, a), _TINY)
    lo = np.minimum(0.5 * (log_eps - np.log(sum_a2)), _LOG_HALF)
    c2 = 0.25 * sum_a2
    eps_beta = bound * (c2 / np.maximum(kl_full, _TINY) - 1.0)
    s0 = (eps_beta + np.sqrt(eps_beta * eps_beta + 4.0 * c2 * bound)) / (2.0 * c2)
    v = np.maximum(np.minimum(np.log(s0), 0.0), lo)
    for _ in range(HALLEY_STEPS):
        x = a * np.exp(v)[:, None]
        inv_t = 1.0 / (1.0 + x)
        u = x * inv_t
        terms = np.log1p(x)
        terms -= u
        kl = np.maximum(0.5 * terms.sum(-1), _TINY)
        u *= u
        g1 = 0.5 * u.sum(-1) / kl
        newton = (np.log(kl) - log_eps) / g1
        # Halley: divide the Newton step by 1 - F F'' / (2 F'^2), never by less than 1/2.
        shrink = np.maximum(1.0 - 0.5 * newton * (np.einsum("ij,ij->i", u, inv_t) / kl - g1 * g1) / g1,
                            0.5)
        v = np.minimum(np.maximum(v - newton / shrink, lo), 0.0)
    s = np.where(active, np.exp(v), 1.0)
    x = a * s[:, None]
    inv_t = 1.0 / (1.0 + x)
    terms = np.log1p(x)
    terms -= x * inv_t
    kl = 0.5 * terms.sum(-1)
    rejected = active & ~(np.abs(np.log(np.maximum(kl, _TINY)) - log_eps) <= GUARD_TOL)
    if not rejected.any():
        return s, inv_t, HALLEY_STEPS, 0
    idx = np.flatnonzero(rejected)
    bound_t = torch.from_numpy(np.broadcast_to(bound, s.shape)[idx].copy())
    s_slow, info = solve_interpolation(torch.from_numpy(a[idx] + 1.0), bound_t,
                                       torch.from_numpy(kl_full[idx]))
    s[idx] = s_slow.numpy()
    return s, 1.0 / (1.0 + a * s[:, None]), HALLEY_STEPS + info.iterations, info.unconverged


def _shrink_backward(g, k, mask, delta, metric_delta, coef, dist):
    """``dL/dx`` of ``x~ = (1 - k) x_o + k x``, ``k = sqrt(eps / (coef sum delta metric_delta))``
    where ``mask``; exactly ``g`` elsewhere (there ``k = 1`` and the second term is 0)."""
    inner = np.where(mask, np.einsum("ij,ij->i", g, delta) * k * coef / dist, 0.0)
    return k[:, None] * g - inner[:, None] * metric_delta


def _to_torch(array: np.ndarray, dtype: torch.dtype, shape: torch.Size) -> torch.Tensor:
    out = torch.from_numpy(array)
    out = out if out.dtype == dtype else out.to(dtype)
    return out if out.shape == shape else out.reshape(shape)


class _Fused(torch.autograd.Function):
    """Outputs precomputed by :func:`project_small` (passed in ``fwd``); backward from its
    saved NumPy arrays."""

    @staticmethod
    def forward(ctx, mean, cov, fwd):
        ctx.fwd = fwd
        return fwd.out_mean, fwd.out_cov

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_mean, grad_cov):
        f = ctx.fwd
        gm = gc = None
        with np.errstate(all="ignore"):
            if ctx.needs_input_grad[0] and grad_mean is not None:
                g = _np64(grad_mean.reshape(-1, f.dim))
                out = _shrink_backward(g, f.k_mu, f.mask_mu, f.delta_mu, f.md_mu, f.coef_mu, f.dist_mu)
                if f.drop is not None:
                    out[f.drop] = 0.0
                gm = _to_torch(out, f.mean_dtype, f.mean_shape)
            if ctx.needs_input_grad[1] and grad_cov is not None:
                g = _np64(grad_cov.reshape(-1, f.dim))
                m = f.mask_cov
                if f.kind == "frob":
                    out = _shrink_backward(g, f.k_cov, m, f.delta_cov, f.delta_cov, 1.0, f.dist_cov)
                elif f.kind == "w2":
                    out = _shrink_backward(2.0 * f.proj_std * g, f.k_cov, m, f.delta_cov, f.md_cov,
                                           1.0, f.dist_cov)
                    out = np.where(m[:, None], out * (0.5 / f.std), g)
                elif not f.any_cov:
                    out = g.copy()  # g may view an expanded (stride 0) gradient
                else:
                    gp = g * f.proj_cov
                    c = np.where(f.mask_cov, np.einsum("ij,ij->i", gp, f.w) / f.sum_w2, 0.0)
                    gp -= f.w * c[:, None]
                    gp *= f.s[:, None]
                    out = np.where(m[:, None], (f.proj_cov / f.cov64 / f.cov64) * gp, g)
                if f.drop is not None:
                    out[f.drop] = 0.0
                gc = _to_torch(out, f.cov_dtype, f.cov_shape)
        return gm, gc, None


class _Forward:
    """What the forward computed and the backward needs (plain attributes)."""


def project_small(kind: str, mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor,
                  old_cov: torch.Tensor, mean_bound, cov_bound):
    """``project_with_stats`` for diagonal CPU batches; the same results, checks and counters.
    Returns ``(proj_mean, proj_cov, counts)`` with ``counts`` the ProjectionStats fields."""
    batch_shape, dim = mean.shape[:-1], mean.shape[-1]
    eps_mu = _bound("mean_bound", mean_bound, batch_shape)
    eps_cov = _bound("cov_bound", cov_bound, batch_shape)
    om = _np64(old_mean).reshape(-1, dim)
    oc = _np64(old_cov).reshape(-1, dim)
    m64 = _np64(mean).reshape(-1, dim)
    c64 = _np64(cov).reshape(-1, dim)
    f = _Forward()
    f.kind, f.dim = kind, dim
    f.mean_shape, f.cov_shape, f.mean_dtype, f.cov_dtype = mean.shape, cov.shape, mean.dtype, cov.dtype
    usable = None  # all usable
    with np.errstate(all="ignore"):
        # One check for the common case (everything finite, every variance positive) ...
        all_good = oc.size == 0 or (np.isfinite(om.sum() + oc.sum() + m64.sum() + c64.sum())
                                    and min(oc.min(), c64.min()) > 0)
        if not all_good:  # ... then which one failed
            if not np.isfinite(om.sum()):
                raise ValueError("old_mean: expected finite values [*B, d]")
            if not (oc.min() > 0) or not np.isfinite(oc.sum()):
                raise ValueError("old_cov: expected positive variances [*B, d]")
            usable = np.isfinite(m64.sum(-1) + c64.sum(-1)) & (c64.min(-1, initial=np.inf) > 0)
            # Compute on the old values there: forward and backward stay finite.
            m64 = np.where(usable[:, None], m64, om)
            c64 = np.where(usable[:, None], c64, oc)

        # Mean (all kinds): Mahalanobis under the old variances, times 0.5 for the KL.
        # Inside the bound k = 1 exactly, so (1 - k) x_o + k x is x itself, bit for bit.
        coef = 0.5 if kind == "kl" else 1.0
        inv_oc = 1.0 / oc
        delta = m64 - om
        md = delta * inv_oc
        dist_mu = coef * np.einsum("ij,ij->i", delta, md)
        k_mu, mask_mu = _shrink(dist_mu, eps_mu)
        proj_mean = (1.0 - k_mu)[:, None] * om + k_mu[:, None] * m64
        f.k_mu, f.mask_mu, f.delta_mu, f.md_mu, f.coef_mu, f.dist_mu = (k_mu, mask_mu, delta, md,
                                                                        coef, dist_mu)
        iterations = unconverged = 0
        if kind == "frob":
            dc = c64 - oc
            dist = np.einsum("ij,ij->i", dc, dc)
            k_cov, mask_cov = _shrink(dist, eps_cov)
            proj_cov = (1.0 - k_cov)[:, None] * oc + k_cov[:, None] * c64
            f.k_cov, f.delta_cov, f.dist_cov = k_cov, dc, dist
        elif kind == "w2":
            std, old_std = np.sqrt(c64), np.sqrt(oc)
            ds = std - old_std
            md_cov = ds * inv_oc
            dist = np.einsum("ij,ij->i", ds, md_cov)
            k_cov, mask_cov = _shrink(dist, eps_cov)
            proj_std = (1.0 - k_cov)[:, None] * old_std + k_cov[:, None] * std
            proj_cov = np.where(mask_cov[:, None], proj_std * proj_std, c64)
            f.k_cov, f.delta_cov, f.dist_cov, f.md_cov = k_cov, ds, dist, md_cov
            f.std, f.proj_std = std, proj_std
        else:
            rho = c64 / oc
            y = rho - 1.0
            terms = np.log1p(y)
            terms -= y
            dist = -0.5 * terms.sum(-1)
            mask_cov = dist > eps_cov
            if mask_cov.any():
                a = -(y / rho)  # 1/rho - 1 without the cancellation of 1/rho near 1
                s, inv_t, iterations, unconverged = _solve_kl(a, eps_cov, dist, mask_cov)
                proj_cov = np.where(mask_cov[:, None], oc * inv_t, c64)
                w = a * inv_t
                f.s, f.w, f.sum_w2 = s, w, np.maximum(np.einsum("ij,ij->i", w, w), _TINY)
                # Saved for the backward: copies, so that an in-place change of the input or of the
                # output (which would be a view of proj_cov) cannot alter the gradient.
                f.proj_cov, f.cov64 = proj_cov.copy(), c64.copy()
            else:
                proj_cov = c64
        f.mask_cov, f.any_cov = mask_cov, bool(mask_cov.any())
        keep = usable
        if not np.isfinite(proj_mean.sum() + proj_cov.sum()):
            finite = np.isfinite(proj_mean.sum(-1) + proj_cov.sum(-1))
            keep = finite if keep is None else keep & finite
        f.drop = None if keep is None or keep.all() else ~keep
    out_mean = proj_mean.astype(m64.dtype if mean.dtype == torch.float64 else np.float32, copy=False)
    out_cov = proj_cov.astype(c64.dtype if cov.dtype == torch.float64 else np.float32, copy=False)
    if f.drop is not None:  # fallbacks: the old distribution, in the new one's dtype
        out_mean = np.where(keep[:, None], out_mean, om.astype(out_mean.dtype))
        out_cov = np.where(keep[:, None], out_cov, oc.astype(out_cov.dtype))
    f.out_mean = _to_torch(out_mean, mean.dtype, mean.shape)
    f.out_cov = _to_torch(out_cov, cov.dtype, cov.shape)
    n = mask_mu.shape[0]
    if f.drop is None:
        counts = dict(n_states=n, mean_projected=int(np.count_nonzero(mask_mu)),
                      cov_projected=int(np.count_nonzero(mask_cov)), fallbacks=0,
                      unconverged=unconverged, solver_iterations=iterations)
    else:
        counts = dict(n_states=n, mean_projected=int(np.count_nonzero(mask_mu & keep)),
                      cov_projected=int(np.count_nonzero(mask_cov & keep)),
                      fallbacks=int(np.count_nonzero(f.drop)),
                      unconverged=unconverged, solver_iterations=iterations)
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
