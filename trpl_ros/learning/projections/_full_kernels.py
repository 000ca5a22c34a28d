"""The compiled per-state loops of :mod:`_small_full` (numba ``@njit``, float64, IEEE semantics:
no ``fastmath``, no ``parallel``): full-covariance KL and Frobenius projections, mean included.

Same maths as the torch path (``trust_region_layer``, ``kl_projection``, ``kl_dual_solver``),
written as loops over ``d x d`` matrices per state, so that a batch costs one forward and one
backward call instead of some eighty torch ops with a LAPACK call per matrix each.

Per state ``i`` (``S = (Sigma + Sigma^T) / 2`` as the torch path symmetrises, ``L L^T = S``,
``L_o L_o^T = S_o``):

* mean: ``z = L_o^-1 (mu - mu_o)``, ``d_mean = coef |z|^2``, shrink by ``k = sqrt(eps / d_mean)``;
* KL: ``M = L_o^-1 L`` (lower triangular) gives ``KL_cov`` without cancellation; where it
  exceeds the bound, the eigenvalues ``rho`` of ``C = M^T M`` (Householder tridiagonalisation,
  then root-free implicit QL), the dual ``s*`` by :func:`_diag_kernels.solve_dual_row` (the diagonal
  path's first guess, Halley steps and guard), ``B = s I + (1 - s) C``, ``L_B L_B^T = B``,
  ``K = L L_B^-T`` and ``Sigma~ = K K^T``. The backward's ``dL/dSigma = s T (G - c D) T^T``
  with ``T = Lambda Sigma~``, ``D = Lambda - Lambda_o``, ``P = Sigma~ D Sigma~`` and
  ``c = <G, P> / <P, D>`` is ``kl_projection``'s ``s Lambda (H - c P) Lambda`` regrouped
  (``<H, D> = <G, P>``), so only ``G``-dependent products are left to the backward.
  A state whose ``W`` has a condition number above ``ILL_CONDITIONED`` or whose ``s`` the guard
  rejects is flagged ``R_FLAG``; ``_small_full`` completes it with the torch path's own
  ``_full_value`` (SVD, bracketing solver) and :func:`kl_complete`.
* Frobenius: ``x~ = (1 - k) S_o + k S``, ``k = sqrt(eps / ||S - S_o||_F^2)``.

Inputs: C-contiguous float64 ``m, om [n, d]``, ``c, oc [n, d, d]``; a bound as ``(array [n] or
empty, scalar)``. States inside a bound return that input bit-identical (and the gradient
``g``); unusable states (non-finite, KL: not SPD) the old distribution (gradient 0).
Compiled once per machine (``cache=True``: ``__pycache__`` next to this file).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from trpl_ros.learning.projections._diag_kernels import solve_dual_row

ILL_CONDITIONED = 1e8  # kl_projection._ILL_CONDITIONED
_EPS = float(np.finfo(np.float64).eps)
TINY = float(np.finfo(np.float64).tiny)

# rows [R, n]
R_KMU, R_DMU, R_MMU, R_KEEP, R_KC, R_DC, R_MC, R_PD, R_FLAG = range(9)
N_ROWS = 9
# msave [2, n, d]: mu - mu_o, Sigma_o^-1 (mu - mu_o)
# csave: KL [T, D, P] x [n, d, d]; Frobenius [S - S_o]. A flagged KL row keeps its L and L_o
# in the T and D slots until kl_complete (the torch path needs them; nothing else is saved).
C_T, C_D, C_P = range(3)
C_L, C_LO = C_T, C_D
N_CSAVE_KL, N_CSAVE_FROB = 3, 1
STATUS_OLD_MEAN = -1  # else the status is the number of old covariances that are not SPD

_jit = njit(cache=True, error_model="numpy")


# --- d x d building blocks (lower Cholesky factors; loops ordered for contiguous inner access) --

@_jit
def _sym(a, out):
    """``(A + A^T) / 2`` (``0.5 * (a + b)``, the torch path's rounding); returns its sum."""
    d = a.shape[0]
    total = 0.0
    for r in range(d):
        for k in range(d):
            v = 0.5 * (a[r, k] + a[k, r])
            out[r, k] = v
            total += v
    return total


@_jit
def _chol(a, out):
    """Lower Cholesky factor of symmetric ``a`` (its lower triangle) into ``out``; False where a
    pivot is not positive (or NaN), as LAPACK's ``potrf`` fails."""
    d = a.shape[0]
    for j in range(d):
        for k in range(j + 1, d):
            out[j, k] = 0.0
    for j in range(d):
        piv = a[j, j]
        for k in range(j):
            piv -= out[j, k] * out[j, k]
        if not piv > 0.0:
            return False
        ljj = math.sqrt(piv)
        out[j, j] = ljj
        for r in range(j + 1, d):
            t = a[r, j]
            for k in range(j):
                t -= out[r, k] * out[j, k]
            out[r, j] = t / ljj
    return True


@_jit
def _inv_lower(lo, out):
    """``L^-1`` (lower) of a lower triangular ``L``, row by row of forward substitution
    (``X[r] = (e_r - sum_(k < r) L[r, k] X[k]) / L[r, r]``: contiguous row updates)."""
    d = lo.shape[0]
    for r in range(d):
        for k in range(d):
            out[r, k] = 0.0
        for k in range(r):
            lrk = lo[r, k]
            for c in range(k + 1):
                out[r, c] -= lrk * out[k, c]
        lrr = lo[r, r]
        for c in range(r):
            out[r, c] /= lrr
        out[r, r] = 1.0 / lrr


@_jit
def _mul_lower(a, b, out):
    """``A B`` of two lower triangular matrices (lower)."""
    d = a.shape[0]
    for r in range(d):
        for k in range(d):
            out[r, k] = 0.0
        for j in range(r + 1):
            arj = a[r, j]
            for k in range(j + 1):
                out[r, k] += arj * b[j, k]


@_jit
def _gram_lower(a, out):
    """``A^T A`` (symmetric) of a lower triangular ``A``: the lower triangle, mirrored."""
    d = a.shape[0]
    for r in range(d):
        for k in range(r + 1):
            out[r, k] = 0.0
    for j in range(d):
        for r in range(j + 1):
            ajr = a[j, r]
            for k in range(r + 1):
                out[r, k] += ajr * a[j, k]
    for r in range(d):
        for k in range(r):
            out[k, r] = out[r, k]


@_jit
def _mm(a, b, out):
    """``A B`` (dense)."""
    d = a.shape[0]
    for r in range(d):
        for k in range(d):
            out[r, k] = 0.0
        for j in range(d):
            arj = a[r, j]
            for k in range(d):
                out[r, k] += arj * b[j, k]


@_jit
def _mm_nt_sym(a, b, out):
    """``A B^T`` where it is symmetric: the lower triangle by dot products, mirrored."""
    d = a.shape[0]
    for r in range(d):
        for k in range(r + 1):
            t = 0.0
            for j in range(d):
                t += a[r, j] * b[k, j]
            out[r, k] = t
            out[k, r] = t


@_jit
def _tridiagonalise(a, diag, off, v, w):
    """Householder reduction of symmetric ``a`` to a tridiagonal ``(diag, off)`` (``off[j]``
    couples ``j`` and ``j + 1``); reads and overwrites the lower triangle of ``a`` only, so each
    reflection costs a symmetric product and a rank-2 update of half the trailing block.
    ``v``, ``w``: scratch of ``d``."""
    d = a.shape[0]
    for j in range(d - 2):
        x0 = a[j + 1, j]
        tail = 0.0
        for r in range(j + 2, d):
            tail += a[r, j] * a[r, j]
        diag[j] = a[j, j]
        if tail == 0.0:  # column already reduced
            off[j] = x0
            continue
        norm = math.sqrt(x0 * x0 + tail)
        alpha = -norm if x0 >= 0.0 else norm  # no cancellation in v0 = x0 - alpha
        off[j] = alpha
        v0 = x0 - alpha
        beta = 2.0 / (tail + v0 * v0)  # H = I - beta v v^T maps column j to alpha e_(j+1)
        v[j + 1] = v0
        for r in range(j + 2, d):
            v[r] = a[r, j]
        # w = beta A22 v from the lower triangle: entry (r, k), k < r, adds A[r, k] v[k] to
        # w[r] and A[r, k] v[r] to w[k]
        for r in range(j + 1, d):
            w[r] = 0.0
        for r in range(j + 1, d):
            vr = v[r]
            acc = a[r, r] * vr
            for k in range(j + 1, r):
                ark = a[r, k]
                acc += ark * v[k]
                w[k] += ark * vr
            w[r] += acc
        vw = 0.0
        for r in range(j + 1, d):
            w[r] *= beta
            vw += v[r] * w[r]
        half = 0.5 * beta * vw
        for r in range(j + 1, d):  # w -= (beta / 2) (v^T w) v, then A22 -= v w^T + w v^T
            w[r] -= half * v[r]
        for r in range(j + 1, d):
            vr, wr = v[r], w[r]
            for k in range(j + 1, r + 1):
                a[r, k] -= vr * w[k] + wr * v[k]
    if d >= 2:
        diag[d - 2] = a[d - 2, d - 2]
        off[d - 2] = a[d - 1, d - 2]
    diag[d - 1] = a[d - 1, d - 1]


@_jit
def _tridiagonal_eigvals(diag, e2, max_sweeps):
    """Eigenvalues (into ``diag``, unsorted) of the symmetric tridiagonal matrix with diagonal
    ``diag`` and squared off-diagonal ``e2`` (overwritten): root-free implicit QL with the
    Wilkinson shift of the leading 2 x 2 block, each block split off where
    ``e^2 <= eps^2 |d_k d_(k+1)|`` (the deflation test of LAPACK's ``dsterf``). Both divisions
    of a rotation depend on the previous one only, so they overlap (``r / p`` for
    ``p / c``). Returns False after ``max_sweeps`` sweeps without convergence."""
    d = diag.shape[0]
    eps2 = _EPS * _EPS
    lo = 0
    sweeps = 0
    while lo < d:
        hi = lo
        while hi < d - 1:
            if e2[hi] <= eps2 * abs(diag[hi] * diag[hi + 1]):
                e2[hi] = 0.0
                break
            hi += 1
        if hi == lo:  # diag[lo] has converged
            lo += 1
            continue
        sweeps += 1
        if sweeps > max_sweeps:
            return False
        rte = math.sqrt(e2[lo])
        sigma = (diag[lo + 1] - diag[lo]) / (2.0 * rte)
        r = math.hypot(sigma, 1.0)
        sigma = diag[lo] - rte / (sigma + (r if sigma >= 0.0 else -r))
        cs = 1.0
        sn = 0.0
        gamma = diag[hi] - sigma
        p2 = gamma * gamma
        for k in range(hi - 1, lo - 1, -1):  # chase the bulge from the bottom up
            bb = e2[k]
            r = p2 + bb
            inv_r = 1.0 / r
            inv_p = 1.0 / p2
            if k != hi - 1:
                e2[k + 1] = sn * r
            old_cs = cs
            cs = p2 * inv_r
            sn = bb * inv_r
            old_gamma = gamma
            alpha = diag[k]
            gamma = cs * (alpha - sigma) - sn * old_gamma
            diag[k + 1] = old_gamma + (alpha - gamma)
            p2 = gamma * gamma * (r * inv_p) if p2 != 0.0 else old_cs * bb
        e2[lo] = sn * p2
        diag[lo] = sigma + gamma
    return True


@_jit
def _eigvalsh(a, work, scratch, out):
    """Eigenvalues (ascending, into ``out``) of symmetric ``a`` (its lower triangle; ``a`` is
    untouched): :func:`_tridiagonalise`, then :func:`_tridiagonal_eigvals`. Both are backward
    stable, so the errors are ``~1e-16 ||a||`` as with LAPACK's ``eigvalsh``. ``work``:
    ``d x d`` scratch, ``scratch``: ``3 d``. Returns False if QL did not converge (the caller
    then leaves the state to the torch path)."""
    d = a.shape[0]
    for r in range(d):
        for k in range(r + 1):
            work[r, k] = a[r, k]
    off = scratch[:d]
    _tridiagonalise(work, out, off, scratch[d:2 * d], scratch[2 * d:3 * d])
    for k in range(d - 1):
        off[k] = off[k] * off[k]
    off[d - 1] = 0.0
    ok = _tridiagonal_eigvals(out, off, 30 * d)
    for r in range(1, d):  # insertion sort
        x = out[r]
        k = r - 1
        while k >= 0 and out[k] > x:
            out[k + 1] = out[k]
            k -= 1
        out[k + 1] = x
    return ok


# --- forward ----------------------------------------------------------------------------------

@_jit
def _eps(arr, scalar, i):
    return arr[i] if arr.shape[0] > 0 else scalar


@_jit
def _drop_row(i, om, oc, out_mean, out_cov, rows):
    """A fallback state: the old distribution, zero gradient."""
    out_mean[i, :] = om[i, :]
    out_cov[i, :, :] = oc[i, :, :]
    rows[R_KEEP, i] = 0.0
    rows[R_MMU, i] = 0.0
    rows[R_MC, i] = 0.0
    rows[R_FLAG, i] = 0.0


@_jit
def _mean_row(i, m, om, loi, coef, eps, out_mean, msave, rows):
    """``x~ = (1 - k) mu_o + k mu``, ``k = sqrt(eps / d_mean)`` where ``d_mean = coef |L_o^-1
    delta|^2 > eps`` (else exactly 1); saves ``delta`` and ``Sigma_o^-1 delta``; returns the row
    sum of the output."""
    d = m.shape[1]
    delta = msave[0, i]
    metric = msave[1, i]
    for j in range(d):
        delta[j] = m[i, j] - om[i, j]
    dist = 0.0
    for r in range(d):  # z = L_o^-1 delta, kept in metric until turned into L_o^-T z
        t = 0.0
        for k in range(r + 1):
            t += loi[r, k] * delta[k]
        metric[r] = t
        dist += t * t
    for r in range(d):  # L_o^-T z, in place from the top row (entry r reads z[k >= r] only)
        t = 0.0
        for k in range(r, d):
            t += loi[k, r] * metric[k]
        metric[r] = t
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
def kl_grad_data(i, s, proj, li, loi, csave, rows, tmp):
    """``T = Lambda Sigma~``, ``D = Lambda - Lambda_o``, ``P = Sigma~ D Sigma~`` and ``<P, D>``
    of row ``i`` from the inverse factors ``li = L^-1``, ``loi = L_o^-1``
    (``Lambda = L^-T L^-1``)."""
    d = proj.shape[0]
    lam = csave[C_P, i]  # scratch until P is written
    dmat = csave[C_D, i]
    _gram_lower(li, lam)
    _gram_lower(loi, dmat)
    for r in range(d):
        for k in range(d):
            dmat[r, k] = lam[r, k] - dmat[r, k]
    _mm(lam, proj, csave[C_T, i])
    _mm(proj, dmat, tmp)  # Sigma~ D = (D Sigma~)^T
    pmat = csave[C_P, i]
    _mm_nt_sym(proj, tmp, pmat)  # P = Sigma~ (Sigma~ D)^T
    pd = 0.0
    for r in range(d):
        for k in range(d):
            pd += pmat[r, k] * dmat[r, k]
    rows[R_KC, i] = s
    rows[R_PD, i] = pd


@_jit
def forward(kl, m, c, om, oc, mu_a, mu_s, cov_a, cov_s, halley_steps, guard_tol):
    """KL (``kl``) or Frobenius. Returns ``(out_mean, out_cov, msave, csave, rows, status,
    mean projected, cov projected, fallbacks, any cov projected, flagged)``; ``status`` is
    :data:`STATUS_OLD_MEAN`, or the number of old covariances that are not SPD (0: inputs fine)."""
    n, d = m.shape
    out_mean = np.empty((n, d))
    out_cov = np.empty((n, d, d))
    msave = np.empty((2, n, d))
    csave = np.empty((N_CSAVE_KL if kl else N_CSAVE_FROB, n, d, d))
    rows = np.zeros((N_ROWS, n))
    sym = np.empty((d, d))
    osym = np.empty((d, d))
    lnew = np.empty((d, d))
    li = np.empty((d, d))
    lo = np.empty((d, d))
    loi = np.empty((d, d))
    rel = np.empty((d, d))
    gram = np.empty((d, d))
    work = np.empty((d, d))
    lb = np.empty((d, d))
    fac = np.empty((d, d))
    proj = np.empty((d, d))
    rho = np.empty(d)
    a = np.empty(d)
    evec = np.empty(3 * d)
    om_total = 0.0
    status = 0
    for i in range(n):
        so = 0.0
        for j in range(d):
            so += om[i, j]
        om_total += so
        _sym(oc[i], osym)
        if not (_chol(osym, lo) and np.isfinite(lo.sum())):
            status += 1
            _drop_row(i, om, oc, out_mean, out_cov, rows)
            continue
        _inv_lower(lo, loi)
        total = _sym(c[i], sym)
        for j in range(d):
            total += m[i, j]
        usable = np.isfinite(total)
        if kl and usable:
            usable = _chol(sym, lnew) and np.isfinite(lnew.sum())
        if not usable:
            _drop_row(i, om, oc, out_mean, out_cov, rows)
            continue
        total = _mean_row(i, m, om, loi, 0.5 if kl else 1.0, _eps(mu_a, mu_s, i), out_mean, msave,
                          rows)
        eps = _eps(cov_a, cov_s, i)
        rows[R_FLAG, i] = 0.0
        if kl:
            _mul_lower(loi, lnew, rel)  # M = L_o^-1 L
            # KL_cov = 0.5 [sum (M_jj^2 - 1 - log M_jj^2) + sum_{j > k} M_jk^2]
            diag_terms = 0.0
            off = 0.0
            for r in range(d):
                y = rel[r, r] * rel[r, r] - 1.0
                diag_terms += y - math.log1p(y)
                for k in range(r):
                    off += rel[r, k] * rel[r, k]
            dist = 0.5 * (diag_terms + off)
            mask = dist > eps
        else:
            dmat = csave[0, i]
            dist = 0.0
            for r in range(d):
                for k in range(d):
                    v = sym[r, k] - osym[r, k]
                    dmat[r, k] = v
                    dist += v * v
            mask = dist > eps
        rows[R_DC, i] = dist
        rows[R_MC, i] = 1.0 if mask else 0.0
        rows[R_KC, i] = 1.0
        if not mask:
            for r in range(d):
                for k in range(d):
                    out_cov[i, r, k] = c[i, r, k]
                    total += c[i, r, k]
        elif not kl:
            k_c = math.sqrt(eps / dist)
            rows[R_KC, i] = k_c
            for r in range(d):
                for k in range(d):
                    value = (1.0 - k_c) * osym[r, k] + k_c * sym[r, k]
                    out_cov[i, r, k] = value
                    total += value
        else:
            _gram_lower(rel, gram)  # C = M^T M, the eigenvalues of W
            ok = _eigvalsh(gram, work, evec, rho)
            if not ok or rho[d - 1] > ILL_CONDITIONED * max(rho[0], 0.0):
                _flag(i, lnew, lo, csave, rows)  # SVD of M in the torch path
                continue
            sum_a2 = 0.0
            for j in range(d):
                rj = max(rho[j], TINY)
                aj = (1.0 - rj) / rj  # 1/rho - 1, no cancellation near 1
                a[j] = aj
                sum_a2 += aj * aj
            s, accepted = solve_dual_row(a, eps, dist, sum_a2, halley_steps, guard_tol)
            if not accepted:
                _flag(i, lnew, lo, csave, rows)  # the bracketing solver in the torch path
                continue
            for r in range(d):  # B = s I + (1 - s) C
                for k in range(d):
                    work[r, k] = gram[r, k] * (1.0 - s)
                work[r, r] += s
            if not _chol(work, lb):  # B is SPD (cond <= cond W); never seen, but no stale lb
                _flag(i, lnew, lo, csave, rows)
                continue
            for r in range(d):  # K = L L_B^-T: row r of K solves L_B k = L[r, :]^T
                for j in range(d):
                    t = lnew[r, j] if j <= r else 0.0
                    for k in range(j):
                        t -= lb[j, k] * fac[r, k]
                    fac[r, j] = t / lb[j, j]
            _mm_nt_sym(fac, fac, proj)
            _inv_lower(lnew, li)
            kl_grad_data(i, s, proj, li, loi, csave, rows, work)
            for r in range(d):
                for k in range(d):
                    out_cov[i, r, k] = proj[r, k]
                    total += proj[r, k]
        if np.isfinite(total):
            rows[R_KEEP, i] = 1.0
        else:
            _drop_row(i, om, oc, out_mean, out_cov, rows)
    if not np.isfinite(om_total):
        status = STATUS_OLD_MEAN  # reported first, as by the torch path
    n_mean = n_cov = fallbacks = any_cov = flagged = 0
    for i in range(n):
        if rows[R_MC, i] != 0.0:
            any_cov = 1
        if rows[R_FLAG, i] != 0.0:
            flagged += 1  # counted by kl_complete
        elif rows[R_KEEP, i] != 0.0:
            if rows[R_MMU, i] != 0.0:
                n_mean += 1
            if rows[R_MC, i] != 0.0:
                n_cov += 1
        else:
            fallbacks += 1
    return (out_mean, out_cov, msave, csave, rows, status, n_mean, n_cov, fallbacks, any_cov,
            flagged)


@_jit
def _flag(i, lnew, lo, csave, rows):
    """Leave row ``i`` to the torch path: keep ``L`` and ``L_o`` for it."""
    csave[C_L, i] = lnew
    csave[C_LO, i] = lo
    rows[R_FLAG, i] = 1.0
    rows[R_KEEP, i] = 1.0


@_jit
def kl_complete(idx, s, proj, om, oc, out_mean, out_cov, csave, rows):
    """Complete the flagged rows ``idx`` from the torch path's ``s [k]`` and ``Sigma~ [k, d, d]``;
    returns their ``(mean projected, cov projected, fallbacks)``."""
    d = om.shape[1]
    tmp = np.empty((d, d))
    li = np.empty((d, d))
    loi = np.empty((d, d))
    n_mean = n_cov = fallbacks = 0
    for r in range(idx.shape[0]):
        i = idx[r]
        _inv_lower(csave[C_L, i], li)
        _inv_lower(csave[C_LO, i], loi)
        kl_grad_data(i, s[r], proj[r], li, loi, csave, rows, tmp)
        total = 0.0
        for j in range(d):
            total += out_mean[i, j]
            for k in range(d):
                out_cov[i, j, k] = proj[r, j, k]
                total += proj[r, j, k]
        rows[R_FLAG, i] = 0.0
        if np.isfinite(total):
            rows[R_KEEP, i] = 1.0
            n_cov += 1
            if rows[R_MMU, i] != 0.0:
                n_mean += 1
        else:
            _drop_row(i, om, oc, out_mean, out_cov, rows)
            fallbacks += 1
    return n_mean, n_cov, fallbacks


# --- backward ---------------------------------------------------------------------------------

@_jit
def backward(kl, grad_mean, grad_cov, msave, csave, rows):
    """``(dL/dmean [n, d], dL/dcov [n, d, d])``; a part not wanted is passed (and returned) as
    an empty array with ``n = 0``. Inside states pass ``g`` through, fallback states get 0."""
    n = rows.shape[1]
    d = msave.shape[2]
    out_mean = np.empty(grad_mean.shape)
    out_cov = np.empty(grad_cov.shape)
    coef = 0.5 if kl else 1.0
    if grad_mean.shape[0] > 0:
        for i in range(n):
            if rows[R_KEEP, i] == 0.0:
                out_mean[i, :] = 0.0
                continue
            k = rows[R_KMU, i]
            inner = 0.0
            if rows[R_MMU, i] != 0.0:
                for j in range(d):
                    inner += grad_mean[i, j] * msave[0, i, j]
                inner = inner * k * coef / rows[R_DMU, i]
            for j in range(d):
                out_mean[i, j] = k * grad_mean[i, j] - inner * msave[1, i, j]
    if grad_cov.shape[0] > 0:
        gs = np.empty((d, d))
        y = np.empty((d, d))
        for i in range(n):
            if rows[R_KEEP, i] == 0.0:
                out_cov[i] = 0.0
            elif rows[R_MC, i] == 0.0:
                out_cov[i] = grad_cov[i]
            elif kl:  # s T (G - c D) T^T, c = <G, P> / <P, D>
                _sym(grad_cov[i], gs)
                dmat, pmat, tmat = csave[C_D, i], csave[C_P, i], csave[C_T, i]
                num = 0.0
                for r in range(d):
                    for k in range(d):
                        num += gs[r, k] * pmat[r, k]
                c = num / rows[R_PD, i]
                for r in range(d):
                    for k in range(d):
                        gs[r, k] -= c * dmat[r, k]
                _mm(tmat, gs, y)
                _mm_nt_sym(y, tmat, out_cov[i])
                s = rows[R_KC, i]
                for r in range(d):
                    for k in range(d):
                        out_cov[i, r, k] *= s
            else:  # k sym(G) - k <sym(G), S - S_o> (S - S_o) / dist
                _sym(grad_cov[i], gs)
                dmat = csave[0, i]
                k = rows[R_KC, i]
                inner = 0.0
                for r in range(d):
                    for j in range(d):
                        inner += gs[r, j] * dmat[r, j]
                inner = inner * k / rows[R_DC, i]
                for r in range(d):
                    for j in range(d):
                        out_cov[i, r, j] = k * gs[r, j] - inner * dmat[r, j]
    return out_mean, out_cov
