"""The lift floor: a saturated layer-2 answer keeps a least lift before the torque
(docs/allocation.md, "The lift floor: a failure-aware priority").

With ``lift_floor`` = L_f (N) and ``up`` (the world's up axis in the body frame, unit) a
saturated answer keeps at least

    L = min(up . u, L_f, h(up)),   h(up) = the largest lift the QPs' limits allow

(a support function over the rotors' QP-set vertices, `tiltquad.allocation.polytope`, less
1e-6 of the summed T_max) of lift g . f, g = A_u^T up, and the order is the exact lexicographic
one floor, torque, force:

1. a torque-first answer with g . f >= L stands (it is the optimum with the row as well);
2. else QP (b) with the row g . f >= L added;
3. if that is infeasible, or the torque was out of reach anyway, the torque level alone,
   min 1/2 ||A_tau f - tau||^2 + delta/2 ||f||^2 (delta = 1e-9) with the row, then QP (b)
   with the torque it reached (the least force error given it).

Same force objective and continuity term as QP (b). Not in layer 3.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .polytope import support_of_points
from .qp import INF, Answer, Qp

if TYPE_CHECKING:
    from .continuity import Continuity
    from .problem import Problem
    from .settings import Settings

EPS_TORQUE_LEVEL = 1e-9  # delta: regularisation of the torque level (a unique minimiser)


def lift_support(problem: Problem, up: np.ndarray) -> float:
    """The largest lift (N) the QPs' limits allow along the unit vector ``up`` (body
    frame), whatever the torque: sum over the healthy rotors of the max over the rotor's
    vertices of up . R_i v."""
    return support_of_points(problem.force_points, problem.wrench_shape, up)


def lift_workspaces(problem: Problem) -> tuple[Qp, Qp]:
    """The two lift-floor workspaces of ``problem``, built on first use, each with the row
    g . f >= L first among the inequality rows (its coefficients and lower bound are written
    every call; H is passed every call): QP (b) (torque first), and the torque level alone
    (H = ``problem.h_torque_level``)."""
    if problem.lift_qps is None:
        (h_b, e_b, h_c, g, g_upper, bound_lo, bound_hi, settings, bound_names,
         g_names) = problem.lift_setup
        row = problem.a_u_t @ np.array([0.0, 0.0, 1.0])  # a placeholder, rewritten per call
        rows = np.vstack([row, g])
        upper = np.concatenate([[INF], g_upper])
        names = [(problem.healthy[0], False, "lift_floor"), *g_names]
        problem.h_torque_level = (problem.a_tau_t @ problem.a_tau_t.T
                                  + EPS_TORQUE_LEVEL * np.eye(3 * problem.nh))
        problem.lift_qps = (
            Qp(h_b, e_b, rows, upper, bound_lo, bound_hi, settings, list(bound_names),
               list(names)),
            Qp(problem.h_torque_level, None, rows, upper, bound_lo, bound_hi, settings,
               list(bound_names), list(names)),
        )
    return problem.lift_qps


def lift_floor(
    s: Settings,
    answer: Answer,
    step: str,
    wq: np.ndarray,
    problem: Problem,
    up: np.ndarray,
    cont: Continuity | None,
) -> tuple[Answer, str]:
    """The lift floor on a saturated layer-2 answer (step ``torque_first`` or ``weighted``)
    for the demand ``wq`` (6,) and the unit up axis ``up`` (3,): steps 1-3 of the module
    docstring, with the continuity term ``cont`` if given. Returns the answer and its step
    (``torque_first``: torque met; ``weighted``: the least torque error above the floor)."""
    g = problem.a_u_t @ up
    top = lift_support(problem, up) - 1e-6 * s.tmax_sum
    target = min(float(wq[:3] @ up), s.lift_floor, top)
    if step == "torque_first" and (
            float(g @ answer[0]) >= target - 1e-9 * (1.0 + abs(target))):
        return answer, step
    qp_b, qp_t = lift_workspaces(problem)
    for qp in (qp_b, qp_t):
        qp.rows[qp.n_eq] = g
        qp.lower[qp.g_start] = target
    nx = 3 * problem.nh
    qb = problem.torque_map @ wq
    q_b = qb[:nx] if cont is None else qb[:nx] - cont.lin
    h_b = problem.h_b if cont is None else cont.h_b
    if step == "torque_first":
        floored = qp_b.solve_all(q_b, qb[nx:], h_b)
        if floored is not None:
            return floored, "torque_first"
    # The torque is out of reach above the floor: its least error there first (the torque
    # level alone), then QP (b) with that torque, i.e. the least force error given it.
    least = qp_t.solve_all(-(problem.a_tau_t @ wq[3:]), None, problem.h_torque_level)
    if least is None:
        return answer, step  # not expected: the answer without the floor
    tau = problem.a[3:] @ least[0]
    floored = qp_b.solve_all(q_b, problem.torque_basis_t @ tau, h_b)
    return (floored if floored is not None else least), "weighted"
