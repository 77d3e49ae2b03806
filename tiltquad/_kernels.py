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
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


@njit(cache=True)
def copy_into(dst, src):
    """dst[i] = src[i] for the length of dst (1-D arrays): an array copy without numpy's
    shape-checked slice assignment (whose error path costs seconds of compile time)."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


class LowRankState(NamedTuple):
    """The state of `tiltquad.estimation.LowRankScheme` as the ``lowrank_*`` kernels take it
    (one argument): the three buffers of `lowrank_buffers` (rows, core, vec; `LowRankViews`
    names their parts) and the constants a, w (the decay of P_{k+1} = a P_k + w s s^T),
    max_rank and rtol (the drop tolerance, relative to tr M), and the step's scratch
    (`lowrank_scratch`: the kernels then allocate nothing)."""

    rows: np.ndarray
    core: np.ndarray
    vec: np.ndarray
    a: float
    w: float
    max_rank: int
    rtol: float
    scratch: np.ndarray


class LowRankViews(NamedTuple):
    """The parts of a `LowRankState`'s buffers, as views (`lowrank_views`). r = scal[0] is the
    current rank, R = max_rank, h the regressor size, n = R + 1: the factor holds up to n rows
    while a step adds one.

    Fields: u (n, h) the orthonormal rows U; m (n, n) the core M / sigma; hq (3, n)
    H = U Q / sigma; g (3, n) G = U W; omega (3, n) Omega of W_hat = W + U^T Omega; ell (3, n)
    U L; qp (3, h) Q_perp / sigma; wt (3, h) W; work (3, h) scratch; qw (6, h) the rows of
    qp and wt together; qsq (3,)
    |Q_perp_i|^2 / sigma^2; scal (3,) [r, sigma, |W|^2]; norms (3,) |L_i| of the last update;
    a, w the decay of P_{k+1} = a P_k + w s s^T; max_rank R; rtol the drop tolerance
    (relative to tr M).
    """

    u: np.ndarray
    m: np.ndarray
    hq: np.ndarray
    g: np.ndarray
    omega: np.ndarray
    ell: np.ndarray
    qp: np.ndarray
    wt: np.ndarray
    work: np.ndarray
    qw: np.ndarray
    qsq: np.ndarray
    scal: np.ndarray
    norms: np.ndarray
    a: float
    w: float
    max_rank: int
    rtol: float


def lowrank_buffers(size: int, max_rank: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three zeroed buffers of a `LowRankState` for regressors of dimension ``size``:
    rows (n + 9, h) = [U; Q_perp; W; work], core (n + 12, n) = [M; H; G; Omega; U L],
    vec (9,) = [|Q_perp_i|^2; rank, sigma, |W|^2; |L_i|] with sigma = 1, n = max_rank + 1."""
    n = max_rank + 1
    vec = np.zeros(9)
    vec[4] = 1.0
    return np.zeros((n + 9, size)), np.zeros((n + 12, n)), vec


#: Rows of `lowrank_scratch` before the (n, n) Cholesky factor: flush (6), bc, z, praw (2
#: each), fc (6), then the vectors c, dots, d, q, pv, coef, us, inv_d, t, yv2 (10).
_SCR_VECS = 18
_SCR_ROWS = _SCR_VECS + 10


@njit(cache=True)
def lowrank_scratch(size, max_rank):
    """The scratch of `_update` and `_adapt` for regressors of dimension ``size``:
    (28 + n, max(size, n + 7)) with n = max_rank + 1 (its rows are the step's temporaries)."""
    n = max_rank + 1
    return np.zeros((_SCR_ROWS + n, max(size, n + 7)))


# Inlined (``inline="always"``), so that the views take the reference counting of the caller:
# a separately compiled function returning arrays to a caller with reference counting must
# count them, and numba's cache keeps one version per signature for both kinds of caller.
@njit(cache=True, inline="always")
def lowrank_views(rows, core, vec, a, w, max_rank, rtol):
    """The `LowRankViews` of the buffers of `lowrank_buffers` (no copy)."""
    n = core.shape[1]
    return LowRankViews(rows[:n], core[:n], core[n:n + 3], core[n + 3:n + 6],
                        core[n + 6:n + 9], core[n + 9:n + 12], rows[n:n + 3], rows[n + 3:n + 6],
                        rows[n + 6:n + 9], rows[n:n + 6], vec[0:3], vec[3:6], vec[6:9], a, w,
                        max_rank, rtol)


#: Inverse-iteration sweeps of `_weakest` (two: the residual is then at round-off of the
#: shift, see docs/control.md).
WEAKEST_SWEEPS = 2
#: At most this many directions are dropped in one step (2: the rank can shrink while one row
#: is added each step).
MAX_DROPS = 2


