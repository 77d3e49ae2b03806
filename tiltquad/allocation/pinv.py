"""Layer 1 of the allocator: the pseudo-inverse answer, accepted inside the exact limits, as one
compiled (numba) call (docs/allocation.md, "Layers", 1, and "The fast path from compiled
code").

Over the healthy rotors h, f = A_h^+ w (zero on failed rotors). One precomputed product
(`fast_matrix`) gives

    M w = [f (3n);  A f (6);  A f - w (6);  -(g . f_i) / T_max,i for every tilt half-space g],

and the kernel accepts f when every healthy f_i is in F_i with the exact ball:
||f_i|| <= T_max,i, z_i >= T_min and every tilt slack >= 0. Its commands follow
`tiltquad.allocation.answer` (T = ||f_i||, omega = sqrt(T / k_f), servo atan2(-y, z), push
atan2(x, sqrt(y^2 + z^2))), and its margin is min over rotors and limits of slack / T_max.
At full rank A A_h^+ = I, so the residual is round-off and the answer feasible.

`FastPath` is what the kernel reads for one set of healthy rotors
(`tiltquad.allocation.Allocator.fast_path`), `alloc_pinv` the kernel; its return codes:

* `ACCEPTED` (value: the margin): the answer, as `Allocator.answer_from_fast_path` makes it.
* `LIMIT_BROKEN` (value: the largest violation / T_max): the QPs answer.
* `ANGLE_UNDEFINED`: some healthy rotor's thrust lies along its arm (sqrt(y^2 + z^2) <=
  ``hold_thrust``), so its servo angle is held: `Allocator.allocate`'s general path answers.
* `STEP_TOO_FAR` (value: the margin): inside the limits, but (with a previous answer and
  ``step_check``) some hinge moves more than ``accept_angle`` or some thrust more than
  ``accept_thrust`` from the previous answer: the QPs (with the continuity term, or the rate
  limits) answer.
* `DEMAND_CAPPED`: a demand component beyond ``demand_cap`` (or NaN): the QPs answer, with the
  demand scaled down.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

ACCEPTED = 0
LIMIT_BROKEN = 1
ANGLE_UNDEFINED = 2
STEP_TOO_FAR = 3
DEMAND_CAPPED = 4


class FastPath(NamedTuple):
    """Layer 1 of one set of healthy rotors as the compiled loop reads it (n rotors, k of them
    healthy; `tiltquad.allocation.Allocator.fast_path`). The arrays are read-only.

    Passing a ``FastPath`` to `alloc_pinv` from compiled code costs nothing; from Python each
    call pays a few microseconds to convert it, so `Allocator.allocate` passes its fields to
    `alloc_pinv_arrays` instead (the same kernel).

    Attributes:
        matrix: M of the module docstring, shape (3 n + 12 + tilt half-spaces, 6):
            [f (3 n); A f (6); A f - w (6); tilt slacks / T_max] = M w.
        rotors: per healthy rotor 3 i, T_max (N), servo lo, hi, push lo, hi (rad; the
            margin-reduced ranges), shape (k, 6).
        n_f: 3 n.
        hold_thrust: N; a thrust vector closer than this to the arm (sqrt(y^2 + z^2)) has
            no servo angle.
        thrust_min: T_min, N.
        inv_kf: 1 / k_f, (rad/s)^2 / N.
        step_check: the allocator checks each answer's step from the previous one
            (continuity or rate limits).
        accept_angle: the largest hinge step from the previous answer the fast path takes,
            rad (inf: any).
        accept_thrust: the largest thrust step from the previous answer the fast path
            takes, N (inf: any).
        demand_cap: N, N m; a demand with a component beyond it goes to the QPs, scaled.
    """

    matrix: np.ndarray
    rotors: np.ndarray
    n_f: int
    hold_thrust: float
    thrust_min: float
    inv_kf: float
    step_check: bool
    accept_angle: float
    accept_thrust: float
    demand_cap: float


def fast_matrix(
    wrench_matrix: np.ndarray, pinv_full: np.ndarray, healthy: tuple[int, ...],
    face_normals: list[np.ndarray], thrust_max: np.ndarray,
) -> np.ndarray:
    """M of the module docstring.

    Args:
        wrench_matrix: A, shape (6, 3n).
        pinv_full: A_h^+ with zero rows for the failed rotors, shape (3n, 6).
        healthy: the healthy rotors' indices.
        face_normals: per rotor its tilt half-space normals, shape (faces, 3).
        thrust_max: T_max per rotor, shape (n,), N.

    Returns:
        M, shape (3n + 12 + healthy rotors' faces, 6).
    """
    face_rows = [
        -(normal @ pinv_full[3 * i : 3 * i + 3]) / thrust_max[i]
        for i in healthy
        for normal in face_normals[i]
    ]
    achieved = wrench_matrix @ pinv_full
    return np.vstack(
        [pinv_full, achieved, achieved - np.eye(6), np.array(face_rows).reshape(-1, 6)]
    )


@njit(cache=True, _nrt=False)  # allocates nothing: no reference counting
def alloc_pinv_arrays(w, fast_matrix, rotors, nf, hold_servo, hold_push, hold, tmin, inv_kf,
                      step_check, accept_angle, accept_thrust, prev_thrust, big, cmd):
    """`alloc_pinv` with the `FastPath` fields passed one by one (``fast_matrix`` = matrix,
    ``nf`` = n_f, ``hold`` = hold_thrust, ``tmin`` = thrust_min) and without the demand cap
    check; ``step_check``: make the step check (a previous answer exists and the allocator
    checks steps). Returns (code, value) as `alloc_pinv`, never `DEMAND_CAPPED`."""
    rows, cols = fast_matrix.shape
    for r in range(rows):
        acc = 0.0
        for c in range(cols):
            acc += fast_matrix[r, c] * w[c]
        big[r] = acc
    margin = math.inf
    for r in range(nf + 12, rows):
        if big[r] < margin:
            margin = big[r]
    if margin < 0.0:
        return LIMIT_BROKEN, -margin
    n = hold_servo.shape[0]
    for i in range(n):
        cmd[i] = 0.0
        cmd[n + i] = 0.0
        cmd[2 * n + i] = hold_servo[i]
        cmd[3 * n + i] = hold_push[i]
    far = False
    for q in range(rotors.shape[0]):
        j = int(rotors[q, 0])
        tmax, slo, shi, plo, phi = (rotors[q, 1], rotors[q, 2], rotors[q, 3], rotors[q, 4],
                                    rotors[q, 5])
        x, y, z = big[j], big[j + 1], big[j + 2]
        yz = math.hypot(y, z)
        t = math.hypot(x, yz)
        if t > tmax or z < tmin:
            return LIMIT_BROKEN, max(t - tmax, tmin - z) / tmax
        if yz <= hold:
            return ANGLE_UNDEFINED, 0.0
        a = math.atan2(-y, z)
        b = math.atan2(x, yz)
        i = j // 3
        if step_check and (abs(a - cmd[2 * n + i]) > accept_angle
                           or abs(b - cmd[3 * n + i]) > accept_angle
                           or abs(t - prev_thrust[i]) > accept_thrust):
            far = True
        # Round-off guard only: the limits were checked above.
        cmd[2 * n + i] = slo if a < slo else shi if a > shi else a
        cmd[3 * n + i] = plo if b < plo else phi if b > phi else b
        cmd[i] = t
        cmd[n + i] = math.sqrt(t * inv_kf)
        slack = (tmax - t if tmax - t < z - tmin else z - tmin) / tmax
        if slack < margin:
            margin = slack
    return (STEP_TOO_FAR if far else ACCEPTED), margin


@njit(cache=True, _nrt=False)  # allocates nothing: no reference counting
def alloc_pinv(w, fp, hold_servo, hold_push, prev_thrust, step_check, big, cmd):
    """Layer 1 for the demand w = [u; tau_b] (6,) (module docstring).

    Args:
        w: the demand, shape (6,), N and N m.
        fp: the `FastPath` of the healthy rotors.
        hold_servo, hold_push: the previous answer's angles (zeros without one), shape (n,),
            rad: held on failed rotors.
        prev_thrust: the previous answer's thrust, shape (n,), N (read only with the step
            check).
        step_check: a previous answer exists: the step check is made if ``fp.step_check``
            too.
        big: output, shape (rows of fp.matrix,): fp.matrix @ w = [f; A f; A f - w; slacks].
        cmd: output, shape (4 n,): [thrust (N); speed (rad/s); servo; push (rad)].

    Returns:
        (code, value): a code of the module docstring and its value.
    """
    cap = fp.demand_cap
    for c in range(6):
        if not abs(w[c]) <= cap:
            return DEMAND_CAPPED, 0.0
    return alloc_pinv_arrays(w, fp.matrix, fp.rotors, fp.n_f, hold_servo, hold_push,
                             fp.hold_thrust, fp.thrust_min, fp.inv_kf,
                             step_check and fp.step_check, fp.accept_angle, fp.accept_thrust,
                             prev_thrust, big, cmd)
