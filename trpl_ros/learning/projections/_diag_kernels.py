"""The compiled per-state loops of :mod:`_small_diag` (numba ``@njit``, float64, IEEE semantics:
no ``fastmath``, no ``parallel``, so no threads of numba's own).

A forward kernel for the closed forms (Frobenius, W2), one for KL and one backward kernel
compute, state by state in one pass, exactly the formulas of the NumPy formulation they
replace: the same operations in the same order, only the per-state sums are taken left to
right instead of NumPy's pairwise order (a difference at rounding level). The input checks are
that formulation's too: ``old_mean`` finite (its sum), ``old_cov`` finite and > 0, a new state
usable where ``sum mean + sum cov`` is finite and every variance > 0.
A call of the whole projection is then a handful of Python-level operations instead of about
a hundred NumPy calls.

Layout. Inputs are C-contiguous float64 ``[n, d]`` arrays (one compiled specialisation each).
A bound is passed as ``(array, scalar)``: an ``[n]`` array, or an empty one and the scalar.
The forward returns ``(out_mean, out_cov, work, status, mean projected, cov projected,
fallbacks, any cov projected, rejected)``: the outputs (float64; fallback states carry the old
distribution), ``work``, one flat array of ``save [S, n, d]`` and ``rows [R, n]``, what the
backward needs (fresh, never a view of an input or output: an in-place change of either cannot
alter the gradient), the input checks' status and the counters.

KL: a state the guard rejects is flagged ``R_REJ`` with its ``a`` in the ``S_W`` slot and
left for the torch bracketing solver; :func:`kl_finish` then completes it from that ``s``.
Compiled once per machine (``cache=True``: ``__pycache__`` next to this file).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TINY = float(np.finfo(np.float64).tiny)
LOG_HALF = math.log(0.5)

# rows [R, n]
R_KMU, R_DMU, R_MMU, R_KEEP, R_KC, R_DC, R_MC, R_SW2, R_REJ = range(9)
N_ROWS = 9
# save [S, n, d]: the mean part, then the kind's covariance part
S_DELTA, S_INV = 0, 1  # mu - mu_o, 1 / Sigma_o (the metric m = S_DELTA * S_INV is recomputed)
S_DC = 2  # frob: Sigma - Sigma_o
S_STD, S_OSTD = 2, 3  # w2: sigma, sigma_o (sigma - sigma_o and sigma~ are recomputed)
S_PC, S_W, S_FAC = 2, 3, 4  # kl: Sigma~, w = a / t, Sigma~ / Sigma / Sigma
N_SAVE_FROB, N_SAVE_W2, N_SAVE_KL = 3, 4, 5
KIND_KL, KIND_W2, KIND_FROB = 0, 1, 2
STATUS_OLD_MEAN, STATUS_OLD_COV = 1, 2

# error_model='numpy': a division by zero gives inf or NaN as in NumPy (numba's default raises).
_jit = njit(cache=True, error_model="numpy")


@_jit
def _eps(arr, scalar, i):
    return arr[i] if arr.shape[0] > 0 else scalar


@_jit
def _prepass(i, m, c, om, oc):
    """Row ``i``: ``(usable, sum om, old_cov bad)`` as ``project_small``'s checks: the new
    state is usable where ``sum m + sum c`` is finite and every variance > 0."""
    d = m.shape[1]
    sm = 0.0
    sc = 0.0
    so = 0.0
    cmin = np.inf
    oc_bad = False
    for j in range(d):
        sm += m[i, j]
        sc += c[i, j]
        so += om[i, j]
        cmin = min(cmin, c[i, j])
        if not (oc[i, j] > 0.0 and oc[i, j] < np.inf):
            oc_bad = True
    return np.isfinite(sm + sc) and cmin > 0.0, so, oc_bad


@_jit
def _mean_row(i, m, om, oc, coef, eps, out_mean, save, rows):
    """The mean part of row ``i``: Mahalanobis under the old variances (times ``coef``),
    ``k = sqrt(eps / dist)`` where ``dist > eps`` (else exactly 1) and
    ``(1 - k) x_o + k x``; returns the row sum of the output."""
    d = m.shape[1]
    dist = 0.0
    for j in range(d):
        delta = m[i, j] - om[i, j]
        inv = 1.0 / oc[i, j]
        save[S_DELTA, i, j] = delta
        save[S_INV, i, j] = inv
        dist += delta * (delta * inv)
    dist = coef * dist
    mask = dist > eps
    k = math.sqrt(eps / (dist if mask else eps))
    total = 0.0
    for j in range(d):
        value = (1.0 - k) * om[i, j] + k * m[i, j]
        out_mean[i, j] = value
        total += value
    rows[R_KMU, i] = k
    rows[R_DMU, i] = dist
    rows[R_MMU, i] = 1.0 if mask else 0.0
    return total


@_jit
def _drop_row(i, om, oc, out_mean, out_cov, rows):
    """A fallback state: the old distribution, zero gradient."""
    for j in range(om.shape[1]):
        out_mean[i, j] = om[i, j]
        out_cov[i, j] = oc[i, j]
    rows[R_KEEP, i] = 0.0


@_jit
def _unusable_row(i, om, oc, out_mean, out_cov, rows):
    rows[R_KMU, i] = 1.0
    rows[R_DMU, i] = 0.0
    rows[R_MMU, i] = 0.0
    rows[R_KC, i] = 1.0
    rows[R_DC, i] = 0.0
    rows[R_MC, i] = 0.0
    rows[R_SW2, i] = 1.0
    rows[R_REJ, i] = 0.0
    _drop_row(i, om, oc, out_mean, out_cov, rows)


@_jit
def _alloc(n_save, m):
    """The outputs and the work array ``[save [n_save, n, d] | rows [N_ROWS, n]]`` (one array:
    each array returned to Python costs a microsecond)."""
    n, d = m.shape
    work = np.empty(n_save * n * d + N_ROWS * n)
    return (np.empty((n, d)), np.empty((n, d)), work) + _views(work, n_save, n, d)


@_jit
def _views(work, n_save, n, d):
    size = n_save * n * d
    return work[:size].reshape((n_save, n, d)), work[size:].reshape((N_ROWS, n))


@_jit
def _finish_counts(om_total, oc_bad, rows):
    """``(status, mean projected, cov projected, fallbacks, any cov projected, rejected)``:
    the checks' status, then the counters over the kept states."""
    status = 0
    if not np.isfinite(om_total):
        status = STATUS_OLD_MEAN
    elif oc_bad:
        status = STATUS_OLD_COV
    n_mean = n_cov = fallbacks = any_cov = rejected = 0
    for i in range(rows.shape[1]):
        if rows[R_MC, i] != 0.0:
            any_cov = 1
        if rows[R_REJ, i] != 0.0:
            rejected += 1  # counted by kl_finish
        elif rows[R_KEEP, i] != 0.0:
            if rows[R_MMU, i] != 0.0:
                n_mean += 1
            if rows[R_MC, i] != 0.0:
                n_cov += 1
        else:
            fallbacks += 1
    return status, n_mean, n_cov, fallbacks, any_cov, rejected