def _lane_dots(context, builder, arrays, x, n_rows):
    """LLVM IR of the dot products of ``n_rows`` contiguous float64 arrays with x (same
    length n): products summed in <4 x double> lanes (lane = j mod 4; one row keeps two
    vectors, j mod 8, added lane-wise at the end), the four lanes added as
    (l0 + l2) + (l1 + l3), then the tail j >= 4 floor(n / 4) (or 8) in order. Plain IEEE
    operations in a fixed order, no fast-math flags: the same bits on every CPU and in every
    function it is inlined into (on a CPU without AVX the vectors run as pairs)."""
    n = builder.extract_value(x.shape, 0)
    vec = ir.VectorType(ir.DoubleType(), 4)
    vptr = vec.as_pointer()
    zero = ir.Constant(vec, [0.0] * 4)
    one = ir.Constant(n.type, 1)
    n_acc = 2 if n_rows == 1 else 1  # vectors per row (a single row needs two to hide latency)
    step = 4 * n_acc
    accs = [[cgutils.alloca_once_value(builder, zero) for _ in range(n_acc)]
            for _ in range(n_rows)]
    blocks = builder.udiv(n, ir.Constant(n.type, step))

    def load(ptr, i):
        return builder.load(builder.bitcast(builder.gep(ptr, [i]), vptr), align=8)

    with cgutils.for_range(builder, blocks) as loop:
        j0 = builder.mul(loop.index, ir.Constant(n.type, step))
        for a in range(n_acc):
            j = builder.add(j0, ir.Constant(n.type, 4 * a))
            xv = load(x.data, j)
            for r in range(n_rows):
                acc = accs[r][a]
                builder.store(builder.fadd(builder.load(acc),
                                           builder.fmul(load(arrays[r].data, j), xv)), acc)
    start = builder.mul(blocks, ir.Constant(n.type, step))
    totals = []
    for r in range(n_rows):
        s = builder.load(accs[r][0])
        for a in range(1, n_acc):
            s = builder.fadd(s, builder.load(accs[r][a]))
        lanes = [builder.extract_element(s, ir.Constant(ir.IntType(32), i)) for i in range(4)]
        tot = builder.fadd(builder.fadd(lanes[0], lanes[2]), builder.fadd(lanes[1], lanes[3]))
        totals.append(cgutils.alloca_once_value(builder, tot))
    with cgutils.for_range_slice(builder, start, n, one, inc=True) as (j, _):
        xj = builder.load(builder.gep(x.data, [j]))
        for r in range(n_rows):
            uj = builder.load(builder.gep(arrays[r].data, [j]))
            builder.store(builder.fadd(builder.load(totals[r]), builder.fmul(uj, xj)),
                          totals[r])
    return [builder.load(t) for t in totals]


def _contiguous(*tys):
    return all(isinstance(t, types.Array) and t.ndim == 1 and t.layout == "C"
               and t.dtype == types.float64 for t in tys)


@intrinsic
def _vdot1(typingctx, u0, x):
    """u0 . x for two contiguous float64 1-D arrays of one length (`_lane_dots`)."""
    if not _contiguous(u0, x):
        return None
    sig = types.float64(u0, x)
    def codegen(context, builder, signature, args):
        arrs = [context.make_array(t)(context, builder, v) for t, v in zip(signature.args, args)]
        return _lane_dots(context, builder, arrs[:1], arrs[1], 1)[0]
    return sig, codegen


@intrinsic
def _vdot4(typingctx, u0, u1, u2, u3, x):
    """(u0 . x, u1 . x, u2 . x, u3 . x) in one pass over x (`_lane_dots`)."""
    if not _contiguous(u0, u1, u2, u3, x):
        return None
    ret = types.UniTuple(types.float64, 4)
    sig = ret(u0, u1, u2, u3, x)
    def codegen(context, builder, signature, args):
        arrs = [context.make_array(t)(context, builder, v) for t, v in zip(signature.args, args)]
        vals = _lane_dots(context, builder, arrs[:4], arrs[4], 4)
        return context.make_tuple(builder, ret, vals)
    return sig, codegen


@njit(cache=True)
def gs_pass(u, r, coef, x, out, b2, rb2, dots):
    """out = x - U[:r]^T coef (U = u, rows; `_rows_axpy`), then the dot products
    dots[:r] = U[:r] out, dots[r:r + rb2] = b2[:rb2] out (`_rows_dot`) and
    dots[r + rb2] = |out|^2. out must not alias u or b2."""
    copy_into(out, x)
    _rows_axpy(u, r, coef, -1.0, out)
    _rows_dot(u, r, 0, x.shape[0], out, dots)
    _rows_dot(b2, rb2, 0, x.shape[0], out, dots[r:])
    dots[r + rb2] = _dot(out, out)


