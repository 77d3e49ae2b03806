"""Layer 2 of the allocator: small QPs solved by DAQP (`Qp`, one warm-started workspace each),
on the healthy rotors' 3 n_h thrust-vector components (docs/allocation.md, "Layers").

Constraints of every QP: z >= T_min as a bound, each rotor's tilt half-spaces and its thrust
polytope (`tiltquad.allocation.polytope`). Objectives, u = A_u f the force and tau = A_tau f
the torque rows of A_h f:

    a. exact:        min 1/2 ||f||^2                                 s.t.  A_h f = w
    b. torque first: min 1/2 ||A_u f - u||^2 + eps/2 ||f||^2         s.t.  A_tau f = tau
    c. weighted:     min 1/2 ||A_tau f - tau||^2 + 1/(2 W) (||A_u f - u||^2 + eps ||f||^2)

(eps = 1e-6, W = 1e4; the equalities in an orthonormal basis of the rows' range, so that a lost
rank leaves no dependent rows). The answer is (a)'s if (a) is feasible, else (b)'s if the
torque is attainable, else (c)'s; with the continuity term (`tiltquad.allocation.continuity`)
each objective adds 1/2 (f - f_prev)^T M (f - f_prev) with weights 1, 1, 1/W.

Which QP is tried first changes no answer, only the time: (a) first, unless the pseudo-inverse
broke a limit by more than 0.1 T_max, when (b) goes first and (a) follows only if (b)'s force
error is below 1e-2 N; (b) is skipped when the torque lies beyond the support function of the
attainable torques in 64 directions; with the continuity term (a) is skipped when the demand
lies beyond the support of the attainable wrenches in the normal direction of the last
saturated answer (`separated`, from that answer's KKT conditions, `remember_normal`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import daqp
import numpy as np
from numba import njit

from .answer import MASK_BITS

if TYPE_CHECKING:
    from .answer import Allocation
    from .continuity import Continuity
    from .problem import Problem
    from .settings import Settings

INF = 1e30  # DAQP's infinity
EPS_REG = 1e-6  # regularisation of QPs (b) and (c), relative to the unit weight of ||A_u f - u||^2
TORQUE_WEIGHT = 1e4  # W of QP (c)
# Speed only: above this pseudo-inverse violation (of T_max) try QP (b) first.
ORDER_VIOLATION = 0.10
# With (b) first, (a) is tried when (b)'s force error is below this (N): (b)'s regularisation
# alone leaves at most ~3e-4 N on a feasible demand.
NEAR_FEASIBLE = 1e-2
TORQUE_DIRECTIONS = 64  # directions of the torque support check (speed only)
DAQP_SETTINGS = {"primal_tol": 1e-10, "iter_limit": 2000}  # DAQP's, for every workspace

#: A QP answer: the minimiser x (an array, 3 n_h), the multipliers (bounds, equalities, rows),
#: the workspace that solved it and the optimal cost.
Answer = tuple[np.ndarray, np.ndarray, "Qp", float]
#: Per constraint (bounds, equalities, rows): (rotor, is a tilt face, label), or None.
Label = tuple[int, bool, str] | None


class Qp:
    """A DAQP workspace: min 1/2 x^T H x + q^T x s.t. lo <= x <= hi, E x = e, G x <= g.

    Set up once; each solve updates q and/or e and warm-starts from the last active set.

    Args:
        h: H, shape (N, N); e: E, shape (n_eq, N), or None; g, g_upper: G (rows, N) and g.
        bound_lo, bound_hi: the bounds, shape (N,); settings: DAQP's settings.
        bound_names, g_names: the labels of the bounds and of G's rows (`Label`).
    """

    def __init__(
        self,
        h: np.ndarray,
        e: np.ndarray | None,
        g: np.ndarray,
        g_upper: np.ndarray,
        bound_lo: np.ndarray,
        bound_hi: np.ndarray,
        settings: dict[str, float],
        bound_names: list[Label],
        g_names: list[Label],
    ) -> None:
        n_eq = 0 if e is None else e.shape[0]
        self.n_bounds = len(bound_lo)
        self.n_eq = n_eq
        self.eq = slice(self.n_bounds, self.n_bounds + n_eq)
        rows = g if e is None else np.vstack([e, g])
        self.rows = np.ascontiguousarray(rows, dtype=float)  # E and G (layer 3 edits G rows)
        self.g_start = self.n_bounds + n_eq  # index of the first G row among all constraints
        self.upper = np.concatenate([bound_hi, np.zeros(n_eq), g_upper])
        self.lower = np.concatenate([bound_lo, np.zeros(n_eq), np.full(len(g_upper), -INF)])
        # Per constraint (bounds, equalities, rows): (rotor, is a tilt face, label) or None.
        self.names: list[Label] = bound_names + [None] * n_eq + g_names
        # The same for `tiltquad.allocation.answer.finish_kernel`: per constraint its rotor
        # (-1: none), whether it is a tilt face and the bit of its label in ``label_list``
        # (-1: none; layer 3 rewrites its labels, not the rotors and faces, and has no
        # label bits: ``label_cache`` None); the active labels by bit mask; scratch for the
        # active constraints' indices.
        self.label_list: list[str] = []
        bits: dict[str, int] = {}
        rows_of = []
        for name in self.names:
            if name is None:
                rows_of.append((-1, 0, -1))
                continue
            bit = bits.setdefault(name[2], len(bits))
            rows_of.append((name[0], int(name[1]), bit if bit < MASK_BITS else -1))
        self.label_list = list(bits)
        self.rows_of = np.array(rows_of, dtype=np.int64).reshape(-1, 3).T.copy()
        self.rows_of.setflags(write=False)
        self.label_cache: dict[int, tuple[str, ...]] | None = (
            {} if len(bits) <= MASK_BITS else None)
        self.codes = np.zeros(len(self.names), dtype=np.int64)
        sense = np.zeros(len(self.upper), dtype=np.int32)
        sense[self.eq] = 5  # equality
        self.h_version = 0  # the continuity metric its H holds (layer 2's prox workspaces)
        # Layer 3's workspaces: where its per-call rows go (`tiltquad.allocation.rates`).
        self.rate_index: tuple[np.ndarray, np.ndarray, np.ndarray, list[Label]] | None = None
        self.model = daqp.Model()
        self.model.settings = settings
        exitflag, _ = self.model.setup(
            np.ascontiguousarray(h), np.zeros(h.shape[0]), np.ascontiguousarray(rows),
            self.upper.copy(), self.lower.copy(), sense,
        )
        if exitflag < 0:
            raise RuntimeError(f"DAQP setup failed with exit flag {exitflag}")

    def solve(
        self, q: np.ndarray | None, e: np.ndarray | None, h: np.ndarray | None = None
    ) -> Answer | None:
        """Update q and/or e (and H if given), solve. Returns the `Answer`; None if DAQP
        finds no solution (infeasible or failed)."""
        if e is not None:
            self.upper[self.eq] = e
            self.lower[self.eq] = e
            if h is not None:
                self.model.update(H=h, f=q, bupper=self.upper, blower=self.lower)
            elif q is not None:
                self.model.update(f=q, bupper=self.upper, blower=self.lower)
            else:
                self.model.update(bupper=self.upper, blower=self.lower)
        elif h is not None:
            self.model.update(H=h, f=q)
        elif q is not None:
            self.model.update(f=q)
        return self._run()

    def solve_all(self, q: np.ndarray, e: np.ndarray | None, h: np.ndarray) -> Answer | None:
        """Like ``solve``, after ``rows``, ``upper`` and ``lower`` were edited in place:
        every datum updated at once."""
        if e is not None:
            self.upper[self.eq] = e
            self.lower[self.eq] = e
        self.model.update(H=h, f=q, A=self.rows, bupper=self.upper, blower=self.lower)
        return self._run()

    def _run(self) -> Answer | None:
        x, fval, exitflag, info = self.model.solve()
        if exitflag != 1:
            return None
        if not math.isfinite(sum(x.tolist())):
            return None
        return x, info["lam"], self, fval


def active_rows(answer: Answer) -> Answer:
    """What `tiltquad.allocation.answer.finish` reads the active constraints from: the answer
    itself (its nonzero multipliers, labelled by its workspace's ``names``; see
    `active_labels` for the labels themselves)."""
    return answer


def active_labels(answer: Answer) -> list[Label]:
    """The labels of the constraints with nonzero multipliers."""
    names = answer[2].names
    return [names[k] for k in np.flatnonzero(answer[1]).tolist()]


def layer2_plain(
    s: Settings, wq: np.ndarray, wl: list[float], w: np.ndarray, peak: float, problem: Problem,
    violation: float,
) -> tuple[Answer | None, str]:
    """`layer2` without the continuity term (no previous answer): the hot path.

    Args:
        s: the allocator's settings; wq: the demand the QPs see (w scaled below the cap),
            shape (6,); wl: w as a list; w: the demand; peak: max |w_k|.
        problem: the healthy rotors' precomputation.
        violation: a lower bound of the pseudo-inverse's largest violation / T_max.

    Returns:
        The answer (None if every QP failed) and its step.
    """
    exact_first = violation < ORDER_VIOLATION
    answer, step = None, "exact"
    if exact_first:
        answer = solve_exact(s, wq, problem)
    if answer is None:
        step = "weighted"
        d = demand(wq, peak, problem, _NO_LIN)
        if d.reachable:
            answer = problem.qp_torque.solve(d.q_b, d.e_b)
            step = "torque_first"
        if answer is None:
            answer = problem.qp_weighted.solve(d.q_c, None)
            step = "weighted"
        elif not exact_first:
            if force_error2(answer, wl, wq, w) <= NEAR_FEASIBLE * NEAR_FEASIBLE:
                exact = solve_exact(s, wq, problem)
                if exact is not None:
                    answer, step = exact, "exact"
    return answer, step


def solve_exact(s: Settings, wq: np.ndarray, problem: Problem) -> Answer | None:
    """QP (a) without the continuity term; None if the demand is infeasible (or, at lost
    rank, outside the range)."""
    answer = problem.qp_exact.solve(None, wq if problem.fast else problem.range_basis_t @ wq)
    if answer is None:
        return None
    if not problem.fast and np.abs(problem.a @ answer[0] - wq).max() > s.tolerance:
        return None
    return answer


def layer2(
    s: Settings,
    wq: np.ndarray,
    wl: list[float],
    w: np.ndarray,
    peak: float,
    problem: Problem,
    violation: float,
    cont: Continuity | None,
    qps: tuple[Qp, Qp, Qp] | None = None,
    start: str = "",
    separated: bool = False,
    prepare: Callable[[Qp], None] | None = None,
) -> tuple[Answer | None, str]:
    """The QP answer of layer 2 with the continuity term (or, with ``qps`` = the rate
    workspaces, of layer 3) and its step; arguments as `layer2_plain`.

    Args:
        cont: the continuity term, or None (layer 3 without it).
        qps: layer 3's workspaces (exact, torque first, weighted), or None: layer 2's.
        start: the step to begin with (layer 3: the step layer 2 ended at; the steps before
            it are known to be infeasible).
        separated: the demand is known to be out of (a)'s reach.
        prepare: with ``qps``, called on a workspace before each of its solves (layer 3
            writes its rows of this call).
    """
    if qps is not None:
        qp_a, qp_b, qp_c = qps
        lin, version = (_NO_LIN, None) if cont is None else (cont.lin, None)
        h_a, h_b, h_c = ((problem.h_a, problem.h_b, problem.h_c) if cont is None
                         else (cont.h_a, cont.h_b, cont.h_c))
    elif cont is not None:
        qp_a, qp_b, qp_c = problem.qp_exact_prox, problem.qp_torque_prox, problem.qp_weighted_prox
        lin, version, h_a, h_b, h_c = cont.lin, cont.version, cont.h_a, cont.h_b, cont.h_c
    else:
        qp_a, qp_b, qp_c = problem.qp_exact, problem.qp_torque, problem.qp_weighted
        lin, version, h_a, h_b, h_c = _NO_LIN, None, None, None, None
    zero_q = problem.zero_q
    exact = (s, problem, wq, qp_a, h_a, lin if cont is not None else None, version, prepare)
    exact_first = violation < ORDER_VIOLATION and not separated
    answer, step = None, "exact"
    if separated and not start:
        start = "torque_first"
    if exact_first and (start == "" or start == "exact"):
        answer = _exact(*exact)
    if answer is None:
        step = "weighted"
        d = demand(wq, peak, problem, lin)
        if start != "weighted" and d.reachable:
            if cont is None:
                answer = _run(qp_b, d.q_b, d.e_b, h_b, version, prepare, zero_q)
            elif exact_first or start == "torque_first":
                answer = _run(qp_b, d.q_b_lin, d.e_b, h_b, version, prepare, zero_q)
            else:
                # With the continuity term (b)'s force error is not the least one, so it
                # cannot rule (a) out: (b) without it decides whether (a) is tried.
                plain = (problem.qp_torque.solve(d.q_b, d.e_b) if qps is None else
                         _run(qp_b, d.q_b, d.e_b, problem.h_b, None, prepare, zero_q))
                if plain is not None and force_error2(plain, wl, wq, w) <= (
                        NEAR_FEASIBLE * NEAR_FEASIBLE):
                    answer = _exact(*exact)
                    if answer is not None:
                        return answer, "exact"
                answer = (_run(qp_b, d.q_b_lin, d.e_b, h_b, version, prepare, zero_q)
                          if plain is not None else None)
            step = "torque_first"
        if answer is None:
            answer = _run(qp_c, d.q_c if cont is None else d.q_c_lin, None, h_c, version,
                          prepare, zero_q)
            step = "weighted"
        elif not exact_first and start != "torque_first" and cont is None:
            if force_error2(answer, wl, wq, w) <= NEAR_FEASIBLE * NEAR_FEASIBLE:
                better = _exact(*exact)
                if better is not None:
                    answer, step = better, "exact"
    return answer, step


def _exact(s: Settings, problem: Problem, wq: np.ndarray, qp: Qp, h: np.ndarray | None,
           lin: np.ndarray | None, version: int | None,
           prepare: Callable[[Qp], None] | None) -> Answer | None:
    """QP (a) of `layer2` in workspace ``qp`` (q = -lin with the continuity term's linear
    part ``lin``); None if the demand is infeasible (or, at lost rank, outside the range)."""
    e = wq if problem.fast else problem.range_basis_t @ wq
    answer = _run(qp, None if lin is None else -lin, e, h, version, prepare, problem.zero_q)
    if answer is None:
        return None
    if not problem.fast and (np.abs(problem.a @ answer[0] - wq).max() > s.tolerance):
        return None
    return answer


def _run(qp: Qp, q: np.ndarray | None, e: np.ndarray | None, h: np.ndarray | None,
         version: int | None, prepare: Callable[[Qp], None] | None,
         zero_q: np.ndarray) -> Answer | None:
    """One solve of `layer2`: with ``prepare`` (layer 3) the workspace's rows written first
    and every datum updated; else with H only when the continuity metric ``version`` (None:
    no continuity term, H as given) changed since this workspace's last solve."""
    if prepare is not None:
        prepare(qp)
        return qp.solve_all(q if q is not None else zero_q, e, h)
    if version is not None:
        if qp.h_version == version:
            return qp.solve(q, e, None)
        qp.h_version = version
    return qp.solve(q, e, h)