@_jit
def forward_shrink(frob, m, c, om, oc, mu_a, mu_s, cov_a, cov_s):
    """Frobenius (``frob``) or W2: the closed-form interpolation of the covariance (W2: of the
    standard deviations, ``Sigma~ = sigma~^2``) and the mean part."""
    out_mean, out_cov, work, save, rows = _alloc(N_SAVE_FROB if frob else N_SAVE_W2, m)
    n, d = m.shape
    om_total = 0.0
    oc_bad = False
    for i in range(n):
        usable, so, bad = _prepass(i, m, c, om, oc)
        om_total += so
        oc_bad = oc_bad or bad
        if not usable:
            _unusable_row(i, om, oc, out_mean, out_cov, rows)
            continue
        total = _mean_row(i, m, om, oc, 1.0, _eps(mu_a, mu_s, i), out_mean, save, rows)
        eps = _eps(cov_a, cov_s, i)
        dist = 0.0
        if frob:
            for j in range(d):
                dc = c[i, j] - oc[i, j]
                save[S_DC, i, j] = dc
                dist += dc * dc
        else:
            for j in range(d):
                std = math.sqrt(c[i, j])
                old_std = math.sqrt(oc[i, j])
                ds = std - old_std
                save[S_STD, i, j] = std
                save[S_OSTD, i, j] = old_std
                dist += ds * (ds * save[S_INV, i, j])
        mask = dist > eps
        k = math.sqrt(eps / (dist if mask else eps))
        if frob:
            for j in range(d):
                value = (1.0 - k) * oc[i, j] + k * c[i, j]
                out_cov[i, j] = value
                total += value
        else:
            for j in range(d):
                proj_std = (1.0 - k) * save[S_OSTD, i, j] + k * save[S_STD, i, j]
                value = proj_std * proj_std if mask else c[i, j]
                out_cov[i, j] = value
                total += value
        rows[R_KC, i] = k
        rows[R_DC, i] = dist
        rows[R_MC, i] = 1.0 if mask else 0.0
        rows[R_SW2, i] = 1.0
        rows[R_REJ, i] = 0.0
        if np.isfinite(total):
            rows[R_KEEP, i] = 1.0
        else:
            _drop_row(i, om, oc, out_mean, out_cov, rows)
    return (out_mean, out_cov, work) + _finish_counts(om_total, oc_bad, rows)


