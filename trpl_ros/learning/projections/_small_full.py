"""The full-covariance KL and Frobenius projection layers on the CPU: one fused autograd Function
over the compiled per-state loops of :mod:`_full_kernels` (issue 17).

The torch path's cost at small batches is fixed, not per state: some eighty torch ops, a LAPACK
call per matrix for each Cholesky and ``eigvalsh``, host synchronisations and an autograd
graph of some thirty nodes (KL at 32 x 17, forward + backward, one thread, on the loaded
2-core machine: 3.0 ms median, about 1.1 ms here; docs/projections.md, session 11).
Here the same maths (float64, the same masks, fallbacks and counters) runs in one forward and
one backward kernel call on NumPy views of the inputs, with mean and covariance from one
Function and the backward written out (``_full_kernels`` gives the formulas). States inside a
bound cost a Cholesky factor and the divergence only; states whose whitened covariance has a
condition number above 1e8, or whose dual the guard rejects, are completed by the torch path's
own ``kl_projection._full_value`` (SVD, bracketing solver). W2 stays on the torch path.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from trpl_ros.learning.projections._small_diag import _bound, _rows64, _to_torch
from trpl_ros.learning.projections.kl_dual_solver import GUARD_TOL, HALLEY_STEPS

KINDS = ("kl", "frob")
SMALL_MAX_ENTRIES = 1 << 17
"""Full CPU batches of at most this many ``n d^2`` entries (453 x 17 x 17) take this path
whatever the thread count; with one torch thread up to :data:`ONE_THREAD_MAX_ENTRIES`."""
ONE_THREAD_MAX_ENTRIES = 1 << 24
_DTYPES = (torch.float32, torch.float64)


def applies(kind: str, mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor,
            old_cov: torch.Tensor, diag: bool) -> bool:
    return (not diag and kind in KINDS and mean.dtype in _DTYPES and cov.dtype in _DTYPES
            and old_cov.dtype in _DTYPES and old_mean.dtype in _DTYPES
            and mean.is_cpu and cov.is_cpu and old_mean.is_cpu and old_cov.is_cpu
            and (cov.numel() <= SMALL_MAX_ENTRIES
                 or (cov.numel() <= ONE_THREAD_MAX_ENTRIES and torch.get_num_threads() == 1)))


def _mats64(tensor: torch.Tensor, dim: int) -> np.ndarray:
    """A C-contiguous float64 ``[n, d, d]`` array of ``tensor`` (a view where it is one)."""
    if tensor.dtype != torch.float64:
        tensor = tensor.to(torch.float64)
    array = tensor.detach().numpy()
    if array.ndim != 3:
        array = array.reshape(-1, dim, dim)
    return array if array.flags.c_contiguous else np.ascontiguousarray(array)


_KERNELS = None


def _kernels():
    """The compiled kernels, imported (numba and, once per machine, compiled) on first use."""
    global _KERNELS
    if _KERNELS is None:
        from trpl_ros.learning.projections import _full_kernels
        _KERNELS = _full_kernels
    return _KERNELS


class _Forward:
    """What the forward computed and the backward needs (plain attributes)."""


class _Fused(torch.autograd.Function):
    """Outputs precomputed by :func:`project_small_full`; the backward is one kernel call."""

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
        d = f.dim
        want_mean = ctx.needs_input_grad[0] and grad_mean is not None
        want_cov = ctx.needs_input_grad[1] and grad_cov is not None
        gm, gc = _KERNELS.backward(f.kind == "kl",
                                   _rows64(grad_mean, d) if want_mean else np.empty((0, d)),
                                   _mats64(grad_cov, d) if want_cov else np.empty((0, d, d)),
                                   f.msave, f.csave, f.rows)
        return (_to_torch(gm, f.mean_dtype, f.mean_shape) if want_mean else None,
                _to_torch(gc, f.cov_dtype, f.cov_shape) if want_cov else None, None)

    _backward_once = staticmethod(once_differentiable(_backward.__func__))


def _complete_flagged(k, rows, csave, cov_a, cov_s, om, oc, out_mean, out_cov):
    """The rare states the kernel flagged (ill-conditioned, or rejected by the guard): their
    value by the torch path's ``_full_value``, their backward data by ``kl_complete``."""
    from trpl_ros.learning.projections.kl_projection import _full_value

    idx = np.flatnonzero(rows[k.R_FLAG])
    eps = cov_a[idx] if cov_a.shape[0] else np.full(idx.shape, cov_s)
    with torch.no_grad():
        proj, _, _, info, s = _full_value(torch.from_numpy(csave[k.C_LO][idx]), torch.from_numpy(eps),
                                          torch.from_numpy(csave[k.C_L][idx]))
    counts = k.kl_complete(idx, np.ascontiguousarray(s.numpy()), np.ascontiguousarray(proj.numpy()),
                           om, oc, out_mean, out_cov, csave, rows)
    return counts, info