def separated(wq: np.ndarray, peak: float, previous: Allocation, problem: Problem) -> bool:
    """True if wq is certainly outside the QPs' attainable wrench set: beyond its
    support h(d) in the direction d normal to that set at the last saturated QP answer
    (from its KKT conditions, `remember_normal`), which along a saturated trajectory
    nearly always separates. Saves (a) and the plain (b) of the continuity path in
    saturation (speed only: a False never changes an answer, a True is a certificate).

    The same compiled call makes the demand's QP data (`demand`) with the continuity term
    of ``problem`` (its `tiltquad.allocation.continuity.continuity_term` of this call)."""
    if previous.feasible:
        return False
    cont = problem.continuity
    lin = _NO_LIN if cont is None else cont.lin
    d = problem.demand
    pending = problem.pending_normal
    if pending is None:
        x = lam = _NO_X
        w_prev = _NO_W
        flags = HAVE_SEPARATOR if d.have_separator else 0
    else:
        x, lam, w_prev, flags = pending
        problem.pending_normal = None
    beyond, d.reachable, d.have_separator = demand_kernel(
        wq, lin, problem.qp_consts, problem.qp_sizes, d.buffer, x, lam, w_prev, 1e-9 * peak,
        1e-9 * (1.0 + peak), flags)
    d.source, d.lin = wq, lin
    return beyond