@njit(cache=True)
def append_pass(u, r, c2, inv_rho, v, nref, bc, yv1, yv2, qw, fc, t):
    """Append a row to U and drop ``nref`` (0, 1 or 2) directions, for `_update`: with
    t = U[:r]^T c2 (the old rows; t (h,) is scratch), the new row un = (v - t) inv_rho; the
    old rows and the new one (row r) become u_k - bc[0, k] yv1 - bc[1, k] yv2 (the
    Householder reflections as rank-one updates; the old rows are written only when
    nref > 0, and yv2 is read only when nref = 2); then, with xa = row r and xb = row r - 1
    as now stored, qw[i] += fc[i, 0] un + fc[i, 1] xa + fc[i, 2] xb for the six rows of qw
    (fc[3:, 0] = 0: the last three rows, W, take no un; without drops they are not touched).
    One read (and, with reflections, one write) of each row, four rows a pass over t;
    elementwise loops (they vectorise without reordering any sum)."""
    h = v.shape[0]
    t[:] = 0.0
    if nref == 0:
        _rows_axpy(u, r, c2, 1.0, t)
    else:
        k = 0
        while nref == 1 and k + 4 <= r:
            u0, u1, u2, u3 = u[k], u[k + 1], u[k + 2], u[k + 3]
            c0, c1, c2_, c3 = c2[k], c2[k + 1], c2[k + 2], c2[k + 3]
            b0, b1, b2, b3 = bc[0, k], bc[0, k + 1], bc[0, k + 2], bc[0, k + 3]
            for j in range(h):
                x0, x1, x2, x3, y = u0[j], u1[j], u2[j], u3[j], yv1[j]
                t[j] += (c0 * x0 + c1 * x1) + (c2_ * x2 + c3 * x3)
                u0[j] = x0 - b0 * y
                u1[j] = x1 - b1 * y
                u2[j] = x2 - b2 * y
                u3[j] = x3 - b3 * y
            k += 4
        while k < r:
            uk, ck, b0, b1 = u[k], c2[k], bc[0, k], bc[1, k]
            if nref == 1:
                for j in range(h):
                    x = uk[j]
                    t[j] += ck * x
                    uk[j] = x - b0 * yv1[j]
            else:
                for j in range(h):
                    x = uk[j]
                    t[j] += ck * x
                    uk[j] = (x - b0 * yv1[j]) - b1 * yv2[j]
            k += 1
    ur = u[r]
    b0, b1 = bc[0, r], bc[1, r]
    if nref == 0:
        for j in range(h):
            un = (v[j] - t[j]) * inv_rho
            ur[j] = un
        for i in range(3):
            qi, f0 = qw[i], fc[i, 0]
            for j in range(h):
                qi[j] += f0 * ur[j]
        return
    for j in range(h):
        un = (v[j] - t[j]) * inv_rho
        t[j] = un
        ur[j] = (un - b0 * yv1[j]) - b1 * yv2[j] if nref == 2 else un - b0 * yv1[j]
    xb = u[r - 1] if r > 0 else ur
    for i in range(6):
        qi, f0, f1, f2 = qw[i], fc[i, 0], fc[i, 1], fc[i, 2]
        if nref == 1:
            if i < 3:
                for j in range(h):
                    qi[j] = (qi[j] + f0 * t[j]) + f1 * ur[j]
            else:
                for j in range(h):
                    qi[j] += f1 * ur[j]
        else:
            for j in range(h):
                qi[j] = ((qi[j] + f0 * t[j]) + f1 * ur[j]) + f2 * xb[j]


@njit(cache=True)
def _dot(x, y):
    """x . y for two contiguous 1-D arrays of one length, in a fixed order (`_lane_dots`):
    without fastmath LLVM does not vectorise a reduction, so the lanes are explicit."""
    return _vdot1(x, y)


@njit(cache=True)
def _axpy(alpha, x, y):
    """y += alpha x (1-D arrays of one length), in place."""
    for j in range(y.shape[0]):
        y[j] += alpha * x[j]


@njit(cache=True)
def _dots4(u0, u1, u2, u3, x, out, k):
    """out[k + i] = u_i . x for four contiguous 1-D arrays u_i of x's length, in one pass over
    x (`_lane_dots`: four rows share each load of x)."""
    out[k], out[k + 1], out[k + 2], out[k + 3] = _vdot4(u0, u1, u2, u3, x)


@njit(cache=True)
def _rows_dot(u, r, lo, hi, x, out):
    """out[k] = u[k, lo:hi] . x for k < r (`_dots4` on blocks of four rows, `_dot` on the
    rest)."""
    k = 0
    while k + 4 <= r:
        _dots4(u[k, lo:hi], u[k + 1, lo:hi], u[k + 2, lo:hi], u[k + 3, lo:hi], x, out, k)
        k += 4
    while k < r:
        out[k] = _dot(u[k, lo:hi], x)
        k += 1


@njit(cache=True)
def _rows_axpy(u, r, c, scale, v):
    """v += scale * sum_k c[k] u[k] over the rows k < r, four rows per pass over v (the
    terms of a block added pairwise, then to v)."""
    k = 0
    while k + 4 <= r:
        u0, u1, u2, u3 = u[k], u[k + 1], u[k + 2], u[k + 3]
        c0, c1 = scale * c[k], scale * c[k + 1]
        c2, c3 = scale * c[k + 2], scale * c[k + 3]
        for j in range(v.shape[0]):
            v[j] += (c0 * u0[j] + c1 * u1[j]) + (c2 * u2[j] + c3 * u3[j])
        k += 4
    while k < r:
        _axpy(scale * c[k], u[k], v)
        k += 1