def project_small_full(kind: str, mean: torch.Tensor, cov: torch.Tensor, old_mean: torch.Tensor,
                       old_cov: torch.Tensor, mean_bound, cov_bound):
    """``project_with_stats`` for full-covariance KL and Frobenius CPU batches; the same results,
    checks and counters. Returns ``(proj_mean, proj_cov, counts)``, ``counts`` the
    ProjectionStats fields.

    Shapes: ``mean, old_mean [*B, d]``, ``cov, old_cov [*B, d, d]``; bounds floats or tensors
    broadcastable to ``[*B]``."""
    dim = mean.shape[-1]
    batch_shape = mean.shape[:-1]
    mu_a, mu_s = _bound("mean_bound", mean_bound, batch_shape)
    cov_a, cov_s = _bound("cov_bound", cov_bound, batch_shape)
    om, oc = _rows64(old_mean, dim), _mats64(old_cov, dim)
    m64, c64 = _rows64(mean, dim), _mats64(cov, dim)
    k = _kernels()
    (out_mean, out_cov, msave, csave, rows, status, n_mean, n_cov, fallbacks, any_cov,
     flagged) = k.forward(kind == "kl", m64, c64, om, oc, mu_a, mu_s, cov_a, cov_s, HALLEY_STEPS,
                          GUARD_TOL)
    if status == k.STATUS_OLD_MEAN:
        raise ValueError("old_mean: expected finite values [*B, d]")
    if status:
        raise ValueError(f"old_cov: expected SPD matrices [*B, d, d]; {status} are not "
                         "(Cholesky failed)")
    iterations = unconverged = 0
    if any_cov and kind == "kl":
        iterations = HALLEY_STEPS
        if flagged:
            (more_mean, more_cov, more_fallbacks), info = _complete_flagged(
                k, rows, csave, cov_a, cov_s, om, oc, out_mean, out_cov)
            n_mean, n_cov, fallbacks = n_mean + more_mean, n_cov + more_cov, fallbacks + more_fallbacks
            iterations, unconverged = max(iterations, info.iterations), info.unconverged
    f = _Forward()
    f.kind, f.dim, f.msave, f.csave, f.rows = kind, dim, msave, csave, rows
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


def warm_up() -> None:
    """Load (on a machine's first use: compile) every kernel of this path, flagged-state
    completion included; ``trust_region_layer.warm_up`` (``make warm``) calls it."""
    k = _kernels()
    g = torch.Generator().manual_seed(0)
    f64 = torch.float64
    old_mean = torch.zeros(4, 3, dtype=f64)
    old_cov = torch.eye(3, dtype=f64).expand(4, 3, 3).clone()
    for kind in KINDS:
        factor = torch.eye(3, dtype=f64) + 0.3 * torch.randn(4, 3, 3, generator=g, dtype=f64)
        mean = (old_mean + torch.randn(4, 3, generator=g, dtype=f64)).requires_grad_()
        cov = (factor @ factor.mT).requires_grad_()
        proj_mean, proj_cov, _ = project_small_full(kind, mean, cov, old_mean, old_cov, 1e-3, 1e-3)
        (proj_mean.sum() + proj_cov.sum()).backward()
    m = np.zeros((1, 3))
    c = np.zeros((1, 3, 3))
    rows = np.zeros((k.N_ROWS, 1))
    csave = np.zeros((k.N_CSAVE_KL, 1, 3, 3))
    k.kl_complete(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 3, 3)), m, c, m.copy(),
                  c.copy(), csave, rows)