def remember_normal(answer: Answer, step: str, wq: np.ndarray, problem: Problem) -> None:
    """Store d, a normal of the QPs' attainable wrench set at a saturated answer x, for
    `separated`: from the KKT conditions, A^T d is in the normal cone of the limits at
    x, with d = [u - A_u x; -Q_tau lambda_eq] for QP (b) (lambda_eq: the multipliers of
    Q_tau^T A_tau f = Q_tau^T tau) and d = [(u - A_u x) / W; tau - A_tau x] for (c).
    (Made in `separated`'s compiled call, when next needed, from the answer kept here.)"""
    problem.pending_normal = (answer[0], answer[1], wq,
                              PENDING_TORQUE if step == "torque_first" else PENDING)


def demand(wq: np.ndarray, peak: float, problem: Problem, lin: np.ndarray) -> DemandData:
    """``problem``'s `DemandData` for the demand ``wq`` (6,) and the continuity term's linear
    part ``lin`` (empty: none): the one `separated` made, if for these, else made here."""
    d = problem.demand
    if d.source is not wq or d.lin is not lin:
        _, d.reachable, _ = demand_kernel(wq, lin, problem.qp_consts, problem.qp_sizes,
                                          d.buffer, _NO_X, _NO_X, _NO_W, 1e-9 * peak, 0.0, 0)
        d.source, d.lin = wq, lin
    return d