@njit(cache=True)
def _rescale(st):
    """Fold the decay scalar sigma = scal[1] into the stored M, H and Q_perp (sigma <- 1)."""
    sigma = st.scal[1]
    n = int(st.scal[0])
    for i in range(n):
        for k in range(n):
            st.m[i, k] *= sigma
    for i in range(3):
        for k in range(n):
            st.hq[i, k] *= sigma
        for j in range(st.qp.shape[1]):
            st.qp[i, j] *= sigma
        st.qsq[i] *= sigma * sigma
    st.scal[1] = 1.0


@njit(cache=True)
def _weakest(m, n, shift, chol, q, inv_d):
    """An approximation q (n,) of the eigenvector of the weakest eigenvalue of the symmetric
    positive semi-definite M = m[:n, :n], by `WEAKEST_SWEEPS` sweeps of inverse iteration
    with (M + shift I), factorised by Cholesky with its pivots floored at ``shift`` (M is
    numerically singular), started from the vector of ones. Returns |M q| (the residual that
    decides the drop). chol: (n, n) scratch; inv_d (n,) scratch: 1 / chol[j, j] (products
    instead of divisions in the loops)."""
    for j in range(n):
        d = m[j, j] + shift
        for k in range(j):
            d -= chol[j, k] * chol[j, k]
        d = math.sqrt(max(d, shift))
        chol[j, j] = d
        inv_d[j] = 1.0 / d
        for i in range(j + 1, n):
            acc = m[i, j]
            for k in range(j):
                acc -= chol[i, k] * chol[j, k]
            chol[i, j] = acc * inv_d[j]
    for i in range(n):
        q[i] = 1.0
    for _ in range(WEAKEST_SWEEPS):
        for i in range(n):  # L z = q
            acc = q[i]
            for k in range(i):
                acc -= chol[i, k] * q[k]
            q[i] = acc * inv_d[i]
        _normalise(q, n)
        for i in range(n - 1, -1, -1):  # L^T q = z
            acc = q[i]
            for k in range(i + 1, n):
                acc -= chol[k, i] * q[k]
            q[i] = acc * inv_d[i]
        _normalise(q, n)
    res = 0.0
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += m[i, k] * q[k]
        res += acc * acc
    return math.sqrt(res)


@njit(cache=True)
def _normalise(q, n):
    nq = 0.0
    for i in range(n):
        nq += q[i] * q[i]
    nq = 1.0 / math.sqrt(nq)
    for i in range(n):
        q[i] *= nq


@njit(cache=True)
def _drop(st, n, q, p, flush, slot, t):
    """Drop the direction x = U[:n]^T q (q (n,) unit) from the factor's first n rows: the
    Householder reflection T = I - beta p p^T with T q = -+e_{n-1} rotates rows 0..n-1 of U
    (two passes over them), M <- T M T, H, G, Omega <- (.) T; then x is row n-1, and its
    Omega and H coordinates move into W and Q_perp (so W_hat and Q stay exact; G needs no
    change: the kept rows are orthogonal to x): flush[0:3, slot] and flush[3:6, slot] get
    them for the caller's last pass. The caller sets the rank to n - 1."""
    u = st.u
    beta = _reflector(q, n, p)
    yv = st.work[1]
    yv[:] = 0.0
    _rows_axpy(u, n, p, 1.0, yv)
    for k in range(n):
        _axpy(-beta * p[k], yv, u[k])
    _reflect_core(st, n, p, beta, flush, slot, t)


@njit(cache=True)
def _reflector(q, n, p):
    """The Householder vector p (n,) and beta of T = I - beta p p^T with T q = -+e_{n-1}
    (q unit); returns beta."""
    sgn = 1.0 if q[n - 1] >= 0.0 else -1.0
    for k in range(n):
        p[k] = q[k]
    p[n - 1] += sgn
    pp = 0.0
    for k in range(n):
        pp += p[k] * p[k]
    return 2.0 / pp


@njit(cache=True)
def _reflect_core(st, n, p, beta, flush, slot, t):
    """The small part of `_drop` (all but the rows of U): M <- T M T, H, G, Omega <- (.) T,
    and the dropped row's Omega and H coordinates into flush[:, slot]; t (n,) scratch."""
    m = st.m
    # M <- T M T = M - beta (p t^T + t p^T) + beta^2 (p . t) p p^T, t = M p
    pt = 0.0
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += m[i, k] * p[k]
        t[i] = acc
        pt += p[i] * acc
    for i in range(n):
        for k in range(n):
            m[i, k] += (beta * beta * pt * p[k] - beta * t[k]) * p[i] - beta * t[i] * p[k]
    for arr in (st.hq, st.g, st.omega):
        for i in range(3):
            acc = 0.0
            for k in range(n):
                acc += arr[i, k] * p[k]
            acc *= beta
            for k in range(n):
                arr[i, k] -= acc * p[k]
    # x = row n - 1 now; its coordinates go to W and Q_perp (the caller's last pass), and
    # |W_i|^2 gains 2 omega_x (W_i . x) + omega_x^2 with W_i . x = G_i,x.
    for i in range(3):
        ox = st.omega[i, n - 1]
        st.scal[2] += (2.0 * st.g[i, n - 1] + ox) * ox
        flush[i, slot] = ox
        flush[3 + i, slot] = st.hq[i, n - 1]
        st.hq[i, n - 1] = st.g[i, n - 1] = st.omega[i, n - 1] = st.ell[i, n - 1] = 0.0
    for k in range(n):
        m[k, n - 1] = m[n - 1, k] = 0.0


