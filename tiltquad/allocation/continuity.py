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
    """The continuity term of one call: M (the metric, built at angles and thrusts ``at``),
    the QP matrices with it, and the linear term M f_prev."""

    __slots__ = ("at", "m", "h_a", "h_b", "h_c", "version", "lin")

    def __init__(self, at: list[tuple[float, float, float]], m: np.ndarray, h_a: np.ndarray,
                 h_b: np.ndarray, h_c: np.ndarray, version: int) -> None:
        self.at, self.m, self.h_a, self.h_b, self.h_c = at, m, h_a, h_b, h_c
        self.version = version
        self.lin = np.zeros(0)


def continuity_term(s: Settings, previous: Allocation, problem: Problem) -> Continuity:
    """The continuity term 1/2 (f - f_prev)^T M (f - f_prev) about the previous commands
    (module docstring), from the metric cached on ``problem`` when no rotor's previous angles
    moved more than `METRIC_ANGLE` from those it was built at, nor its floored thrust by more
    than `METRIC_THRUST` relative; else a new metric."""
    servo, push, thrust = (previous.servo.tolist(), previous.push.tolist(),
                           previous.thrust.tolist())
    floor = s.continuity_floor
    healthy = problem.healthy
    cache = problem.continuity
    if cache is not None:
        for (a0, b0, t0), i in zip(cache.at, healthy, strict=True):
            t = thrust[i] if thrust[i] > floor[i] else floor[i]
            if (abs(servo[i] - a0) > METRIC_ANGLE or abs(push[i] - b0) > METRIC_ANGLE
                    or abs(t - t0) > METRIC_THRUST * t0):
                cache = None
                break
    if cache is None:
        mu = problem.mu
        scale = s.continuity_scale
        sin, cos = math.sin, math.cos
        blocks: list[float] = []
        at = []
        for i in healthy:
            a, b = servo[i], push[i]
            t = thrust[i] if thrust[i] > floor[i] else floor[i]
            at.append((a, b, t))
            sa, ca, sb, cb = sin(a), cos(a), sin(b), cos(b)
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
            blocks += (m00, m01, m02, m01, m11, m12, m02, m12, m22)
        m = np.zeros((3 * problem.nh, 3 * problem.nh))
        m.flat[problem.block_index] = blocks
        problem.metric_version += 1
        cache = problem.continuity = Continuity(
            at, m, problem.h_a + m, problem.h_b + m, problem.h_c + m / TORQUE_WEIGHT,
            problem.metric_version)
    f_prev = previous.f.reshape(-1)
    cache.lin = cache.m @ (f_prev[problem.cols] if problem.failed else f_prev)
    return cache