@_jit
def _kl_complete(i, s, c, oc, a, out_cov, save, rows):
    """Row ``i`` of the KL projection at ``s``: ``Sigma~ = Sigma_o / t``, ``w = a / t``,
    ``sum w^2`` and the backward's ``Sigma~ / Sigma / Sigma``; returns the row sum of
    ``Sigma~``. ``a`` may be ``save[S_W, i]`` itself (read before written)."""
    d = c.shape[1]
    total = 0.0
    sum_w2 = 0.0
    for j in range(d):
        aj = a[j]
        inv_t = 1.0 / (1.0 + aj * s)
        pc = oc[i, j] * inv_t
        w = aj * inv_t
        out_cov[i, j] = pc
        save[S_PC, i, j] = pc
        save[S_W, i, j] = w
        save[S_FAC, i, j] = pc / c[i, j] / c[i, j]
        sum_w2 += w * w
        total += pc
    rows[R_KC, i] = s
    rows[R_SW2, i] = max(sum_w2, TINY)
    return total


@_jit
def solve_dual_row(a, eps, dist, sum_a2, halley_steps, guard_tol):
    """One state's dual ``s*`` (``KL(s) = 0.5 sum psi(1 + s a_j) = eps``) by
    ``kl_dual_solver``'s first guess, ``halley_steps`` Halley steps in ``v = log s`` and the
    guard ``|log KL(s) - log eps| <= guard_tol``; ``dist`` is ``KL(1)``, ``sum_a2`` is
    ``sum a^2``. Returns ``(s, accepted)``; a rejected state goes to the bracketing solver."""
    d = a.shape[0]
    log_eps = math.log(eps)
    sum_a2 = np.maximum(sum_a2, TINY)
    lo = np.minimum(0.5 * (log_eps - math.log(sum_a2)), LOG_HALF)
    c2 = 0.25 * sum_a2
    eps_beta = eps * (c2 / np.maximum(dist, TINY) - 1.0)
    s0 = (eps_beta + math.sqrt(eps_beta * eps_beta + 4.0 * c2 * eps)) / (2.0 * c2)
    v = np.maximum(np.minimum(np.log(s0), 0.0), lo)
    for _ in range(halley_steps):
        sv = math.exp(v)
        sum_terms = 0.0
        sum_u2 = 0.0
        sum_u2t = 0.0
        for j in range(d):
            x = a[j] * sv
            inv_t = 1.0 / (1.0 + x)
            u = x * inv_t
            sum_terms += math.log1p(x) - u
            u2 = u * u
            sum_u2 += u2
            sum_u2t += u2 * inv_t
        kl = np.maximum(0.5 * sum_terms, TINY)
        g1 = 0.5 * sum_u2 / kl
        newton = (math.log(kl) - log_eps) / g1
        # Halley: divide the Newton step by 1 - F F'' / (2 F'^2), never by less than 1/2.
        shrink = np.maximum(1.0 - 0.5 * newton * (sum_u2t / kl - g1 * g1) / g1, 0.5)
        v = np.minimum(np.maximum(v - newton / shrink, lo), 0.0)
    s = math.exp(v)
    sum_terms = 0.0
    for j in range(d):
        x = a[j] * s
        sum_terms += math.log1p(x) - x * (1.0 / (1.0 + x))
    kl = 0.5 * sum_terms
    return s, abs(np.log(np.maximum(kl, TINY)) - log_eps) <= guard_tol  # NaN: rejected