@njit(cache=True)
def _update(st, s, y, scr):
    """One step of P = U^T M U (rank r) and Q for `LowRankScheme.update`, in place on the
    `LowRankViews` st, and the norms |L_i| of L = P W_hat - Q into st.norms.

    s (h,) is split by classical Gram-Schmidt, twice, into U^T c + v; v / |v| becomes row r
    of U (bordering M and H), or, when |v| <= 1e-12 |s|, joins Q_perp. Then up to
    `MAX_DROPS` directions are dropped: the weakest direction q of M (`_weakest`) while
    |M q| <= rtol tr(M), and whenever the rank exceeds max_rank. Q is kept as
    U^T H + Q_perp with Q_perp orthogonal to the rows of U, so that
    |L_i|^2 = sigma^2 (|(M~ (G + Omega))_i - H~_i|^2 + |Q_perp~_i|^2) costs O(r), and L itself
    (h entries) is never formed.

    Passes over the rows (when a row is appended, as in nearly every step): c = U s
    (`_rows_dot`); v = s - U^T c with c2 = U v, |v|^2 and v's dot products with Q_perp and
    W (`gs_pass`: the second Gram-Schmidt coefficients come from the same pass that forms
    v); the reflections' vectors U^T p, one pass per dropped direction; and one last pass
    (`append_pass`) that forms the new row (v - U^T c2) / |v - U^T c2|, applies the
    reflections to the rows as rank-one updates and moves the new row's and the dropped
    rows' coordinates into Q_perp and W. The new row's coordinates follow from the dot
    products with v: Q_perp_i . u_new = (Q_perp_i . v) / rho (Q_perp is orthogonal to U),
    W_i . u_new = (W_i . v - G_i . c2) / rho, rho^2 = |v|^2 - |c2|^2 (U orthonormal).

    scr: the temporaries (`lowrank_scratch`), one row each; nothing is allocated."""
    u, m, hq, g, omega, qp, wt = st.u, st.m, st.hq, st.g, st.omega, st.qp, st.wt
    if st.scal[1] < 1e-100:
        _rescale(st)
    r = int(st.scal[0])
    h = u.shape[1]
    sigma = st.scal[1] * st.a
    inv = st.w / sigma
    norm_s = math.sqrt(_dot(s, s))
    if norm_s > 0.0:
        v0 = _SCR_VECS
        c = scr[v0, :r + 1]
        c[:] = 0.0
        v = st.work[0]
        _rows_dot(u, r, 0, h, s, c)
        dots = scr[v0 + 1, :r + 7]
        gs_pass(u, r, c, s, v, st.qw, 6, dots)
        c2 = dots[:r]
        cc = 0.0
        for k in range(r):
            cc += c2[k] * c2[k]
            c[k] += c2[k]
        rho = math.sqrt(max(dots[r + 6] - cc, 0.0))
        append = rho > 1e-12 * norm_s
        d = scr[v0 + 2, :3]  # the new row's coordinates of Q_perp, which loses them
        d[:] = 0.0
        # flush[:, m]: Omega (rows 0-2) and H (rows 3-5) coordinates of the m-th dropped row
        flush = scr[0:6]
        for i in range(6):
            for k in range(MAX_DROPS):
                flush[i, k] = 0.0
        inv_rho = 0.0
        r0 = r
        if append:
            inv_rho = 1.0 / rho
            c[r] = rho
            for i in range(3):
                d[i] = dots[r + i] * inv_rho
                acc = dots[r + 3 + i]
                for k in range(r):
                    acc -= g[i, k] * c2[k]
                hq[i, r] = d[i]
                g[i, r] = acc * inv_rho
                omega[i, r] = 0.0
            r += 1
        else:  # the part of s off the factor joins Q_perp
            _rows_axpy(u, r, c2, -1.0, v)
            for i in range(3):
                _axpy(inv * y[i], v, qp[i])
        # [H; M] += w [y; c] c^T (bordered when a row was added)
        for k in range(r):
            ck = inv * c[k]
            for i in range(3):
                hq[i, k] += y[i] * ck
            for l in range(r):
                m[l, k] += c[l] * ck
        # Drop the weakest directions while they are below rtol tr(M), and beyond max_rank.
        # (r <= max_rank + 1 here, so a forced drop is the first one.) After an append the
        # reflections of the rows are deferred to the last pass: bc[j] = beta_j p_j, and
        # z[j] = T_1 ... T_{j-1} p_j is the combination of the rows (new row included) that
        # the j-th reflection's rank-one update needs.
        drops = 0
        bc, z, praw = scr[6:8], scr[8:10], scr[10:12]
        for j in range(MAX_DROPS):
            for k in range(r + 1):
                bc[j, k] = z[j, k] = praw[j, k] = 0.0
        chol = scr[_SCR_ROWS:]
        inv_d, t = scr[v0 + 7], scr[v0 + 8]
        while r > 0 and drops < MAX_DROPS:
            forced = r > st.max_rank
            tr = 0.0
            for k in range(r):
                tr += m[k, k]
            q = scr[v0 + 3, :r]
            if tr > 0.0:
                res = _weakest(m, r, st.rtol * tr, chol, q, inv_d)
                if not (forced or res <= st.rtol * tr):
                    break
            elif forced:  # M = 0 (underflow): any row will do
                q[:] = 0.0
                q[r - 1] = 1.0
            else:
                break
            pv = scr[v0 + 4, :r]
            if append:
                beta = _reflector(q, r, pv)
                _reflect_core(st, r, pv, beta, flush, drops, t)
                for k in range(r):
                    bc[drops, k] = beta * pv[k]
                    praw[drops, k] = z[drops, k] = pv[k]
                for j in range(drops - 1, -1, -1):  # z <- T_j z, T_j = I - beta_j p_j p_j^T
                    pz = 0.0
                    for k in range(r0 + 1):
                        pz += praw[j, k] * z[drops, k]
                    for k in range(r0 + 1):
                        z[drops, k] -= bc[j, k] * pz
            else:
                _drop(st, r, q, pv, flush, drops, t)
            r -= 1
            drops += 1
        if append:
            # The reflections' vectors U_ext^T z_j, with the new row (v - U^T c2) / rho.
            yv1 = st.work[1]
            yv2 = yv1 if drops < 2 else scr[v0 + 9, :h]
            for j in range(drops):
                yv = yv1 if j == 0 else yv2
                yv[:] = 0.0
                zn = z[j, r0] * inv_rho
                coef = scr[v0 + 5, :r0]
                for k in range(r0):
                    coef[k] = z[j, k] - zn * c2[k]
                _rows_axpy(u, r0, coef, 1.0, yv)
                _axpy(zn, v, yv)
            fc = scr[12:18]
            for i in range(6):
                for k in range(3):
                    fc[i, k] = 0.0
            for i in range(3):
                fc[i, 0] = -d[i]
                fc[i, 1], fc[i, 2] = flush[3 + i, 0], flush[3 + i, 1]
                fc[3 + i, 1], fc[3 + i, 2] = flush[i, 0], flush[i, 1]
            append_pass(u, r0, c2, inv_rho, v, drops, bc, yv1, yv2, st.qw, fc, st.work[2])
            for i in range(3):
                h0, h1 = flush[3 + i, 0], flush[3 + i, 1]
                st.qsq[i] = max(st.qsq[i] - d[i] * d[i] + (h0 * h0 + h1 * h1), 0.0)
        else:
            # Last pass over Q_perp and W: the dropped rows x_m (rows r .. r + drops - 1 of
            # u) into W and Q_perp.
            for i in range(3):
                qpi, wti = qp[i], wt[i]
                h0, o0 = flush[3 + i, 0], flush[i, 0]
                h1, o1 = flush[3 + i, 1], flush[i, 1]
                if drops == 1:
                    x0 = u[r]
                    for j in range(h):
                        qpi[j] += h0 * x0[j]
                        wti[j] += o0 * x0[j]
                elif drops == 2:
                    x0, x1 = u[r + 1], u[r]
                    for j in range(h):
                        qpi[j] += h0 * x0[j] + h1 * x1[j]
                        wti[j] += o0 * x0[j] + o1 * x1[j]
                st.qsq[i] = _dot(qpi, qpi)
    st.scal[0] = r
    st.scal[1] = sigma
    # U L = sigma (M~ (G + Omega) - H~); |L_i|^2 = |U L_i|^2 + sigma^2 |Q_perp~_i|^2
    for i in range(3):
        nl = 0.0
        for k in range(r):
            acc = 0.0
            for l in range(r):
                acc += (g[i, l] + omega[i, l]) * m[l, k]
            e = sigma * (acc - hq[i, k])
            st.ell[i, k] = e
            nl += e * e
        st.norms[i] = math.sqrt(nl + sigma * sigma * st.qsq[i])


