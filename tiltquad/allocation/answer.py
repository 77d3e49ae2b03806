"""The allocator's answer (`Allocation`, `to_json`) and how every layer's thrust vectors become
commands, a verdict and a margin (docs/allocation.md, "Layers" and "Verdict and margin").

Rotor i's commands follow from its arm-frame thrust vector f_i = (x, y, z) by

    T_i = ||f_i||  (N),   omega_i = sqrt(T_i / k_f)  (rad/s),
    alpha_i = atan2(-y, z)  (servo, rad),   beta_i = atan2(x, sqrt(y^2 + z^2))  (push, rad),

then the angles are clipped to the margin-reduced joint ranges (in layer 3 the rate boxes),
the thrust to [T_min, T_max] (0 on failed rotors), and where an angle is undefined the previous
one is held: both angles when T_i is below ``hold_thrust``, the servo angle alone when
sqrt(y^2 + z^2) is (`finish`). The achieved wrench A f is recomputed from the commands' own
thrust vectors, so ``residual = achieved - demanded`` is what the vehicle would produce.

Verdict and margin (in units of each rotor's T_max):

* feasible <=> every |residual component| <= ``tolerance`` (N, N m);
* feasible: margin = min over healthy rotors i and their limits of (Euclidean distance from f_i
  to the limit) / T_max,i >= 0 (the exact ball, z >= T_min, the tilt half-spaces);
* infeasible: margin = -max_i ||(A^+ r)_i|| / T_max,i < 0, A^+ the pseudo-inverse of the
  intact vehicle, r the residual (`correction`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .problem import Problem
    from .settings import Settings

WRENCH_COMPONENTS: tuple[str, ...] = ("u_x", "u_y", "u_z", "tau_x", "tau_y", "tau_z")
"""Names of the wrench components [u; tau_b], used in error messages."""

_FLOAT_MAX = float(np.finfo(float).max)


@dataclass(frozen=True)
class Allocation:
    """The answer of :meth:`Allocator.allocate` for one demanded wrench (n rotors; n = 4).

    Arrays are read-only (``setflags(write=False)``). Rotor i is array index i (MuJoCo names
    ``thrust{i+1}``, ``servo{i+1}``, ``push{i+1}``).

    Attributes:
        feasible: the commands reproduce the demand: every |residual component| <= the
            allocator's ``tolerance`` (N, N m).
        margin: dimensionless (module docstring): >= 0 when feasible, the smallest distance of a
            rotor's thrust vector to its limits over T_max; < 0 when infeasible, minus the
            largest per-rotor least-norm correction of the residual over T_max.
        residual: achieved - demanded wrench (to round-off), shape (6,), [N; N m].
        achieved: the wrench the commands produce, A f, shape (6,), [N; N m].
        demanded: the demanded wrench, shape (6,), [N; N m].
        thrust: T_i, shape (n,), N, in [0, T_max].
        rotor_speed: omega_i = sqrt(T_i / k_f), shape (n,), rad/s, <= omega_max.
        servo: alpha_i, shape (n,), rad, within the joint range (less the tilt margin).
        push: beta_i, shape (n,), rad, within the joint range (less the tilt margin).
        f: arm-frame thrust vectors the commands produce, shape (n, 3), N.
        active: limits at their bound, e.g. ``"thrust_max[2]"`` (the thrust polytope or ball),
            ``"thrust_min[1]"`` (z at T_min: the hemisphere when T_min = 0), ``"servo_hi[0]"``,
            ``"servo_lo[0]"``, ``"push_hi[3]"``, ``"push_lo[3]"``; ``"failed[i]"`` for failed
            rotors; ``"lift_floor"`` (the lift floor binds); in layer 3 also
            ``"servo_rate[i]"``, ``"push_rate[i]"``, ``"thrust_rate[i]"`` (a rate limit at
            its bound). Tilt limits of an idle rotor (thrust ~ 0, where all meet) are not
            listed.
        stage: ``"pinv"`` (layer 1), ``"qp"`` (layer 2) or ``"rate"`` (layer 3: the rate
            limits changed the answer).
        qp_step: ``""`` for pinv; ``"exact"``, ``"torque_first"``, ``"weighted"`` for QPs (a),
            (b), (c) of `tiltquad.allocation.qp` (in layer 3: over the reachable set);
            ``"fallback"`` if every QP failed (the clipped pseudo-inverse answer, or in layer 3
            layer 2's answer clipped to the rate boxes; not expected in practice).
        failed: indices of the failed rotors (thrust 0, angles held), sorted.
        unmet: the first part of the demand in priority order the answer does not meet:
            ``""`` (feasible), ``"lift"`` (less lift along ``up`` than the lift floor asks:
            the floor is above the largest lift; failure priorities only), ``"roll_pitch"``
            (the body x, y torque), ``"force"``, ``"yaw"`` (the body z torque); from the
            residual, to the tolerance (`tiltquad.allocation.priority`).
    """

    feasible: bool
    margin: float
    residual: np.ndarray
    achieved: np.ndarray
    demanded: np.ndarray
    thrust: np.ndarray
    rotor_speed: np.ndarray
    servo: np.ndarray
    push: np.ndarray
    f: np.ndarray
    active: tuple[str, ...]
    stage: str
    qp_step: str
    failed: tuple[int, ...]
    unmet: str = ""

    @classmethod
    def _make(
        cls, feasible: bool, margin: float, residual: np.ndarray, achieved: np.ndarray,
        demanded: np.ndarray, thrust: np.ndarray, rotor_speed: np.ndarray, servo: np.ndarray,
        push: np.ndarray, f: np.ndarray, active: tuple[str, ...], stage: str, qp_step: str,
        failed: tuple[int, ...],
    ) -> Allocation:
        # The hot path's constructor: fills the instance dict directly, bypassing the frozen
        # dataclass __init__ (one object.__setattr__ per field: ~5 us on this CPython, 1 us here).
        obj = _new_object(cls)
        d = obj.__dict__
        d["feasible"] = feasible
        d["margin"] = margin
        d["residual"] = residual
        d["achieved"] = achieved
        d["demanded"] = demanded
        d["thrust"] = thrust
        d["rotor_speed"] = rotor_speed
        d["servo"] = servo
        d["push"] = push
        d["f"] = f
        d["active"] = active
        d["stage"] = stage
        d["qp_step"] = qp_step
        d["failed"] = failed
        return obj


_new_object = object.__new__
assert tuple(f.name for f in fields(Allocation)) == (
    "feasible", "margin", "residual", "achieved", "demanded", "thrust", "rotor_speed", "servo",
    "push", "f", "active", "stage", "qp_step", "failed", "unmet",
), "Allocation._make must fill every field but unmet (its default is the class attribute)"


def to_json(allocation: Allocation) -> dict[str, Any]:
    """The JSON form of ``tiltquad allocate --json``: plain floats and lists.

    Returns:
        ``{"feasible": bool, "margin": float, "residual": [6], "thrust": [n] (N),
        "rotor_speed": [n] (rad/s), "servo": [n] (rad, joints servo{i}), "push": [n]
        (rad, joints push{i})}``.
    """
    return {
        "feasible": bool(allocation.feasible),
        "margin": float(allocation.margin),
        "residual": allocation.residual.tolist(),
        "thrust": allocation.thrust.tolist(),
        "rotor_speed": allocation.rotor_speed.tolist(),
        "servo": allocation.servo.tolist(),
        "push": allocation.push.tolist(),
    }


def pinv_answer(problem: Problem, margin: float, w: np.ndarray, big: np.ndarray,
                cmd: np.ndarray) -> Allocation:
    """The feasible layer-1 answer from the fast-path kernel's outputs
    (`tiltquad.allocation.pinv.alloc_pinv`) for the demand ``w`` (6,): ``big`` (rows of the
    fast-path matrix: [f (3n); A f (6); A f - w (6); tilt slacks]) and ``cmd`` (4n: [thrust;
    speed; servo; push]). The held angles of failed rotors are clipped to their ranges (in
    ``cmd``); then ``w``, ``big`` and ``cmd`` are made read-only: the answer's arrays are
    views of them."""
    nf = problem.n_f
    n = nf // 3
    if problem.failed:
        servo, push = cmd[2 * n:3 * n].tolist(), cmd[3 * n:].tolist()
        clip_held(servo, push, problem)
        cmd[2 * n:3 * n], cmd[3 * n:] = servo, push
    cmd.setflags(write=False)
    big.setflags(write=False)
    w.setflags(write=False)
    return Allocation._make(
        True, margin, big[nf + 6 : nf + 12], big[nf : nf + 6], w, cmd[:n], cmd[n : 2 * n],
        cmd[2 * n : 3 * n], cmd[3 * n :], big[:nf].reshape(n, 3), problem.failed_names,
        "pinv", "", problem.failed,
    )


def clip_held(servo: list[float], push: list[float], problem: Problem) -> None:
    """Clip the failed rotors' (held) angles to their ranges, in place (lists of n, rad)."""
    for i, slo, shi, plo, phi in problem.failed_limits:
        servo[i] = min(max(servo[i], slo), shi)
        push[i] = min(max(push[i], plo), phi)


def finish(
    s: Settings,
    w: np.ndarray,
    fl: list[float],
    problem: Problem,
    hold_servo: np.ndarray,
    hold_push: np.ndarray,
    stage: str,
    qp_step: str,
    qp_active: list[tuple[int, bool, str] | None] | None = None,
    soft_hold: bool = False,
    boxes: list[tuple[float, float, float, float, float, float]] | None = None,
) -> Allocation:
    """The answer for thrust vectors ``fl`` (3n floats, N) and the demand ``w`` (6,): the
    commands (module docstring: atan2, held where undefined, clipped), then the achieved
    wrench, verdict, margin and active limits.

    Args:
        s: the allocator's settings; problem: the healthy rotors' precomputation.
        hold_servo, hold_push: the angles held where undefined, shape (n,), rad.
        stage, qp_step: as in `Allocation`.
        qp_active: the QP's active constraints (from its multipliers); None: found from the
            slacks.
        soft_hold: a rotor below ``s.soft_hold`` N keeps the held angles, with the thrust of
            f along them.
        boxes: per healthy rotor (servo lo, hi, push lo, hi, thrust lo, hi) to clip to in
            place of the limits (layer 3).
    """
    n = s.n_rotors
    hold = s.hold_thrust
    inv_kf = s.inv_kf
    hypot, atan2, sin, cos, sqrt = math.hypot, math.atan2, math.sin, math.cos, math.sqrt
    servo = hold_servo.tolist()
    push = hold_push.tolist()
    thrust = [0.0] * n
    speed = [0.0] * n
    fcmd = [0.0] * (3 * n)
    # min over limits of (distance to the limit) / T_max, exact ball: needed only when
    # feasible, which (b) and (c) answers are not (but for borderline demands: see below).
    with_slack = qp_step in ("", "exact")
    slack = math.inf
    if boxes is None:
        rotors = problem.finish_rotors
    else:
        rotors = [(r[0], *box) for r, box in zip(problem.fast_rotors, boxes, strict=True)]
    soft = s.soft_hold
    for j, slo, shi, plo, phi, tlo, thi in rotors:
        i = j // 3
        x, y, z = fl[j], fl[j + 1], fl[j + 2]
        yz = hypot(y, z)
        t = hypot(x, yz)
        if soft_hold and t < soft[i]:
            # A nearly idle rotor: its direction is ill defined (and cheap for the QP to
            # swing between the corners of its tilt cone): hold the angles, keep the
            # thrust along them (the nearest such vector; changes f by at most t).
            a, b = servo[i], push[i]
            cb = cos(b)
            t = x * sin(b) - y * sin(a) * cb + z * cos(a) * cb
            if t < 0.0:
                t = 0.0
        else:
            a = atan2(-y, z) if yz > hold else servo[i]
            b = atan2(x, yz) if t > hold else push[i]
        a = slo if a < slo else shi if a > shi else a
        b = plo if b < plo else phi if b > phi else b
        t = tlo if t < tlo else thi if t > thi else t
        servo[i], push[i], thrust[i] = a, b, t
        speed[i] = sqrt(t * inv_kf)
        cb = cos(b)
        fx, fy, fz = t * sin(b), -t * sin(a) * cb, t * cos(a) * cb
        fcmd[j], fcmd[j + 1], fcmd[j + 2] = fx, fy, fz
        if with_slack:
            sl = rotor_slack(s, i, t, fx, fy, fz)
            if sl < slack:
                slack = sl
    if problem.failed:
        clip_held(servo, push, problem)

    f_arr = np.array(fcmd)
    achieved = s.wrench_matrix @ f_arr
    residual = achieved - w
    peak = max(map(abs, residual.tolist()))
    feasible = peak <= s.tolerance
    if not feasible:
        margin = -correction(s, residual, peak)
    elif problem.nh:
        if not with_slack:
            for j, *_ in problem.fast_rotors:
                t = thrust[j // 3]
                sl = rotor_slack(s, j // 3, t, fcmd[j], fcmd[j + 1], fcmd[j + 2])
                if sl < slack:
                    slack = sl
        margin = slack if slack > 0.0 else 0.0
    else:
        margin = 0.0
    if qp_active is None:
        active = active_by_slack(s, fcmd, thrust, problem)
    else:
        active = []
        idle = s.idle_thrust
        for entry in qp_active:
            if entry is not None:
                i, face, label = entry
                # An idle rotor: every tilt face meets at the apex; not reported.
                if not (face and thrust[i] <= idle[i]) and label not in active:
                    active.append(label)
    if problem.failed:
        active.extend(problem.failed_names)
    out = np.array(thrust + speed + servo + push)
    out.setflags(write=False)  # read-only, and so are its views
    f_arr.setflags(write=False)
    achieved.setflags(write=False)
    residual.setflags(write=False)
    w.setflags(write=False)
    answer = Allocation._make(
        feasible, margin, residual, achieved, w, out[:n], out[n : 2 * n], out[2 * n : 3 * n],
        out[3 * n :], f_arr.reshape(n, 3), tuple(active), stage, qp_step, problem.failed,
    )
    if not feasible:  # the first part of the demand not met (`Allocation.unmet`)
        tol = s.tolerance
        r = residual.tolist()
        answer.__dict__["unmet"] = (
            "roll_pitch" if abs(r[3]) > tol or abs(r[4]) > tol else
            "force" if abs(r[0]) > tol or abs(r[1]) > tol or abs(r[2]) > tol else "yaw")
    return answer


def rotor_slack(s: Settings, i: int, t: float, fx: float, fy: float, fz: float) -> float:
    """Smallest distance (N) of rotor i's thrust vector (thrust t, vector (fx, fy, fz), N) to
    its exact limits, / T_max."""
    tmax = s.tmax[i]
    sl = tmax - t
    if fz - s.thrust_min < sl:
        sl = fz - s.thrust_min
    for gx, gy, gz in s.faces_py[i]:
        sf = -(gx * fx + gy * fy + gz * fz)
        if sf < sl:
            sl = sf
    return sl / tmax


def active_by_slack(
    s: Settings, fcmd: list[float], thrust: list[float], problem: Problem
) -> list[str]:
    """Limits within 1e-7 T_max of their bound, for answers that did not come from a QP."""
    active = []
    tmin = s.thrust_min
    for j, tmax, *_ in problem.fast_rotors:
        i = j // 3
        limit = 1e-7 * tmax
        fx, fy, fz = fcmd[j], fcmd[j + 1], fcmd[j + 2]
        if fz - tmin <= limit:
            active.append(f"thrust_min[{i}]")
        if tmax - thrust[i] <= limit:
            active.append(f"thrust_max[{i}]")
        if thrust[i] > s.idle_thrust[i]:
            for (gx, gy, gz), name in zip(s.faces_py[i], s.face_names[i], strict=True):
                if -(gx * fx + gy * fy + gz * fz) <= limit:
                    active.append(f"{name}[{i}]")
    return active


def correction(s: Settings, residual: np.ndarray, scale: float) -> float:
    """max_i ||(A^+ r)_i|| / T_max,i for the intact vehicle, finite for any finite r
    (scale = max |r_k| > 0)."""
    if scale > 1e150:  # keep the product finite
        c = (s.pinv_full @ (residual * (1e150 / scale))).tolist()
        factor = scale / 1e150
    else:
        c = (s.pinv_full @ residual).tolist()
        factor = 1.0
    hypot, inv = math.hypot, s.inv_tmax
    value = 0.0
    for i in range(s.n_rotors):
        v = hypot(c[3 * i], c[3 * i + 1], c[3 * i + 2]) * inv[i]
        if v > value:
            value = v
    return min(value * factor, _FLOAT_MAX)
