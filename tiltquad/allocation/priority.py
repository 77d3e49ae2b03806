"""The failure priorities: with failed rotors, a demand out of reach is allocated over the
healthy rotors in the order lift floor -> roll/pitch torque -> force -> yaw torque
(docs/allocation.md, "Failed rotors: the priorities").

With a rotor out, the torque the rotor gave about its weak axis is left to the rotors'
reaction torques, and the yaw reaction of the two rotors beside it (which spin the same way)
must be cancelled by tilting them: the yaw torque competes with the lateral force for the
same tilt. The torque-first order of the intact vehicle (`tiltquad.allocation.qp`) keeps the
yaw and gives up the position; these priorities give the yaw up first. QPs over the healthy
rotors' thrust vectors x (3 n_h; the rotors' QP sets of `tiltquad.allocation.qp`), with the
row g . x >= L of the lift floor when the allocator has one and the up axis is given
(`tiltquad.allocation.lift`: L = min(up . u, L_f, the largest lift along up less 1e-6 of the
summed T_max)):

    b'. roll/pitch first:  min 1/2 ||A_u x - u||^2 + Y/2 (a_z x - tau_z)^2 + eps/2 ||x||^2
                           s.t. A_xy x = tau_xy
    c'. weighted:          min 1/2 ||A_xy x - tau_xy||^2
                               + 1/(2 W) (||A_u x - u||^2 + Y (a_z x - tau_z)^2 + eps ||x||^2)

(A_xy, a_z the roll/pitch and yaw rows of the torque map, A_u the force rows; eps = 1e-6 as
in QP (b); the equality in an orthonormal basis of A_xy's range). The answer is (b')'s if the
roll/pitch torque is attainable above the floor, else (c')'s: the floor is a constraint, the
roll/pitch torque is met exactly when it can be, else its error is the least possible to
within the weighting (W = 1e6 (N / N m)^2: measured within 4e-3 N m of the least on random
saturated demands with rotors out). Force and yaw are traded by Y = 10 (N / N m)^2 (1 N m
of yaw error costs as much as 3.2 N of force error), so that the yaw is given up for a force it
buys and not for any small gain: a lexicographic force level gave up 3 N m of yaw (35 rad/s^2
on this vehicle) for 0.7 N. With the continuity term (`tiltquad.allocation.continuity`) each
adds 1/2 (x - x_prev)^T M (x - x_prev), with weight 1 in (b') and 1/W in (c'). The answer
says which part it could not meet (`Allocation.unmet`): ``lift`` (the floor is above the
largest lift), ``roll_pitch``, ``force`` or ``yaw``.

The trade (QP (d'), tried first; (b') / (c') only if DAQP fails on it): meeting the
roll/pitch torque exactly costs the position force when the torque is only attainable by
tilting the rotors (a failed rotor's weak axis: its torque is left to the reaction torques),
and a flight that keeps trading the force away loses its position (docs/reliability.md, "What
loses the flights"). So a saturated demand is allocated with a finite trade:

    d'. trade:             min 1/2 ||A_xy x - tau_xy||^2
                               + 1/(2 W_t) (||A_u x - u_c||^2 + Y (a_z x - tau_z)^2
                                            + eps ||x||^2)

with W_t = min(TRADE_WEIGHT / cos^4(gamma), ROLL_PITCH_WEIGHT), gamma the body's tilt from the
world's up axis (cos gamma = the up axis' body z; level: 1 N m of roll/pitch error costs as
much as 10 N of force), so the roll/pitch torque regains its strict priority as the vehicle
tilts toward the Euler singularity and a tumble, and u_c the force demand clipped to the
healthy rotors' summed largest thrust (a wound-up position demand, hundreds of newtons, would
otherwise outweigh any torque error). Without an up axis gamma = 0. The continuity term
weighs 1/W as in (c'). TRADE_WEIGHT >= ROLL_PITCH_WEIGHT: no trade (the strict priorities).

(Strictly lexicographic levels, each an equality or a thin band at the value the level above
reached, were tried: that value lies on the boundary of the attainable set, where DAQP called
the next level infeasible in up to half of the saturated demands although the level above's
own answer satisfies it to 4e-15.)

A demand that is attainable gets QP (a)'s answer (exact, least norm, with the continuity term),
as without the priorities; layer 1 (the pseudo-inverse) is unchanged. Not with rate limits
(layer 3 keeps its own order).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .answer import finish
from .lift import lift_support
from .problem import range_basis
from .qp import EPS_REG, INF, Answer, Qp, active_rows

if TYPE_CHECKING:
    from .answer import Allocation
    from .continuity import Continuity
    from .problem import Problem
    from .settings import Settings

#: The parts of a demand in priority order, as `Allocation.unmet` names them ("" when all
#: are met).
LEVELS = ("lift", "roll_pitch", "force", "yaw")
YAW_WEIGHT = 10.0  # Y: the yaw error's weight next to the force error's, (N / N m)^2

#: The continuity term's weight in QP (c'), next to the roll/pitch torque error's.
CONT_WEIGHT_C = 1e-6
#: W: the roll/pitch torque error's weight over the rest, (N / N m)^2.
ROLL_PITCH_WEIGHT = 1e6
#: W_t at level flight in the trade QP (d'), (N / N m)^2: 1 N m of roll/pitch torque error
#: costs as much as 10 N of force error (a third of the weight of the vehicle); chosen on the
#: fault table (docs/reliability.md: 30 and 300 lost more flights).
TRADE_WEIGHT = 100.0
#: The power of cos(tilt) W_t is divided by (docs/reliability.md: 2 and 8 measured too).
TRADE_TILT_POWER = 4


class PriorityQps:
    """The two priority QPs of one set of healthy rotors (module docstring), built on first
    use and kept on the `Problem`; the lift row is first among their inequality rows (its
    coefficients and bound are written per call)."""

    __slots__ = ("first", "weighted", "h_first", "h_weighted", "q_first", "q_weighted",
                 "e_first", "trade", "h_rp", "h_rest", "q_rp", "q_rest")

    def __init__(self, problem: Problem) -> None:
        (_, _, _, g, g_upper, bound_lo, bound_hi, settings, bound_names,
         g_names) = problem.lift_setup
        a = problem.a
        a_u, a_xy, a_z = a[:3], a[3:5], a[5]
        eye = np.eye(3 * problem.nh)
        rest = a_u.T @ a_u + YAW_WEIGHT * np.outer(a_z, a_z) + EPS_REG * eye
        self.h_first = rest
        self.h_weighted = a_xy.T @ a_xy + rest / ROLL_PITCH_WEIGHT
        basis = np.ascontiguousarray(range_basis(a_xy).T)
        pick = np.eye(6)
        # Demand -> q (and e): the force and yaw part -(A_u^T u + Y a_z tau_z), the
        # roll/pitch part -A_xy^T tau_xy.
        rest_q = -(a_u.T @ pick[:3] + YAW_WEIGHT * np.outer(a_z, pick[5]))
        self.q_first = rest_q
        self.q_weighted = -(a_xy.T @ pick[3:5]) + rest_q / ROLL_PITCH_WEIGHT
        self.e_first = basis @ pick[3:5]
        lift = problem.a_u_t @ np.array([0.0, 0.0, 1.0])  # a placeholder, rewritten per call
        rows = np.vstack([lift, g])
        upper = np.concatenate([[INF], g_upper])
        names = [(problem.healthy[0], False, "lift_floor"), *g_names]
        self.first = Qp(self.h_first, basis @ a_xy, rows, upper, bound_lo, bound_hi,
                        settings, list(bound_names), list(names))
        self.weighted = Qp(self.h_weighted, None, rows, upper, bound_lo, bound_hi, settings,
                           list(bound_names), list(names))
        # QP (d'): H = h_rp + h_rest / W_t, q = q_rp @ w + (q_rest @ w_c) / W_t per call.
        self.h_rp, self.h_rest = a_xy.T @ a_xy, rest
        self.q_rp, self.q_rest = -(a_xy.T @ pick[3:5]), rest_q
        self.trade = Qp(self.h_weighted, None, rows.copy(), upper.copy(), bound_lo, bound_hi,
                        settings, list(bound_names), list(names))


def workspaces(problem: Problem) -> PriorityQps:
    """The priority QPs of ``problem`` (built on first use, kept on it)."""
    qps = getattr(problem, "priority_qps", None)
    if qps is None:
        qps = problem.priority_qps = PriorityQps(problem)
    return qps


def trade_weight(up: np.ndarray | None) -> float:
    """W_t of QP (d') (module docstring), (N / N m)^2, at the unit up axis ``up`` (body frame;
    None: level)."""
    if up is None:
        return TRADE_WEIGHT
    c = max(float(up[2]), 0.0)
    if c ** TRADE_TILT_POWER * ROLL_PITCH_WEIGHT <= TRADE_WEIGHT:
        return ROLL_PITCH_WEIGHT
    return min(TRADE_WEIGHT / c ** TRADE_TILT_POWER, ROLL_PITCH_WEIGHT)


def clipped_force(wq: np.ndarray, cap: float) -> np.ndarray:
    """``wq`` (6,) with its force part scaled to a norm of at most ``cap`` (N)."""
    norm = float(np.sqrt(wq[:3] @ wq[:3]))
    if norm <= cap:
        return wq
    out = wq.copy()
    out[:3] *= cap / norm
    return out


def prioritised(
    s: Settings, wq: np.ndarray, problem: Problem, up: np.ndarray | None,
    cont: Continuity | None,
) -> tuple[Answer | None, float]:
    """The priority answer (module docstring) for the demand ``wq`` (6,) (within the demand
    cap), the unit up axis ``up`` (body frame; None: no lift row) and the continuity term
    ``cont`` (or None): QP (d'); if DAQP fails on it, QP (b') if the roll/pitch torque is
    attainable above the floor, else QP (c'). Returns the answer (None if DAQP failed: not
    expected) and the lift target L (-inf without a floor)."""
    qps = workspaces(problem)
    target = -INF
    row = None
    if up is not None and s.lift_floor is not None:
        row = problem.a_u_t @ up
        top = lift_support(problem, up) - 1e-6 * s.tmax_sum
        target = min(float(wq[:3] @ up), s.lift_floor, top)
    for qp in (qps.trade, qps.first, qps.weighted):
        if row is not None:
            qp.rows[qp.n_eq] = row
        qp.lower[qp.g_start] = target
    if TRADE_WEIGHT < ROLL_PITCH_WEIGHT:
        w_t = trade_weight(up)
        h_d = qps.h_rp + qps.h_rest / w_t
        q_d = qps.q_rp @ wq + (qps.q_rest @ clipped_force(wq, s.tmax_sum)) / w_t
        if cont is not None:
            h_d, q_d = h_d + CONT_WEIGHT_C * cont.m, q_d - CONT_WEIGHT_C * cont.lin
        answer = qps.trade.solve_all(q_d, None, h_d)
        if answer is not None:
            return answer, target
    h_b, h_c = qps.h_first, qps.h_weighted
    q_b, q_c = qps.q_first @ wq, qps.q_weighted @ wq
    if cont is not None:
        k = CONT_WEIGHT_C
        h_b, h_c = h_b + cont.m, h_c + k * cont.m
        q_b, q_c = q_b - cont.lin, q_c - k * cont.lin
    answer = qps.first.solve_all(q_b, qps.e_first @ wq, h_b)
    if answer is None:
        answer = qps.weighted.solve_all(q_c, None, h_c)
    return answer, target


def _lift_unmet(s: Settings, problem: Problem, x: np.ndarray, wq: np.ndarray,
                up: np.ndarray | None, target: float) -> bool:
    """Whether the answer x gives less lift along ``up`` than the floor asks for,
    min(up . u, L_f), because the floor is above the largest lift (``target`` below it)."""
    if up is None or s.lift_floor is None:
        return False
    wanted = min(float(wq[:3] @ up), s.lift_floor)
    lift = float((problem.a[:3] @ x) @ up)
    slack = s.tolerance * (1.0 + abs(wanted))
    return target < wanted - slack and lift < wanted - slack


def exact(s: Settings, wq: np.ndarray, problem: Problem, cont: Continuity | None
          ) -> Answer | None:
    """QP (a) (with the continuity term when given): the exact answer, or None if the demand
    is out of reach."""
    e = wq if problem.fast else problem.range_basis_t @ wq
    if cont is None:
        answer = problem.qp_exact.solve(None, e)
    else:
        qp = problem.qp_exact_prox
        if qp.h_version == cont.version:
            answer = qp.solve(-cont.lin, e, None)
        else:
            qp.h_version = cont.version
            answer = qp.solve(-cont.lin, e, cont.h_a)
    if answer is None:
        return None
    if not problem.fast and np.abs(problem.a @ np.array(answer[0]) - wq).max() > s.tolerance:
        return None
    return answer


def allocate_failed(
    s: Settings,
    w: np.ndarray,
    wq: np.ndarray,
    problem: Problem,
    hold_servo: np.ndarray,
    hold_push: np.ndarray,
    previous: Allocation | None,
    up: np.ndarray | None,
) -> Allocation | None:
    """Layer 2 with failed rotors: QP (a) if the demand ``w`` (6,; ``wq`` within the cap) is
    attainable, else the priority QP (module docstring), each with the continuity term when
    ``previous`` is given; then the commands (`tiltquad.allocation.answer.finish`, with the
    soft hold of nearly idle rotors in a saturated answer). ``up``: the unit up axis (None
    without a lift floor). None if the priority QP failed (not expected): the caller then
    answers as without the priorities."""
    from .continuity import continuity_term

    cont = continuity_term(s, previous, problem) if previous is not None and problem.mu > 0 \
        else None
    answer = exact(s, wq, problem, cont)
    if answer is not None:
        return finish(s, w, problem.full_f(answer[0]), problem, hold_servo, hold_push, "qp",
                      "exact", active_rows(answer))
    answer, target = prioritised(s, wq, problem, up, cont)
    if answer is None:
        return None
    out = finish(s, w, problem.full_f(answer[0]), problem, hold_servo, hold_push, "qp",
                 "priority", active_rows(answer), cont is not None)
    if not out.feasible and _lift_unmet(s, problem, np.array(answer[0]), wq, up, target):
        out.__dict__["unmet"] = "lift"  # a frozen answer's field, set before it is shared
    return out