@njit(cache=True)
def _weight_norm(st):
    """Frobenius norm of W_hat = W + U^T Omega from |W|^2 + 2 <G, Omega> + |Omega|^2 (U has
    orthonormal rows; |W|^2 = scal[2] is carried along)."""
    r = int(st.scal[0])
    sq = st.scal[2]
    for i in range(3):
        for k in range(r):
            sq += (2.0 * st.g[i, k] + st.omega[i, k]) * st.omega[i, k]
    return math.sqrt(max(sq, 0.0))


@njit(cache=True)
def _adapt(st, s_bar, b0, e, gain, c, eps, out_estimate, us):
    """`LowRankScheme.estimate_then_adapt` in place on the `LowRankViews` st: the estimate
    W_hat[b]^T s_bar (into out_estimate (3,)), then one step of the adaptive law with the
    norms |L_i| of the last update; |W|^2 (scal[2]) follows. The block is rows
    b0 .. b0 + len(s_bar). us: scratch, at least max_rank + 1 long."""
    u, m, g, omega, ell, wt = st.u, st.m, st.g, st.omega, st.ell, st.wt
    r = int(st.scal[0])
    sigma = st.scal[1]
    nb = s_bar.shape[0]
    us = us[:r]
    _rows_dot(u, r, b0, b0 + nb, s_bar, us)
    ss = _dot(s_bar, s_bar)
    d_sq = 0.0
    for i in range(3):
        w_i = wt[i, b0:b0 + nb]
        w_s = _dot(w_i, s_bar)
        est = w_s
        for k in range(r):
            est += omega[i, k] * us[k]
        out_estimate[i] = est
        scale = gain * c * sigma / (st.norms[i] + eps)
        # Omega -= scale (U L) M
        for k in range(r):
            acc = 0.0
            for l in range(r):
                acc += ell[i, l] * m[l, k]
            omega[i, k] -= scale * acc
        ge = gain * e[i]
        _axpy(ge, s_bar, w_i)
        for k in range(r):
            g[i, k] += ge * us[k]
        d_sq += 2.0 * ge * w_s + ge * ge * ss
    st.scal[2] += d_sq