@_jit
def forward_kl(m, c, om, oc, mu_a, mu_s, cov_a, cov_s, halley_steps, guard_tol):
    """KL: the covariance part ``0.5 sum (rho - 1 - log rho)``, ``rho = Sigma / Sigma_o``, and
    where it exceeds the bound the dual ``s*`` (``Sigma~ = Sigma_o / (1 + s* a)``,
    ``a = 1 / rho - 1``) by ``kl_dual_solver``'s first guess, ``halley_steps`` Halley steps in
    ``v = log s`` and the guard ``|log KL(s) - log eps| <= guard_tol``."""
    out_mean, out_cov, work, save, rows = _alloc(N_SAVE_KL, m)
    n, d = m.shape
    a = np.empty(d)
    om_total = 0.0
    oc_bad = False
    for i in range(n):
        usable, so, bad = _prepass(i, m, c, om, oc)
        om_total += so
        oc_bad = oc_bad or bad
        if not usable:
            _unusable_row(i, om, oc, out_mean, out_cov, rows)
            continue
        total = _mean_row(i, m, om, oc, 0.5, _eps(mu_a, mu_s, i), out_mean, save, rows)
        eps = _eps(cov_a, cov_s, i)
        terms = 0.0
        sum_a2 = 0.0
        for j in range(d):
            rho = c[i, j] / oc[i, j]
            y = rho - 1.0
            terms += math.log1p(y) - y
            aj = -(y / rho)  # 1/rho - 1 without the cancellation of 1/rho near 1
            a[j] = aj
            sum_a2 += aj * aj
        dist = -0.5 * terms
        mask = dist > eps
        rows[R_DC, i] = dist
        rows[R_MC, i] = 1.0 if mask else 0.0
        rows[R_REJ, i] = 0.0
        if not mask:
            for j in range(d):
                out_cov[i, j] = c[i, j]
                total += c[i, j]
            rows[R_KC, i] = 1.0
            rows[R_SW2, i] = 1.0
        else:
            s, accepted = solve_dual_row(a, eps, dist, sum_a2, halley_steps, guard_tol)
            if not accepted:
                rows[R_REJ, i] = 1.0
                rows[R_KEEP, i] = 1.0
                for j in range(d):
                    save[S_W, i, j] = a[j]
                continue
            total += _kl_complete(i, s, c, oc, a, out_cov, save, rows)
        if np.isfinite(total):
            rows[R_KEEP, i] = 1.0
        else:
            _drop_row(i, om, oc, out_mean, out_cov, rows)
    return (out_mean, out_cov, work) + _finish_counts(om_total, oc_bad, rows)


@_jit
def kl_finish(idx, s, c, om, oc, out_mean, out_cov, work):
    """Complete the rejected rows ``idx`` at the bracketing solver's ``s``; returns their
    ``(mean projected, cov projected, fallbacks)``."""
    n, d = c.shape
    save, rows = _views(work, N_SAVE_KL, n, d)
    n_mean = n_cov = fallbacks = 0
    for r in range(idx.shape[0]):
        i = idx[r]
        total = _kl_complete(i, s[r], c, oc, save[S_W, i], out_cov, save, rows)
        for j in range(d):
            total += out_mean[i, j]
        rows[R_REJ, i] = 0.0
        if np.isfinite(total):
            rows[R_KEEP, i] = 1.0
            n_cov += 1
            if rows[R_MMU, i] != 0.0:
                n_mean += 1
        else:
            _drop_row(i, om, oc, out_mean, out_cov, rows)
            fallbacks += 1
    return n_mean, n_cov, fallbacks


@_jit
def _backward_mean(g, save, rows, coef, out):
    """``dL/dx`` of ``x~ = (1 - k) x_o + k x``, ``k = sqrt(eps / dist)``,
    ``dist = coef sum delta m delta`` (``m = 1 / Sigma_o``): ``k g - k coef <g, delta> m delta
    / dist`` where projected; ``k g - 0 m delta`` elsewhere (there ``k = 1``)."""
    n, d = g.shape
    delta, inv = save[S_DELTA], save[S_INV]
    for i in range(n):
        if rows[R_KEEP, i] == 0.0:
            out[i, :] = 0.0
            continue
        k = rows[R_KMU, i]
        inner = 0.0
        if rows[R_MMU, i] != 0.0:
            for j in range(d):
                inner += g[i, j] * delta[i, j]
            inner = inner * k * coef / rows[R_DMU, i]
        for j in range(d):
            out[i, j] = k * g[i, j] - inner * (delta[i, j] * inv[i, j])


