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
from numba import njit

if TYPE_CHECKING:
    from .problem import Problem
    from .qp import Answer as QpAnswer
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
        (rad, joints push{i}), "active": [labels] (`Allocation.active`: ``[i]`` is the
        0-based rotor index), "stage": str, "qp_step": str, "failed_rotors": [1-based rotor
        numbers], "unmet": str (`Allocation.unmet`)}``.
    """
    return {
        "feasible": bool(allocation.feasible),
        "margin": float(allocation.margin),
        "residual": allocation.residual.tolist(),
        "thrust": allocation.thrust.tolist(),
        "rotor_speed": allocation.rotor_speed.tolist(),
        "servo": allocation.servo.tolist(),
        "push": allocation.push.tolist(),
        "active": list(allocation.active),
        "stage": allocation.stage,
        "qp_step": allocation.qp_step,
        "failed_rotors": [i + 1 for i in allocation.failed],
        "unmet": allocation.unmet,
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
    fl: np.ndarray | list[float],
    problem: Problem,
    hold_servo: np.ndarray,
    hold_push: np.ndarray,
    stage: str,
    qp_step: str,
    qp_active: QpAnswer | list[tuple[int, bool, str] | None] | None = None,
    soft_hold: bool = False,
    boxes: list[tuple[float, float, float, float, float, float]] | None = None,
) -> Allocation:
    """The answer for thrust vectors ``fl`` (3n, N) and the demand ``w`` (6,): the commands
    (module docstring: atan2, held where undefined, clipped), then the achieved wrench,
    verdict, margin and active limits, in one compiled call (`finish_kernel`).

    Args:
        s: the allocator's settings; problem: the healthy rotors' precomputation.
        fl: the thrust vectors, a float64 array or a list of 3n floats.
        hold_servo, hold_push: the angles held where undefined, shape (n,), rad.
        stage, qp_step: as in `Allocation`.
        qp_active: the QP answer (`tiltquad.allocation.qp.Answer`) whose nonzero multipliers
            are the active constraints, or their labels (a list of
            `tiltquad.allocation.qp.Label`); None: found from the slacks.
        soft_hold: a rotor below ``s.soft_hold`` N keeps the held angles, with the thrust of
            f along them.
        boxes: per healthy rotor (servo lo, hi, push lo, hi, thrust lo, hi) to clip to in
            place of the limits (layer 3).
    """
    n = s.n_rotors
    if type(fl) is not np.ndarray:
        fl = np.array(fl, dtype=float)
    if boxes is None:
        table = problem.finish_table
    else:
        table = np.array([(r[0], *box) for r, box in zip(problem.fast_rotors, boxes,
                                                           strict=True)]).reshape(-1, 7)
        table.setflags(write=False)
    if qp_active is None:
        mode, lam, rows, codes = BY_SLACK, _NO_LAM, _NO_ROWS, s.slack_codes
    elif type(qp_active) is tuple:  # a QP answer: its multipliers
        qp = qp_active[2]
        mode, lam, rows, codes = BY_MULTIPLIER, qp_active[1], qp.rows_of, qp.codes
    else:
        mode, lam, rows, codes = GIVEN, _NO_LAM, _NO_ROWS, s.slack_codes
    out = np.empty(7 * n + 18)
    margin, feasible, mask, count = finish_kernel(
        fl, hold_servo, hold_push, w, table, problem.finish_consts,
        mode + WITH_SOFT_HOLD if soft_hold else mode, lam, rows, out, codes)
    out.setflags(write=False)  # read-only, and so are its views
    if mode == BY_SLACK:
        active = problem.slack_active.get(mask)
        if active is None:
            active = _labels_of(problem.slack_active, mask, s.slack_labels, problem.failed_names)
    elif mode == BY_MULTIPLIER:
        cache = qp.label_cache
        active = None if cache is None else cache.get(mask)
        if active is None:
            if cache is not None:
                active = _labels_of(cache, mask, qp.label_list, problem.failed_names)
            else:  # labels rewritten per call (layer 3): from the constraint indices
                names = qp.names
                found: list[str] = []
                for k in codes[:count].tolist():
                    label = names[k][2]
                    if label not in found:
                        found.append(label)
                active = (*found, *problem.failed_names)
    else:
        found = []
        idle = s.idle_thrust
        tl = out[:n].tolist()
        for entry in qp_active:
            if entry is not None:
                i, face, label = entry
                # An idle rotor: every tilt face meets at the apex; not reported.
                if not (face and tl[i] <= idle[i]) and label not in found:
                    found.append(label)
        active = (*found, *problem.failed_names)
    answer = Allocation._make(
        feasible, margin, out[7 * n + 6:7 * n + 12], out[7 * n:7 * n + 6], out[7 * n + 12:],
        out[:n], out[n:2 * n], out[2 * n:3 * n], out[3 * n:4 * n], out[4 * n:7 * n].reshape(n, 3),
        active, stage, qp_step, problem.failed,
    )
    if not feasible:  # the first part of the demand not met (`Allocation.unmet`)
        tol = s.tolerance
        r = out[7 * n + 6:7 * n + 12].tolist()
        answer.__dict__["unmet"] = (
            "roll_pitch" if abs(r[3]) > tol or abs(r[4]) > tol else
            "force" if abs(r[0]) > tol or abs(r[1]) > tol or abs(r[2]) > tol else "yaw")
    return answer


def _labels_of(cache: dict[int, tuple[str, ...]], mask: int, labels: list[str | None],
               failed_names: tuple[str, ...]) -> tuple[str, ...]:
    """The active limits of a label bit mask (bit b: ``labels[b]``), then the failed rotors'
    names, remembered in ``cache`` (a few thousand masks at most)."""
    if len(cache) >= LABEL_CACHE:
        cache.clear()
    active = cache[mask] = (*(labels[b] for b in range(len(labels)) if mask >> b & 1),
                            *failed_names)
    return active


#: How `finish_kernel` finds the active limits: from the slacks (`SLACK_KINDS` codes), from a
#: QP answer's nonzero multipliers (constraint indices), or not at all (given by the caller);
#: added to it, `WITH_SOFT_HOLD`: the soft hold of `finish`.
BY_SLACK, BY_MULTIPLIER, GIVEN, WITH_SOFT_HOLD = 0, 1, 2, 4
#: Codes of the limits found by slack: rotor i's limit k is code SLACK_KINDS i + k (k = 0:
#: thrust_min, 1: thrust_max, 2..5: its tilt faces in order).
SLACK_KINDS = 6
#: Columns of `Settings.finish_rotor`: T_max, 1 / T_max, soft hold, idle thrust (N, 1/N, N,
#: N), the number of tilt faces, then up to 4 face normals (x, y, z each).
FINISH_COLUMNS = 5 + 12
#: Distinct labels a label bit mask can hold (an int64's bits).
MASK_BITS = 63
LABEL_CACHE = 4096  # label tuples remembered per workspace (then forgotten and rebuilt)
_NO_LAM = np.zeros(0)
_NO_ROWS = np.zeros((3, 0), dtype=np.int64)
_NO_ROWS.setflags(write=False)


def finish_consts(s: Settings, failed_table: np.ndarray) -> np.ndarray:
    """`finish_kernel`'s constants of one set of healthy rotors in one read-only array:
    [`Settings.finish_rotor` (n x `FINISH_COLUMNS`); hold_thrust, 1 / k_f, T_min,
    tolerance; A (6 x 3n); the intact vehicle's A^+ (3n x 6); per failed rotor (i, servo
    lo, hi, push lo, hi)], each flattened by rows."""
    out = np.concatenate([s.finish_rotor.ravel(), s.finish_scalars, s.wrench_matrix.ravel(),
                          s.pinv_full.ravel(), failed_table.ravel()])
    out.setflags(write=False)
    return out


@njit(cache=True)
def _slack(rc, tmin, i, t, fx, fy, fz):
    """Rotor i's thrust vector's smallest distance to its exact limits, / T_max (rc:
    `Settings.finish_rotor`)."""
    tmax = rc[i, 0]
    sl = tmax - t
    if fz - tmin < sl:
        sl = fz - tmin
    for k in range(int(rc[i, 4])):
        sf = -(rc[i, 5 + 3 * k] * fx + rc[i, 6 + 3 * k] * fy + rc[i, 7 + 3 * k] * fz)
        if sf < sl:
            sl = sf
    return sl / tmax


@njit(cache=True)
def finish_kernel(fl, hold_servo, hold_push, w, table, consts, flags, lam, rows, out, codes):
    """`finish`'s arithmetic (n rotors, m QP constraints).

    Args:
        fl: thrust vectors (3n,), N; hold_servo, hold_push: (n,), rad; w: the demand (6,).
        table: per healthy rotor (3 i, servo lo, hi, push lo, hi, thrust lo, hi), (n_h, 7).
        consts: `finish_consts`.
        flags: `BY_SLACK`, `BY_MULTIPLIER` (lam: the multipliers (m,), rows: per constraint
            its rotor (-1: none), whether it is a tilt face and its label's bit (-1: none),
            (3, m)) or `GIVEN`, plus `WITH_SOFT_HOLD` for the soft hold of `finish`.
        out: (7 n + 18,) <- [thrust (N); speed (rad/s); servo; push (rad); f (3n, N);
            achieved (6); residual (6); w (6)].
        codes: (>= m, >= 6 n) <- the active limits' codes (`BY_SLACK`) or constraint
            indices (`BY_MULTIPLIER`, tilt faces of idle rotors left out).

    Returns:
        (margin, feasible, the codes' label bit mask, the number of codes written).
    """
    n = hold_servo.shape[0]
    mode = flags & 3
    soft_hold = (flags & WITH_SOFT_HOLD) != 0
    o = n * FINISH_COLUMNS
    rc = consts[:o].reshape(n, FINISH_COLUMNS)
    hold, inv_kf, tmin, tol = consts[o], consts[o + 1], consts[o + 2], consts[o + 3]
    o += 4
    a = consts[o:o + 18 * n].reshape(6, 3 * n)
    pinv = consts[o + 18 * n:o + 36 * n].reshape(3 * n, 6)
    failed_table = consts[o + 36 * n:].reshape(-1, 5)
    for i in range(n):
        out[i] = 0.0
        out[n + i] = 0.0
        out[2 * n + i] = hold_servo[i]
        out[3 * n + i] = hold_push[i]
    for j in range(3 * n):
        out[4 * n + j] = 0.0
    slack = math.inf
    for r in range(table.shape[0]):
        j = int(table[r, 0])
        slo, shi, plo, phi, tlo, thi = (table[r, 1], table[r, 2], table[r, 3], table[r, 4],
                                        table[r, 5], table[r, 6])
        i = j // 3
        x, y, z = fl[j], fl[j + 1], fl[j + 2]
        yz = math.hypot(y, z)
        t = math.hypot(x, yz)
        if soft_hold and t < rc[i, 2]:
            # A nearly idle rotor: its direction is ill defined (and cheap for the QP to
            # swing between the corners of its tilt cone): hold the angles, keep the
            # thrust along them (the nearest such vector; changes f by at most t).
            al, be = out[2 * n + i], out[3 * n + i]
            cb = math.cos(be)
            t = x * math.sin(be) - y * math.sin(al) * cb + z * math.cos(al) * cb
            if t < 0.0:
                t = 0.0
        else:
            al = math.atan2(-y, z) if yz > hold else out[2 * n + i]
            be = math.atan2(x, yz) if t > hold else out[3 * n + i]
        al = slo if al < slo else shi if al > shi else al
        be = plo if be < plo else phi if be > phi else be
        t = tlo if t < tlo else thi if t > thi else t
        out[2 * n + i], out[3 * n + i], out[i] = al, be, t
        out[n + i] = math.sqrt(t * inv_kf)
        cb = math.cos(be)
        fx, fy, fz = t * math.sin(be), -t * math.sin(al) * cb, t * math.cos(al) * cb
        out[4 * n + j], out[4 * n + j + 1], out[4 * n + j + 2] = fx, fy, fz
        sl = _slack(rc, tmin, i, t, fx, fy, fz)
        if sl < slack:
            slack = sl
    for r in range(failed_table.shape[0]):
        i = int(failed_table[r, 0])
        out[2 * n + i] = min(max(out[2 * n + i], failed_table[r, 1]), failed_table[r, 2])
        out[3 * n + i] = min(max(out[3 * n + i], failed_table[r, 3]), failed_table[r, 4])
    ach, res = 7 * n, 7 * n + 6
    peak = 0.0
    for k in range(6):
        acc = 0.0
        for j in range(3 * n):
            acc += a[k, j] * out[4 * n + j]
        out[ach + k] = acc
        out[res + k] = acc - w[k]
        out[res + 6 + k] = w[k]
        if abs(out[res + k]) > peak:
            peak = abs(out[res + k])
    feasible = peak <= tol
    if not feasible:
        # -max_i ||(A^+ r)_i|| / T_max,i, finite for any finite r.
        scale, factor = 1.0, 1.0
        if peak > 1e150:  # keep the product finite
            scale, factor = 1e150 / peak, peak / 1e150
        value = 0.0
        for i in range(n):
            c0, c1, c2 = 0.0, 0.0, 0.0
            for k in range(6):
                rk = out[res + k] * scale
                c0 += pinv[3 * i, k] * rk
                c1 += pinv[3 * i + 1, k] * rk
                c2 += pinv[3 * i + 2, k] * rk
            v = math.hypot(math.hypot(c0, c1), c2) * rc[i, 1]
            if v > value:
                value = v
        margin = -min(value * factor, _FLOAT_MAX)
    elif table.shape[0]:
        margin = slack if slack > 0.0 else 0.0
    else:
        margin = 0.0
    count = 0
    mask = 0
    if mode == BY_SLACK:
        for r in range(table.shape[0]):
            j = int(table[r, 0])
            i = j // 3
            tmax = rc[i, 0]
            limit = 1e-7 * tmax
            fx, fy, fz = out[4 * n + j], out[4 * n + j + 1], out[4 * n + j + 2]
            t = out[i]
            first = SLACK_KINDS * i
            if fz - tmin <= limit:
                mask |= 1 << first
            if tmax - t <= limit:
                mask |= 1 << (first + 1)
            if t > rc[i, 3]:
                for k in range(int(rc[i, 4])):
                    if -(rc[i, 5 + 3 * k] * fx + rc[i, 6 + 3 * k] * fy
                         + rc[i, 7 + 3 * k] * fz) <= limit:
                        mask |= 1 << (first + 2 + k)
    elif mode == BY_MULTIPLIER:
        for k in range(lam.shape[0]):
            if lam[k] != 0.0:
                i = rows[0, k]
                if i < 0:
                    continue
                # An idle rotor: every tilt face meets at the apex; not reported.
                if rows[1, k] and out[i] <= rc[i, 3]:
                    continue
                codes[count] = k
                count += 1
                if rows[2, k] >= 0:
                    mask |= 1 << rows[2, k]
    return margin, feasible, mask, count
