"""Compiled (numba) kernels of the per-step hot paths: the low-rank estimation scheme of
`tiltquad.estimation` and the stacked RBF bank of `tiltquad.rbf`.

Why: one control step of AFTNC makes about a hundred numpy calls on small arrays, and each costs
more in interpreter and dispatch overhead than in arithmetic (docs/control.md). These kernels do
the same arithmetic in loops, in one call each. They are checked against the numpy/dense oracles
in the tests (agreement to round-off).

Compiled on first use and cached next to this file (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=True)
def _orthogonalise(u, r, v, c):
    """One Gram-Schmidt pass of v against the rows 0..r-1 of u, in place: v -= u_k (u_k . v)
    row by row, the coefficients added to c (r,). Returns |v| after the pass."""
    h = v.shape[0]
    for k in range(r):
        acc = 0.0
        for j in range(h):
            acc += u[k, j] * v[j]
        c[k] += acc
        for j in range(h):
            v[j] -= acc * u[k, j]
    rho = 0.0
    for j in range(h):
        rho += v[j] * v[j]
    return math.sqrt(rho)


@njit(cache=True, fastmath=True)
def lowrank_update(u, hm, g, omega, ell, qp, wt, qsq, rank, sigma, s, y, a, w, norms):
    """One step of P = U^T M U (rank r) and Q for `LowRankScheme.update`, in place, and the
    norms |L_i| of L = P W_hat - Q into norms (3,).

    Q is kept as U^T H + Q_perp with Q_perp orthogonal to the rows of U, so that
    |L_i|^2 = sigma^2 (|(M~ (G + Omega))_i - H~_i|^2 + |Q_perp~_i|^2) costs O(r), and L itself
    (h entries) is never formed. Shapes: u (R, h), hm (3 + R, R) = [H; M] / sigma, g, omega,
    ell (3, R), qp (3, h) = Q_perp / sigma, wt (3, h), qsq (3,) = |qp_i|^2, s (h,), y (3,).
    Returns the new (rank, sigma)."""
    big_r, h = u.shape
    r = rank
    sigma = sigma * a
    inv = w / sigma
    norm_s = 0.0
    for j in range(h):
        norm_s += s[j] * s[j]
    norm_s = math.sqrt(norm_s)
    if norm_s > 0.0:
        c = np.zeros(r)
        v = s.copy()
        rho = _orthogonalise(u, r, v, c)
        append = rho > 1e-12 * norm_s and r < big_r
        if append:  # second Gram-Schmidt pass keeps U orthonormal to round-off
            rho = _orthogonalise(u, r, v, c)
        # [H; M] += w [y; c] c^T
        for k in range(r):
            ck = inv * c[k]
            for i in range(3):
                hm[i, k] += inv * y[i] * c[k]
            for l in range(r):
                hm[3 + l, k] += c[l] * ck
        if append:
            for j in range(h):
                u[r, j] = v[j] / rho
            for k in range(r):
                hm[3 + k, r] = hm[3 + r, k] = inv * rho * c[k]
            hm[3 + r, r] = inv * rho * rho
            for i in range(3):
                d = 0.0
                aw = 0.0
                for j in range(h):
                    d += qp[i, j] * u[r, j]
                    aw += wt[i, j] * u[r, j]
                # H of the new row: Q_perp . u_r plus this step's w y_i (s . u_r = rho)
                hm[i, r] = d + inv * y[i] * rho
                g[i, r] = aw
                omega[i, r] = 0.0
                sq = 0.0  # Q_perp loses its component along u_r
                for j in range(h):
                    qp[i, j] -= d * u[r, j]
                    sq += qp[i, j] * qp[i, j]
                qsq[i] = sq
            r += 1
        else:  # the part of s off the factor joins Q_perp
            for i in range(3):
                ci = inv * y[i]
                sq = 0.0
                for j in range(h):
                    qp[i, j] += ci * v[j]
                    sq += qp[i, j] * qp[i, j]
                qsq[i] = sq
    # U L = sigma (M~ (G + Omega) - H~); |L_i|^2 = |U L_i|^2 + sigma^2 |Q_perp~_i|^2
    for i in range(3):
        nl = 0.0
        for k in range(r):
            acc = 0.0
            for l in range(r):
                acc += (g[i, l] + omega[i, l]) * hm[3 + l, k]
            e = sigma * (acc - hm[i, k])
            ell[i, k] = e
            nl += e * e
        norms[i] = math.sqrt(nl + sigma * sigma * qsq[i])
    return r, sigma


@njit(cache=True)
def lowrank_rescale(hm, qp, qsq, scal):
    """Fold the decay scalar sigma = scal[1] into the stored [H; M] and Q_perp (sigma <- 1)."""
    sigma = scal[1]
    for i in range(hm.shape[0]):
        for k in range(hm.shape[1]):
            hm[i, k] *= sigma
    for i in range(qp.shape[0]):
        for j in range(qp.shape[1]):
            qp[i, j] *= sigma
        qsq[i] *= sigma * sigma
    scal[1] = 1.0


@njit(cache=True)
def lowrank_truncate(u, hm, g, omega, qp, wt, qsq, scal, max_rank, rtol):
    """The truncation of `LowRankScheme`: diagonalise M, keep the eigen-directions above
    rtol * lambda_max, at most max_rank of them and at least one row fewer than now (the
    strongest), rotate U to them (`lowrank_flush_rotate`). scal = [rank, sigma, |W|^2] is
    updated in place."""
    lowrank_rescale(hm, qp, qsq, scal)
    r = int(scal[0])
    lam, vec = np.linalg.eigh(hm[3:3 + r, :r].copy())  # ascending
    top = max(lam[r - 1], 0.0)
    first = max(r - max_rank, 1)  # drop at least one, keep at most max_rank
    while first < r and not lam[first] > rtol * top:
        first += 1
    scal[2] = lowrank_flush_rotate(u, omega, wt, qp, qsq, g, hm, r, np.ascontiguousarray(vec),
                                   lam, first)
    scal[0] = r - first


@njit(cache=True)
def lowrank_weight_norm(g, omega, scal):
    """Frobenius norm of W_hat = W + U^T Omega from |W|^2 + 2 <G, Omega> + |Omega|^2 (U has
    orthonormal rows; |W|^2 = scal[2] is carried along)."""
    r = int(scal[0])
    sq = scal[2]
    for i in range(3):
        for k in range(r):
            sq += (2.0 * g[i, k] + omega[i, k]) * omega[i, k]
    return math.sqrt(max(sq, 0.0))


@njit(cache=True)
def lowrank_step(u, hm, g, omega, ell, qp, wt, qsq, scal, norms, s, y, a, w, max_rank, rtol):
    """`LowRankScheme.update`: truncate when the factor is full (its capacity below h), or
    rescale before sigma underflows, then `lowrank_update` (|L_i| into norms)."""
    cap, h = u.shape
    if int(scal[0]) == cap and cap < h:
        lowrank_truncate(u, hm, g, omega, qp, wt, qsq, scal, max_rank, rtol)
    elif scal[1] < 1e-100:
        lowrank_rescale(hm, qp, qsq, scal)
    r, sigma = lowrank_update(u, hm, g, omega, ell, qp, wt, qsq, int(scal[0]), scal[1], s, y,
                              a, w, norms)
    scal[0] = r
    scal[1] = sigma


@njit(cache=True, fastmath=True)
def lowrank_adapt(u, hm, g, omega, ell, wt, norms, rank, sigma, s_bar, b0, e, gain, c, eps,
                  out_estimate):
    """`LowRankScheme.estimate_then_adapt` in place: the estimate W_hat[b]^T s_bar (into
    out_estimate (3,)), then one step of the adaptive law with the norms |L_i| of the last
    update. The block is rows b0 .. b0 + len(s_bar). Returns the change of |W|^2."""
    r = rank
    m = s_bar.shape[0]
    us = np.zeros(r)
    for k in range(r):
        acc = 0.0
        for j in range(m):
            acc += u[k, b0 + j] * s_bar[j]
        us[k] = acc
    ss = 0.0
    for j in range(m):
        ss += s_bar[j] * s_bar[j]
    d_sq = 0.0
    for i in range(3):
        w_s = 0.0
        for j in range(m):
            w_s += wt[i, b0 + j] * s_bar[j]
        est = w_s
        for k in range(r):
            est += omega[i, k] * us[k]
        out_estimate[i] = est
        scale = gain * c * sigma / (norms[i] + eps)
        # Omega -= scale (U L) M
        for k in range(r):
            acc = 0.0
            for l in range(r):
                acc += ell[i, l] * hm[3 + l, k]
            omega[i, k] -= scale * acc
        ge = gain * e[i]
        for j in range(m):
            wt[i, b0 + j] += ge * s_bar[j]
        for k in range(r):
            g[i, k] += ge * us[k]
        d_sq += 2.0 * ge * w_s + ge * ge * ss
    return d_sq


@njit(cache=True, fastmath=True)
def lowrank_flush_rotate(u, omega, wt, qp, qsq, g, hm, rank, vec, lam, first):
    """The truncation of `LowRankScheme` after the eigendecomposition M = V diag(lam) V^T
    (vec (r, r), lam (r,) ascending; columns first.. are kept): flush Omega into W and the
    dropped directions' part of Q into Q_perp, rotate U to the kept eigenvectors, set
    M = diag(lam kept), H = V_k^T H, and rebuild G = U W. In place; returns |W|^2. hm must
    hold the unscaled [H; M] (sigma = 1)."""
    r = rank
    h = u.shape[1]
    k_new = r - first
    # z = V_d V_d^T H^T: the dropped directions' coordinates of Q, (3, r)
    z = np.zeros((3, r))
    for m in range(first):
        for i in range(3):
            proj = 0.0
            for k in range(r):
                proj += vec[k, m] * hm[i, k]
            for k in range(r):
                z[i, k] += proj * vec[k, m]
    # W += Omega U and Q_perp += z U (one pass over U for the six rows)
    for k in range(r):
        o0, o1, o2 = omega[0, k], omega[1, k], omega[2, k]
        z0, z1, z2 = z[0, k], z[1, k], z[2, k]
        for j in range(h):
            ukj = u[k, j]
            wt[0, j] += o0 * ukj
            wt[1, j] += o1 * ukj
            wt[2, j] += o2 * ukj
            qp[0, j] += z0 * ukj
            qp[1, j] += z1 * ukj
            qp[2, j] += z2 * ukj
    kept = np.ascontiguousarray(vec[:, first:])
    new = np.dot(np.ascontiguousarray(kept.T), np.ascontiguousarray(u[:r]))  # BLAS
    h_new = np.zeros((3, k_new))
    for i in range(3):
        for m in range(k_new):
            acc = 0.0
            for k in range(r):
                acc += kept[k, m] * hm[i, k]
            h_new[i, m] = acc
    u[:, :] = 0.0
    u[:k_new, :] = new
    omega[:, :] = 0.0
    hm[:, :] = 0.0
    g[:, :] = 0.0
    for m in range(k_new):
        hm[3 + m, m] = lam[first + m]
        hm[0, m], hm[1, m], hm[2, m] = h_new[0, m], h_new[1, m], h_new[2, m]
        g0 = g1 = g2 = 0.0
        for j in range(h):
            umj = u[m, j]
            g0 += wt[0, j] * umj
            g1 += wt[1, j] * umj
            g2 += wt[2, j] * umj
        g[0, m], g[1, m], g[2, m] = g0, g1, g2
    w_sq = 0.0
    for i in range(3):
        sq = 0.0
        for j in range(h):
            w_sq += wt[i, j] * wt[i, j]
            sq += qp[i, j] * qp[i, j]
        qsq[i] = sq
    return w_sq


@njit(cache=True, fastmath=True)
def rbf_bank(v, idx, mid, inv_half, starts, a_t, row_lo, row_hi, b, out):
    """The stacked Gaussian regressor of `tiltquad.rbf.RBFBank` into out (n,):
    x = (v[idx] - mid) * inv_half, block norms |x_k|^2 appended (xa), then
    out = exp(A xa + b) with A given transposed (a_t, (cols, n)) and, per column, the rows
    [row_lo, row_hi) where it is non-zero (A is block diagonal: each network sees its inputs)."""
    d = idx.shape[0]
    nk = starts.shape[0]
    xa = np.zeros(d + nk)
    for i in range(d):
        xa[i] = (v[idx[i]] - mid[i]) * inv_half[i]
    for k in range(nk):
        end = starts[k + 1] if k + 1 < nk else d
        acc = 0.0
        for i in range(starts[k], end):
            acc += xa[i] * xa[i]
        xa[d + k] = acc
    n = out.shape[0]
    acc = b.copy()  # a local accumulator: no aliasing with a_t, so the loop vectorises
    for col in range(a_t.shape[0]):
        x = xa[col]
        # Views of the column's non-zero rows, indexed from 0: with range(row_lo, row_hi) the
        # index may be negative as far as numba knows, and its wraparound check stops LLVM
        # vectorising the loop (3x slower loop, 1.7x slower kernel). Same sums, same order.
        a_col = a_t[col, row_lo[col]:row_hi[col]]
        acc_col = acc[row_lo[col]:row_hi[col]]
        for j in range(a_col.shape[0]):
            acc_col[j] += a_col[j] * x
    for row in range(n):
        out[row] = math.exp(acc[row])


@njit(cache=True)
def foh_step(x, u0, u1, a, b0, b1):
    """x <- a x + b0 u0 + b1 u1 in place (`tiltquad.estimation.FirstOrderFilter.step`)."""
    for i in range(x.shape[0]):
        x[i] = a * x[i] + b0 * u0[i] + b1 * u1[i]


@njit(cache=True)
def combine(c_s, s, c_f, x, out):
    """out = c_s * s + c_f * x element-wise (the filtered regressor S1f of (25), (27))."""
    for i in range(out.shape[0]):
        out[i] = c_s[i] * s[i] + c_f[i] * x[i]


@njit(cache=True, fastmath=True)
def sigma_mod_step(w, s, e, gain, c, out_estimate):
    """The ANC adaptive law (49), (50) in place: out_estimate = W^T s (3,), then
    W <- W + gain (s e^T - c W) for W (m, 3), s (m,), e (3,)."""
    m = w.shape[0]
    e0, e1, e2 = 0.0, 0.0, 0.0
    for j in range(m):
        e0 += w[j, 0] * s[j]
        e1 += w[j, 1] * s[j]
        e2 += w[j, 2] * s[j]
    out_estimate[0], out_estimate[1], out_estimate[2] = e0, e1, e2
    keep = 1.0 - gain * c
    g0, g1, g2 = gain * e[0], gain * e[1], gain * e[2]
    for j in range(m):
        w[j, 0] = keep * w[j, 0] + g0 * s[j]
        w[j, 1] = keep * w[j, 1] + g1 * s[j]
        w[j, 2] = keep * w[j, 2] + g2 * s[j]
