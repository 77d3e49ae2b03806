"""Layer 3 of the allocator: the rate-aware step (docs/allocation.md, "Layers", 3).

With ``servo_rate`` (rad/s, both hinges), ``thrust_rate`` (N/s) and the call period ``dt`` (s),
if layer 2's commands move some healthy rotor further than da = servo_rate dt or
dT = thrust_rate dt from the previous answer's, QPs (a), (b), (c) (same objectives, from the
step layer 2 ended at, `tiltquad.allocation.qp.layer2`) are solved again over the set each
rotor can reach in one period, a convex polyhedral inner approximation about the previous
angles (a0, b0) and thrust T0, intersected with the joint limits:

* servo within [a0 - da, a0 + da]: two half-spaces through the origin in (y, z), exact;
* push within [b0 - da, b0 + da]: half-spaces in (x, s), s = (y, z) . (-sin a0, cos a0),
  exact at the servo angle a0 (the joint limits' push faces use z, the same at a0 = 0);
* thrust below min(T_max, T0 + dT) (the polytope scaled), and d_t . f >= T0 - dT along the
  direction d_t nearest layer 2's inside the angle box (an inner bound of ||f|| >= T0 - dT).

da and dT are less 1e-9 relative (`RATE_SHRINK`), and the commands are then clipped to these
boxes: every hinge moves at most da and every thrust at most dT per call, exactly. Rate limits
at their bound are labelled ``servo_rate[i]``, ``push_rate[i]``, ``thrust_rate[i]``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .answer import finish
from .qp import INF, Label, Qp, active_rows, layer2

if TYPE_CHECKING:
    from .answer import Allocation
    from .continuity import Continuity
    from .problem import Problem
    from .settings import Settings

RATE_SHRINK = 1e-9  # the per-period steps, less this relative: round-off never passes them
#: Per rotor the rate rows of one call (servo hi / lo, push hi / lo, thrust lower bound).
RATE_ROWS = 5
_LABELS = ("servo_rate", "servo_hi", "servo_lo", "push_rate", "push_hi", "push_lo",
           "thrust_rate", "thrust_max")


def rate_labels(n: int) -> list[tuple[tuple[int, bool, str], ...]]:
    """Layer 3's constraint labels per rotor (of n): (rotor, is a tilt face, label) for the
    rate limits and the joint and thrust limits they may coincide with."""
    return [tuple((i, name[0] in "sp", f"{name}[{i}]") for name in _LABELS) for i in range(n)]


def rate_workspaces(problem: Problem) -> tuple[Qp, Qp, Qp]:
    """The three layer-3 workspaces of ``problem`` (exact, torque first, weighted), built on
    first use: per healthy rotor `RATE_ROWS` rows rewritten every call before its polytope
    rows, whose bounds are rewritten too (``Qp.rate_index``: where)."""
    if problem.rate_qps is None:
        (eye, e_a, e_b, h_b, h_c, bound_lo, bound_hi, settings, bound_names, k,
         normals) = problem.rate_setup
        nh = problem.nh
        rows, upper, names = [], [], []
        # Placeholder rate rows (the untilted cone, no lower thrust bound): overwritten.
        placeholder = ([0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0],
                       [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0])
        for slot, i in enumerate(problem.healthy):
            for r, normal in enumerate(list(placeholder) + list(normals)):
                row = np.zeros(3 * nh)
                row[3 * slot : 3 * slot + 3] = normal
                rows.append(row)
                upper.append(0.0 if r < 4 else INF if r == 4 else 1.0)
                names.append((i, r < 4, ""))
        g, g_upper = np.array(rows), np.array(upper)
        problem.rate_qps = tuple(
            Qp(h, e, g, g_upper, bound_lo, bound_hi, settings, list(bound_names), list(names))
            for h, e in ((eye, e_a), (h_b, e_b), (h_c, None))
        )
        stride = RATE_ROWS + k
        for qp in problem.rate_qps:
            qp.label_cache = None  # labels rewritten per call (`write_rate_rows`)
            ncol = 3 * nh
            rows_index, upper_index, ball_index = [], [], []
            for slot in range(nh):
                r0 = qp.n_eq + slot * stride  # the rotor's first row in qp.rows
                for r in range(RATE_ROWS):
                    rows_index += [(r0 + r) * ncol + 3 * slot + c for c in range(3)]
                    upper_index.append(qp.g_start + slot * stride + r)
                ball_index += [qp.g_start + slot * stride + RATE_ROWS + r for r in range(k)]
            qp.rate_index = (np.array(rows_index), np.array(upper_index),
                             np.array(ball_index), qp.names[: qp.g_start])
    return problem.rate_qps


def write_rate_rows(
    qp: Qp, data: tuple[np.ndarray, np.ndarray, np.ndarray, list[Label]]
) -> None:
    """Write one call's rate rows (`rate_step`: coefficients, upper bounds, the polytope's
    bounds, labels) into a layer-3 workspace."""
    values, uppers, ball_uppers, labels = data
    rows_index, upper_index, ball_index, prefix = qp.rate_index
    qp.rows.flat[rows_index] = values
    qp.upper[upper_index] = uppers
    qp.upper[ball_index] = ball_uppers
    qp.names = prefix + labels


def rate_step(
    s: Settings,
    w: np.ndarray,
    wq: np.ndarray,
    wl: list[float],
    peak: float,
    problem: Problem,
    previous: Allocation,
    fl: np.ndarray | list[float],
    step: str,
    cont: Continuity | None,
    soft: bool,
) -> Allocation | None:
    """Layer 3 (module docstring) after layer 2's thrust vectors ``fl`` (3n) and ``step``.

    Args:
        s: the allocator's settings; w, wq, wl, peak: the demand, as the QPs see it, as a
            list, max |w_k|; problem: the healthy rotors' precomputation; previous: the
            previous answer; cont: the continuity term or None; soft: layer 2's answer
            has the soft hold.

    Returns:
        None if ``fl`` is within the rate limits of ``previous`` for every healthy rotor; else
        the answer over the reachable set, its commands clipped to the rate boxes.
    """
    if type(fl) is np.ndarray:
        fl = fl.tolist()
    d_angle, d_thrust = s.servo_step, s.thrust_step
    rate_servo = d_angle < math.inf
    rho = s.ball_ratio
    tmin, hold, soft_hold = s.thrust_min, s.hold_thrust, s.soft_hold
    prev_a, prev_b = previous.servo.tolist(), previous.push.tolist()
    prev_t = previous.thrust.tolist()
    sin, cos, atan2, hypot = math.sin, math.cos, math.atan2, math.hypot
    edge = math.pi / 2 - 1e-12
    boxes, inside = [], True
    values, uppers, ball_uppers, labels = [], [], [], []
    k = len(s.ball_normals)
    for j, tmax, slo, shi, plo, phi in problem.fast_rotors:
        i = j // 3
        a0 = min(max(prev_a[i], slo), shi)
        b0 = min(max(prev_b[i], plo), phi)
        t0 = prev_t[i]
        alo, ahi = max(slo, a0 - d_angle), min(shi, a0 + d_angle)
        blo, bhi = max(plo, b0 - d_angle), min(phi, b0 + d_angle)
        tlo, thi = max(tmin, t0 - d_thrust), min(tmax, t0 + d_thrust)
        if thi < tlo:
            thi = tlo
        boxes.append((alo, ahi, blo, bhi, tlo, thi))
        # Layer 2's commands for this rotor (as `finish` makes them, before clipping).
        x, y, z = fl[j], fl[j + 1], fl[j + 2]
        yz = hypot(y, z)
        t = hypot(x, yz)
        if soft and t < soft_hold[i]:
            a, b = prev_a[i], prev_b[i]
        else:
            a = atan2(-y, z) if yz > hold else prev_a[i]
            b = atan2(x, yz) if t > hold else prev_b[i]
        if inside and not (alo <= a <= ahi and blo <= b <= bhi and tlo <= t <= thi):
            inside = False
        # Servo faces exact; push faces about the servo angle the rotor keeps (exact at
        # it; the joint limits' own faces use 0 when the servo may go anywhere).
        ac = a0 if rate_servo else 0.0
        sc, cc = sin(ac), cos(ac)
        sh, sl, ph, pl = sin(ahi), sin(alo), sin(bhi), sin(blo)
        ch, cl, qh, ql = cos(ahi), cos(alo), cos(bhi), cos(blo)
        # Lower thrust bound (spin-down): d . f >= T_lo along the direction nearest to
        # layer 2's inside the angle box (a convex inner bound of ||f|| >= T_lo).
        at = alo if a < alo else ahi if a > ahi else a
        bt = blo if b < blo else bhi if b > bhi else b
        cbt = cos(bt)
        values += (0.0, -ch, -sh, 0.0, cl, sl, qh, ph * sc, -ph * cc, -ql, -pl * sc, pl * cc,
                   -sin(bt), sin(at) * cbt, -cos(at) * cbt)
        uppers += (0.0 if ahi < edge else INF, 0.0 if alo > -edge else INF,
                   0.0 if bhi < edge else INF, 0.0 if blo > -edge else INF,
                   -min(t0 - d_thrust, 0.9 * rho * thi) if t0 > d_thrust else INF)
        ball_uppers.append(rho * thi)
        names = s.rate_labels[i]
        labels += (names[0] if a0 + d_angle < shi else names[1],
                   names[0] if a0 - d_angle > slo else names[2],
                   names[3] if b0 + d_angle < phi else names[4],
                   names[3] if b0 - d_angle > plo else names[5],
                   names[6])
        labels += [names[6] if t0 + d_thrust < tmax else names[7]] * k
    if inside:
        return None
    data = (np.array(values), np.array(uppers), np.repeat(ball_uppers, k), labels)

    def prepare(qp: Qp) -> None:
        write_rate_rows(qp, data)

    qps = rate_workspaces(problem)
    answer, rstep = layer2(s, wq, wl, w, peak, problem, 0.0, cont, qps,
                           step if step != "fallback" else "exact", prepare=prepare)
    hold_servo, hold_push = previous.servo, previous.push
    if answer is None:  # not expected: layer 2's answer clipped to the rate boxes
        return finish(s, w, fl, problem, hold_servo, hold_push, "rate", "fallback", None, soft,
                      boxes)
    return finish(s, w, problem.full_f(answer[0]), problem, hold_servo, hold_push, "rate",
                  rstep, active_rows(answer), soft, boxes)
