"""The continuity term of the QPs, used when the previous answer is given, as in flight
(docs/allocation.md, "Continuity: the saturated paper flight").

Each QP also minimises 1/2 (f - f_prev)^T M (f - f_prev), per healthy rotor

    M_i = mu (d d^T + (T_s / T~)^2 (e_a e_a^T / cos^2 b + e_b e_b^T))
        ~ mu (dT^2 + T_s^2 (da^2 + db^2))   (linearised about the previous commands),

(d, e_a, e_b) the thrust axis and the unit servo and push tangents at the previous angles
(a, b), T_s = T_max, T~ = max(T_prev, 0.05 T_max): an angle step costs the same at any thrust,
servo motion near the gimbal singularity (|b| -> 85 deg) is expensive, and a nearly idle rotor
keeps its direction. M is rebuilt (and the QPs refactorised) only when a previous angle moved
0.1 rad, or a floored thrust 50 %, since it was built; the linear term M f_prev is always the
current one.

Also the other continuity constants: the fast path's answer is taken only if no hinge moves
more than 0.05 rad from the previous answer (`ACCEPT_ANGLE`), and a saturated answer's rotor
below 1e-3 T_max keeps the previous angles (`SOFT_HOLD`, in `tiltquad.allocation.answer`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from .qp import TORQUE_WEIGHT

if TYPE_CHECKING:
    from .answer import Allocation
    from .problem import Problem
    from .settings import Settings

# The fast path's answer is taken only if no hinge angle moves more than this (rad) from the
# previous answer's.
ACCEPT_ANGLE = 0.05
# The metric is rebuilt when a previous angle moved more than this (rad) since it was, or a
# thrust (floored) by more than this fraction.
METRIC_ANGLE = 0.1
METRIC_THRUST = 0.5
THRUST_FLOOR = 0.05  # T~ >= this times T_max
SOFT_HOLD = 1e-3  # of T_max: a saturated answer's rotor below it keeps the previous angles


class Continuity:
    """The continuity term of one set of healthy rotors (n_h of them, 3 n_h variables): its
    state in one buffer rewritten in place by `continuity_kernel`, [``at`` (n_h x 3: the
    angles and floored thrusts M was built at); ``lin`` (M f_prev); M (3 n_h x 3 n_h); ``h``
    (6 x 3 n_h x 3 n_h: H_a, H_b, H_c, H_a + M, H_b + M, H_c + M / W)], and views of
    its parts (``h_a``, ``h_b``, ``h_c``: the QP matrices with M); the metric's ``version``
    (new with each M); its constants [T~ floor (n); T_s (n); mu] and the healthy rotors'
    columns of A."""

    __slots__ = ("state", "at", "m", "h", "h_a", "h_b", "h_c", "version", "lin", "built",
                 "consts", "cols")

    def __init__(self, s: Settings, problem: Problem) -> None:
        nh, nx = problem.nh, 3 * problem.nh
        self.state = np.zeros(3 * nh + nx + 7 * nx * nx)
        o = 3 * nh
        self.at = self.state[:o].reshape(nh, 3)
        self.lin = self.state[o:o + nx]
        self.m = self.state[o + nx:o + nx + nx * nx].reshape(nx, nx)
        self.h = self.state[o + nx + nx * nx:].reshape(6, nx, nx)
        self.h[0], self.h[1], self.h[2] = problem.h_a, problem.h_b, problem.h_c
        self.h_a, self.h_b, self.h_c = self.h[3], self.h[4], self.h[5]
        self.version = 0
        self.built = False  # M is built (and the QP matrices with it)
        self.consts = np.concatenate([s.continuity_floor, s.continuity_scale, [problem.mu]])
        self.consts.setflags(write=False)
        self.cols = problem.cols


def continuity_term(s: Settings, previous: Allocation, problem: Problem) -> Continuity:
    """The continuity term 1/2 (f - f_prev)^T M (f - f_prev) about the previous commands
    (module docstring), from the metric cached on ``problem`` when no rotor's previous angles
    moved more than `METRIC_ANGLE` from those it was built at, nor its floored thrust by more
    than `METRIC_THRUST` relative; else a new metric."""
    cont = problem.continuity
    if cont is None:
        cont = problem.continuity = Continuity(s, problem)
    if continuity_kernel(previous.servo, previous.push, previous.thrust, previous.f,
                         cont.consts, cont.cols, cont.state, cont.built):
        cont.built = True
        problem.metric_version += 1
        cont.version = problem.metric_version
    return cont


@njit(cache=True)
def continuity_kernel(servo, push, thrust, f_prev, consts, cols, state, built):
    """`continuity_term`'s arithmetic: the metric M (and ``at``, and h[3:] from h[:3]) rebuilt
    in place unless ``built`` and no rotor moved past the thresholds since, then
    lin = M f_prev.

    Args:
        servo, push, thrust: the previous commands, (n,), rad and N; f_prev: its thrust
            vectors, (n, 3), N; consts, cols, state: `Continuity`'s.

    Returns:
        True if M was rebuilt.
    """
    n = servo.shape[0]
    nx = cols.shape[0]
    nh = nx // 3
    floor, scale, mu = consts[:n], consts[n:2 * n], consts[2 * n]
    o = 3 * nh
    at = state[:o].reshape(nh, 3)
    lin = state[o:o + nx]
    m = state[o + nx:o + nx + nx * nx].reshape(nx, nx)
    h = state[o + nx + nx * nx:].reshape(6, nx, nx)
    stale = not built
    if not stale:
        for k in range(nh):
            i = cols[3 * k] // 3
            t = thrust[i] if thrust[i] > floor[i] else floor[i]
            t0 = at[k, 2]
            if (abs(servo[i] - at[k, 0]) > METRIC_ANGLE or abs(push[i] - at[k, 1]) > METRIC_ANGLE
                    or abs(t - t0) > METRIC_THRUST * t0):
                stale = True
                break
    if stale:
        for r in range(nx):
            for c in range(nx):
                m[r, c] = 0.0
        for k in range(nh):
            i = cols[3 * k] // 3
            a, b = servo[i], push[i]
            t = thrust[i] if thrust[i] > floor[i] else floor[i]
            at[k, 0], at[k, 1], at[k, 2] = a, b, t
            sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
            d0, d1, d2 = sb, -sa * cb, ca * cb  # thrust axis
            e1, e2 = -ca, -sa  # servo tangent (0, e1, e2)
            g0, g1, g2 = cb, sa * sb, -ca * sb  # push tangent
            wb = (scale[i] / t) ** 2
            wa = wb / (cb * cb)
            m00 = mu * (d0 * d0 + wb * g0 * g0)
            m01 = mu * (d0 * d1 + wb * g0 * g1)
            m02 = mu * (d0 * d2 + wb * g0 * g2)
            m11 = mu * (d1 * d1 + wa * e1 * e1 + wb * g1 * g1)
            m12 = mu * (d1 * d2 + wa * e1 * e2 + wb * g1 * g2)
            m22 = mu * (d2 * d2 + wa * e2 * e2 + wb * g2 * g2)
            o = 3 * k
            m[o, o], m[o, o + 1], m[o, o + 2] = m00, m01, m02
            m[o + 1, o], m[o + 1, o + 1], m[o + 1, o + 2] = m01, m11, m12
            m[o + 2, o], m[o + 2, o + 1], m[o + 2, o + 2] = m02, m12, m22
        for r in range(nx):
            for c in range(nx):
                h[3, r, c] = h[0, r, c] + m[r, c]
                h[4, r, c] = h[1, r, c] + m[r, c]
                h[5, r, c] = h[2, r, c] + m[r, c] / TORQUE_WEIGHT
    for r in range(nx):  # M is block diagonal: row r meets its rotor's block only
        k = r // 3
        i, o = cols[3 * k] // 3, 3 * k
        lin[r] = m[r, o] * f_prev[i, 0] + m[r, o + 1] * f_prev[i, 1] + m[r, o + 2] * f_prev[i, 2]
    return stale