@njit(cache=True, inline="always")  # as `lowrank_views`
def _views_of(st):
    return lowrank_views(st.rows, st.core, st.vec, st.a, st.w, st.max_rank, st.rtol)


@njit(cache=True)
def lowrank_update(st, s, y):
    """`LowRankScheme.update` on the `LowRankState` st: P and Q advance with s (h,) and
    y (3,), |L_i| into the norms (`_update`)."""
    _update(_views_of(st), s, y, st.scratch)


@njit(cache=True)
def lowrank_adapt(st, s_bar, b0, e, gain, c, eps, out_estimate):
    """`LowRankScheme.estimate_then_adapt` on the `LowRankState` st (`_adapt`)."""
    _adapt(_views_of(st), s_bar, b0, e, gain, c, eps, out_estimate,
           st.scratch[_SCR_VECS + 6])


@njit(cache=True)
def lowrank_weight_norm(st):
    """|W_hat| (Frobenius) of the `LowRankState` st (`_weight_norm`)."""
    return _weight_norm(_views_of(st))


@njit(cache=True)
def lowrank_leak_norm(st):
    """|L| (Frobenius) of the last update of the `LowRankState` st."""
    norms = _views_of(st).norms
    return math.sqrt(norms[0] ** 2 + norms[1] ** 2 + norms[2] ** 2)


@njit(cache=True)
def lowrank_update_buffers(rows, core, vec, a, w, max_rank, rtol, s, y):
    """`lowrank_update` with the state's parts as arguments: the entry point for Python
    callers (numba unpacks a NamedTuple argument more slowly than its arrays)."""
    _update(lowrank_views(rows, core, vec, a, w, max_rank, rtol), s, y,
            lowrank_scratch(rows.shape[1], max_rank))


@njit(cache=True)
def lowrank_adapt_buffers(rows, core, vec, a, w, max_rank, rtol, s_bar, b0, e, gain, c, eps,
                          out_estimate):
    """`lowrank_adapt` with the state's parts as arguments (see `lowrank_update_buffers`)."""
    _adapt(lowrank_views(rows, core, vec, a, w, max_rank, rtol), s_bar, b0, e, gain, c, eps,
           out_estimate, np.empty(max_rank + 1))