def force_error2(answer: Answer, wl: list[float], wq: np.ndarray, w: np.ndarray) -> float:
    """||A_u x - u||^2 of a QP (b) answer without the continuity term, from its optimal
    cost: 2 fval + ||u||^2 - eps ||x||^2."""
    x, fval = answer[0], answer[3]
    u2 = wl[0] * wl[0] + wl[1] * wl[1] + wl[2] * wl[2] if wq is w else float(wq[:3] @ wq[:3])
    return 2.0 * fval + u2 - EPS_REG * float(x @ x)


_NO_LIN = np.zeros(0)  # no continuity term
_NO_X = np.zeros(0)  # no pending answer (the types of DAQP's x and multipliers)
_NO_W = np.zeros(6)
#: `demand_kernel`'s flags: ``buffer`` holds a separator; an answer's normal is pending (to
#: make first), of QP (b) (else (c)).
HAVE_SEPARATOR, PENDING, PENDING_TORQUE = 1, 2, 6


class DemandData:
    """The per-demand data of layer 2's QPs (b) and (c) and the separator of `separated`,
    written by `demand_kernel` into one buffer (3 n_h variables, n_e torque equalities):
    [separator d (6); q_b; e_b; q_b_lin = q_b - M f_prev; q_c; q_c_lin = q_c - M f_prev / W],
    the QP data also as views; ``reachable``: the torque passes the support check;
    ``have_separator``: d is the last saturated answer's normal; ``source``, ``lin``: the
    demand and linear term the QP data are for."""

    __slots__ = ("buffer", "q_b", "e_b", "q_b_lin", "q_c", "q_c_lin", "reachable",
                 "have_separator", "source", "lin")

    def __init__(self, nx: int, ne: int) -> None:
        self.buffer = np.zeros(6 + 4 * nx + ne)
        b = self.buffer[6:]
        self.q_b, self.e_b = b[:nx], b[nx:nx + ne]
        self.q_b_lin, self.q_c, self.q_c_lin = (b[nx + ne:2 * nx + ne],
                                                b[2 * nx + ne:3 * nx + ne], b[3 * nx + ne:])
        self.reachable = False
        self.have_separator = False
        self.source: np.ndarray | None = None
        self.lin: np.ndarray | None = None