@_jit
def _backward_frob(g, save, rows, out):
    """The same on ``Sigma`` with the metric 1."""
    n, d = g.shape
    dc = save[S_DC]
    for i in range(n):
        if rows[R_KEEP, i] == 0.0:
            out[i, :] = 0.0
            continue
        k = rows[R_KC, i]
        inner = 0.0
        if rows[R_MC, i] != 0.0:
            for j in range(d):
                inner += g[i, j] * dc[i, j]
            inner = inner * k * 1.0 / rows[R_DC, i]
        for j in range(d):
            out[i, j] = k * g[i, j] - inner * dc[i, j]


@_jit
def _backward_w2(g, save, rows, out):
    """The same on ``sigma`` (metric ``1 / Sigma_o``) of ``2 sigma~ g``, times
    ``dsigma/dSigma = 0.5 / sigma`` where projected; ``g`` elsewhere."""
    n, d = g.shape
    inv, std, old_std = save[S_INV], save[S_STD], save[S_OSTD]
    for i in range(n):
        if rows[R_KEEP, i] == 0.0:
            out[i, :] = 0.0
        elif rows[R_MC, i] == 0.0:
            out[i, :] = g[i, :]
        else:
            k = rows[R_KC, i]
            inner = 0.0
            for j in range(d):
                proj_std = (1.0 - k) * old_std[i, j] + k * std[i, j]
                inner += (2.0 * proj_std * g[i, j]) * (std[i, j] - old_std[i, j])
            inner = inner * k * 1.0 / rows[R_DC, i]
            for j in range(d):
                proj_std = (1.0 - k) * old_std[i, j] + k * std[i, j]
                ds = std[i, j] - old_std[i, j]
                out[i, j] = (k * (2.0 * proj_std * g[i, j]) - inner * (ds * inv[i, j])) * (0.5 / std[i, j])


@_jit
def _backward_kl(g, save, rows, out):
    """``kl_projection``'s implicit gradient: ``(Sigma~ / Sigma^2) s (g Sigma~ - w <g Sigma~, w>
    / sum w^2)`` where projected, ``g`` elsewhere."""
    n, d = g.shape
    pc, w, fac = save[S_PC], save[S_W], save[S_FAC]
    for i in range(n):
        if rows[R_KEEP, i] == 0.0:
            out[i, :] = 0.0
        elif rows[R_MC, i] == 0.0:
            out[i, :] = g[i, :]
        else:
            inner = 0.0
            for j in range(d):
                inner += (g[i, j] * pc[i, j]) * w[i, j]
            inner = inner / rows[R_SW2, i]
            s = rows[R_KC, i]
            for j in range(d):
                out[i, j] = fac[i, j] * ((g[i, j] * pc[i, j] - w[i, j] * inner) * s)


@_jit
def backward(kind, grad_mean, grad_cov, work):
    """``(dL/dmean, dL/dcov)`` [n, d] from the forward's ``work``; a part whose gradient is
    not wanted is passed (and returned) as an empty ``[0, d]`` array. Fallback states get 0."""
    n_save = N_SAVE_KL if kind == KIND_KL else (N_SAVE_W2 if kind == KIND_W2 else N_SAVE_FROB)
    n = work.shape[0] // (n_save * grad_mean.shape[1] + N_ROWS)
    save, rows = _views(work, n_save, n, grad_mean.shape[1])
    out_mean = np.empty(grad_mean.shape)
    out_cov = np.empty(grad_cov.shape)
    if grad_mean.shape[0] > 0:
        _backward_mean(grad_mean, save, rows, 0.5 if kind == KIND_KL else 1.0, out_mean)
    if grad_cov.shape[0] > 0:
        if kind == KIND_KL:
            _backward_kl(grad_cov, save, rows, out_cov)
        elif kind == KIND_W2:
            _backward_w2(grad_cov, save, rows, out_cov)
        else:
            _backward_frob(grad_cov, save, rows, out_cov)
    return out_mean, out_cov