@intrinsic
def _float_bits(typingctx, x):
    """The IEEE 754 bits of a float64 as an int64 (a bitcast)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, i):
    """The float64 with the IEEE 754 bits of an int64 (a bitcast)."""
    if i != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


#: `vexp`'s constants: its argument range (below: 0, above: inf, as exp), the round-to-integer
#: shifter 1.5 2^52 and its bits, 1 / ln 2, ln 2 in two parts (ln2_hi has 32 significant
#: bits, so k ln2_hi is exact for |k| < 2^21) and the coefficients of the rational
#: approximation of exp on [-ln2 / 2, ln2 / 2] (FDLIBM's e_exp.c).
_EXP_LO, _EXP_HI = -1400.0, 710.0
_EXP_SHIFT = 6755399441055744.0
_EXP_SHIFT_BITS = 0x4338000000000000
_INV_LN2 = 1.44269504088896338700e00
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_EXP_P1 = 1.66666666666666019037e-01
_EXP_P2 = -2.77777777770155933842e-03
_EXP_P3 = 6.61375632143793436117e-05
_EXP_P4 = -1.65339022054652515390e-06
_EXP_P5 = 4.13813679705723846039e-08


@njit(cache=True, error_model="numpy")
def vexp(x):
    """exp(x) for a float64, within 1 ulp of the exact value, as plain IEEE operations
    without branches, so that a loop of it vectorises without fast-math (libm's exp is a
    call per element): x = k ln 2 + r (|r| <= ln2 / 2, k rounded by the shifter), FDLIBM's
    rational approximation of exp(r), and 2^k applied as two exact powers of two (the
    result is rounded once, also where it is subnormal). Underflows to 0 below about -745.1,
    overflows to inf above about 709.8; NaN stays NaN. The same bits on every CPU and in
    every loop (scalar or vector: no reductions, no FMA contraction)."""
    x = min(max(x, _EXP_LO), _EXP_HI)
    t = x * _INV_LN2 + _EXP_SHIFT
    kf = t - _EXP_SHIFT  # k = round(x / ln 2), exactly
    hi = x - kf * _LN2_HI
    lo = kf * _LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_EXP_P1 + rr * (_EXP_P2 + rr * (_EXP_P3 + rr * (_EXP_P4 + rr * _EXP_P5))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    k = _float_bits(t) - _EXP_SHIFT_BITS
    k1 = _float_bits(kf * 0.5 + _EXP_SHIFT) - _EXP_SHIFT_BITS  # round(k / 2)
    k2 = k - k1  # both in [-1011, 513] over the clamped range: normal powers of two
    return (y * _bits_float((k1 + 1023) << 52)) * _bits_float((k2 + 1023) << 52)


@njit(cache=True)
def rbf_bank(v, idx, mid, inv_half, starts, a_t, row_lo, row_hi, b, out):
    """`rbf_bank_into` with its scratch allocated here (the entry point for Python callers)."""
    d = idx.shape[0]
    rbf_bank_into(v, idx, mid, inv_half, starts, a_t, row_lo, row_hi, b, out,
                  np.empty(d + starts.shape[0]), np.empty(out.shape[0]),
                  np.empty(d + 1, dtype=np.int64))


@njit(cache=True)
def rbf_bank_into(v, idx, mid, inv_half, starts, a_t, row_lo, row_hi, b, out, xa, acc, cols):
    """The stacked Gaussian regressor of `tiltquad.rbf.RBFBank` into out (n,):
    x = (v[idx] - mid) * inv_half, block norms |x_k|^2 appended (xa), then
    out = exp(A xa + b) with A given transposed (a_t, (cols, n)) and, per column, the rows
    [row_lo, row_hi) where it is non-zero (A is block diagonal: each network sees its inputs,
    inputs starts[k] .. starts[k + 1] - 1 and the norm column d + k, all over the same rows).

    Per network: its rows of A xa + b summed four columns a pass (the products of a pass
    added pairwise, then to the sum), then their exponentials (`vexp`) while they are in
    the L1 cache. Scratch (nothing is allocated): xa (d + nk,), acc (n,) (a local
    accumulator: no aliasing with a_t, so loops vectorise), cols (d + 1,) int64."""
    d = idx.shape[0]
    nk = starts.shape[0]
    for i in range(d):
        xa[i] = (v[idx[i]] - mid[i]) * inv_half[i]
    for k in range(nk):
        end = starts[k + 1] if k + 1 < nk else d
        sq = 0.0
        for i in range(starts[k], end):
            sq += xa[i] * xa[i]
        xa[d + k] = sq
    for k in range(nk):
        end = starts[k + 1] if k + 1 < nk else d
        nc = 0
        for i in range(starts[k], end):
            cols[nc] = i
            nc += 1
        cols[nc] = d + k
        nc += 1
        lo, hi = row_lo[d + k], row_hi[d + k]
        # Views of the network's rows, indexed from 0: with range(lo, hi) the index may be
        # negative as far as numba knows, and its wraparound check stops LLVM vectorising.
        ak = acc[lo:hi]
        copy_into(ak, b[lo:hi])
        c = 0
        while c + 4 <= nc:
            a0, a1 = a_t[cols[c], lo:hi], a_t[cols[c + 1], lo:hi]
            a2, a3 = a_t[cols[c + 2], lo:hi], a_t[cols[c + 3], lo:hi]
            x0, x1, x2, x3 = xa[cols[c]], xa[cols[c + 1]], xa[cols[c + 2]], xa[cols[c + 3]]
            for j in range(ak.shape[0]):
                ak[j] += (a0[j] * x0 + a1[j] * x1) + (a2[j] * x2 + a3[j] * x3)
            c += 4
        while c < nc:
            a0, x0 = a_t[cols[c], lo:hi], xa[cols[c]]
            for j in range(ak.shape[0]):
                ak[j] += a0[j] * x0
            c += 1
        ok = out[lo:hi]
        for j in range(ak.shape[0]):
            ok[j] = vexp(ak[j])  # vectorised (`vexp`)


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


@njit(cache=True)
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