def qp_consts(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """`demand_kernel`'s constants of ``problem`` in one read-only array, [A_h (6 x 3 n_h);
    Q_tau^T (n_e x 3); the stacked wrench points (P x 6, ``count`` per rotor); the torque
    support check's directions (D x 6) and support (D); the (b) and (c) maps
    ((3 n_h + n_e) x 6, 3 n_h x 6)], each flattened by rows, and their sizes
    [3 n_h, n_e, P, count, D]."""
    parts = (problem.a, problem.torque_basis_t, problem.wrench_points, problem.torque_dirs,
             problem.torque_support, problem.torque_map, problem.weighted_map)
    consts = np.concatenate([np.ascontiguousarray(p, dtype=float).ravel() for p in parts])
    sizes = np.array([problem.a.shape[1], problem.torque_basis_t.shape[0],
                      problem.wrench_points.shape[0], problem.wrench_shape[1],
                      problem.torque_dirs.shape[0]], dtype=np.int64)
    consts.setflags(write=False)
    sizes.setflags(write=False)
    return consts, sizes


@njit(cache=True)
def demand_kernel(wq, lin, consts, sizes, buffer, x, lam, w_prev, tol_reach, tol_sep, flags):
    """The compiled part of `separated` and `demand` (constants: `qp_consts`; ``buffer``:
    `DemandData`'s).

    With `PENDING` in ``flags``, first the separator d of the answer x (3 n_h,),
    multipliers lam, of QP (b) if `PENDING_TORQUE` else (c), for the demand w_prev (6,)
    (`remember_normal`): none if its norm is zero or not finite. Then the QP data of wq (6,):
    [q_b; e_b] = torque_map wq, q_c = weighted_map wq, and with ``lin`` (3 n_h,; empty:
    none) q_b - lin and q_c - lin / W.

    Returns:
        (wq . d - h(d) > tol_sep > 0 with a separator (False without), whether the torque
        passes the support check (max over the directions of dirs wq - support <=
        tol_reach), whether the buffer holds a separator).
    """
    nx, ne, npts, count, ndirs = sizes[0], sizes[1], sizes[2], sizes[3], sizes[4]
    o = 0
    a = consts[o:o + 6 * nx].reshape(6, nx)
    o += 6 * nx
    basis_t = consts[o:o + 3 * ne].reshape(ne, 3)
    o += 3 * ne
    points = consts[o:o + 6 * npts].reshape(npts, 6)
    o += 6 * npts
    dirs = consts[o:o + 6 * ndirs].reshape(ndirs, 6)
    o += 6 * ndirs
    support = consts[o:o + ndirs]
    o += ndirs
    torque_map = consts[o:o + 6 * (nx + ne)].reshape(nx + ne, 6)
    o += 6 * (nx + ne)
    weighted_map = consts[o:o + 6 * nx].reshape(nx, 6)
    sep = buffer[:6]
    out = buffer[6:]
    have_sep = (flags & HAVE_SEPARATOR) != 0
    if flags & PENDING:
        torque_first = (flags & PENDING_TORQUE) == PENDING_TORQUE
        have_sep = _normal(x, lam, nx, ne if torque_first else 0, torque_first, w_prev, a,
                           basis_t, sep)
    beyond = False
    if have_sep and tol_sep > 0.0:
        beyond = _support_gap(points, count, sep, wq) > tol_sep
    worst = -math.inf
    for r in range(ndirs):
        acc = 0.0
        for c in range(6):
            acc += dirs[r, c] * wq[c]
        if acc - support[r] > worst:
            worst = acc - support[r]
    rows_b = nx + ne
    for r in range(rows_b):
        acc = 0.0
        for c in range(6):
            acc += torque_map[r, c] * wq[c]
        out[r] = acc
    for r in range(nx):
        acc = 0.0
        for c in range(6):
            acc += weighted_map[r, c] * wq[c]
        out[rows_b + nx + r] = acc
    if lin.shape[0]:
        for r in range(nx):
            out[rows_b + r] = out[r] - lin[r]
            out[rows_b + 2 * nx + r] = out[rows_b + nx + r] - lin[r] / TORQUE_WEIGHT
    return beyond, worst <= tol_reach, have_sep


@njit(cache=True)
def _support_gap(points, count, d, wq):
    """wq . d - h(d) (`tiltquad.allocation.polytope.support_of_points`: points (n_h count,
    6), each rotor's ``count`` rows)."""
    support = 0.0
    for start in range(0, points.shape[0], count):
        best = -math.inf
        for r in range(start, start + count):
            acc = 0.0
            for c in range(points.shape[1]):
                acc += points[r, c] * d[c]
            if acc > best:
                best = acc
        support += best
    acc = 0.0
    for c in range(wq.shape[0]):
        acc += wq[c] * d[c]
    return acc - support


@njit(cache=True)
def _normal(x, lam, eq_start, n_eq, torque_first, wq, a, basis_t, out):
    """`remember_normal`'s d, normalised, into ``out`` (6,); False if its norm is zero or not
    finite. a = A_h (6, 3 n_h), basis_t = Q_tau^T (n_eq, 3)."""
    for k in range(6):
        if torque_first and k >= 3:
            acc = 0.0
            for r in range(n_eq):
                acc += basis_t[r, k - 3] * lam[eq_start + r]
            out[k] = -acc
        else:
            acc = 0.0
            for j in range(x.shape[0]):
                acc += a[k, j] * x[j]
            out[k] = wq[k] - acc
    if not torque_first:
        for k in range(3):
            out[k] *= 1.0 / TORQUE_WEIGHT
    norm2 = 0.0
    for k in range(6):
        norm2 += out[k] * out[k]
    norm = math.sqrt(norm2)
    if not (norm > 0.0 and math.isfinite(norm)):
        return False
    for k in range(6):
        out[k] = out[k] / norm
    return True
