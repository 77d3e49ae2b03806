"""Control allocation: body wrench -> tilt angles and rotor speeds, with feasibility checks.

The problem (docs/allocation.md has the details). Rotor i has an arm-frame thrust vector
f_i in R^3 (N); the body wrench is linear in f = [f_1; ...; f_n] (``tiltquad.model.wrench_map``):

    w = [u; tau_b] = A f,      A in R^{6 x 3n},

u the body force (N) and tau_b the body torque about the core origin = centre of mass (N m),
both in the core body frame. Rotor i's commands follow from f_i = (x, y, z) by

    T_i = ||f_i||  (N),   omega_i = sqrt(T_i / k_f)  (rad/s),
    alpha_i = atan2(-y, z)  (servo, rad),   beta_i = atan2(x, sqrt(y^2 + z^2))  (push, rad).

The feasible set of rotor i (with tilt margin m >= 0 rad and minimum thrust T_min >= 0 N) is

    F_i = { f_i : ||f_i|| <= T_max,i,   z >= T_min,
                  alpha_lo + m <= alpha_i <= alpha_hi - m,   |beta_i| within beta range - m },

where the hinge ranges [lo, hi] are the joint ranges clipped to [-pi/2, pi/2] (both hinges in
[-pi/2, pi/2] <=> z >= 0, the hemisphere). Written in f the tilt limits are half-spaces through
the origin with unit normals (so the slacks below are Euclidean distances, in N):

    servo hi:  y cos(a_hi) + z sin(a_hi) >= 0      servo lo:  -y cos(a_lo) - z sin(a_lo) >= 0
    push hi:  -x cos(b_hi) + z sin(b_hi) >= 0      push lo:    x cos(b_lo) - z sin(b_lo) >= 0

The servo ones are exact. The exact push limit |x| <= tan(b) sqrt(y^2 + z^2) is not convex; the
push half-spaces use z in place of sqrt(y^2 + z^2), a convex inner approximation that is exact at
zero servo angle (documented loss: the push limit shrinks by the servo tilt). With m = 0 and the
model's [-pi/2, pi/2] ranges every tilt half-space is the hemisphere z >= 0 itself and drops out.
F_i is convex, and so is the attainable wrench set W = A (F_1 x ... x F_n). T_min is imposed as
z >= T_min, a convex inner approximation of ||f_i|| >= T_min (exact untilted).

Layers of :meth:`Allocator.allocate`:

1. Pseudo-inverse over the healthy rotors, f = A_h^+ w, accepted when every f_i is in F_i (the
   exact ball, not a polytope).
2. Otherwise small QPs solved by DAQP, each on the healthy rotors' 3 n_h variables with the
   hemisphere z >= T_min as a bound, the tilt half-spaces and a polytope P_i inside the thrust
   ball (K unit normals n_k over the upper hemisphere, n_k . f_i <= rho T_max,i, with rho chosen
   so that every vertex of P_i lies on the sphere ||f|| = T_max,i; P_i contains the ball of
   radius rho T_max,i, so the attainable set of the QP contains rho W):

   a. exact:        min 1/2 ||f||^2                                 s.t.  A_h f = w
   b. torque first: min 1/2 ||A_u f - u||^2 + eps/2 ||f||^2         s.t.  A_tau f = tau
   c. weighted:     min 1/2 ||A_tau f - tau||^2 + 1/(2 W) (||A_u f - u||^2 + eps ||f||^2)

   (all also s.t. the limits). The answer is (a)'s if (a) is feasible: the demand is met
   exactly, by the minimum-norm thrust vectors, which are the pseudo-inverse's whenever those
   are inside the limits, so the allocation is continuous across the switch of layers.
   Otherwise (b)'s if the torque is attainable: the torque is met exactly and the force error
   minimised (attitude before position, exact lexicographic order; eps = 1e-6 only makes the
   solution unique, and costs at most ~3e-4 N of force error). Otherwise (c)'s: the torque error
   is traded against the force error with weight W = 1e4 ((N m)^2 against N^2), so the torque
   error is within about 1e-4 of its least value (a documented heavy weighting instead of a
   second lexicographic QP: such demands are absurd, and one QP is cheaper than two).
   Which QP is tried first is a speed matter only, and does not change the answer: (a) first,
   unless the pseudo-inverse breaks a limit by more than 0.1 T_max, when (b) goes first and
   (a) follows only if (b)'s force error is below 1e-2 N; (b) is skipped when the torque lies
   outside the support function of the QPs' attainable torques in 64 directions (precomputed,
   exact for those directions, so it never skips an attainable torque).

   Continuity (``continuity`` = mu > 0, default 1, and the previous answer given, as in
   flight). In saturation the optimum of (b) is a face, not a point (eps alone picks one, and
   its choice jumps with the demand), and a nearly idle rotor's direction costs the QP nothing:
   the angles chattered between the corners of the tilt cone, +-85 deg, every few ms. So each
   QP also minimises 1/2 (f - f_prev)^T M (f - f_prev), per rotor

       M_i = mu (d d^T + (T_s / T~)^2 (e_a e_a^T / cos^2 b + e_b e_b^T))
           ~ mu (dT^2 + T_s^2 (da^2 + db^2))   (linearised about the previous commands),

   (d, e_a, e_b) the thrust axis and the unit servo and push tangents at the previous angles
   (a, b), T_s = T_max, T~ = max(T_prev, 0.05 T_max): angle changes cost the same at any
   thrust (0.1 rad ~ 2 N), servo motion near the gimbal singularity (|b| -> 85 deg) is
   expensive, and a nearly idle rotor keeps its direction. (a) then minimises
   1/2 ||f||^2 + that (the exact answer nearest the previous, drifting to the minimum norm), (b)
   and (c) add it with weights 1 and 1/W: the force error of a saturated answer lags its least
   value a little (docs/allocation.md, "Limits"), the torque is still met exactly.
   Verdicts do not change: feasibility is (a)'s constraint set, the objective does not enter
   it; (a) is tried unless the demand is certainly out of reach (beyond the support of the
   attainable set in the normal direction of the last saturated answer, from its KKT
   conditions, or, for a large pseudo-inverse violation, (b) without the term has force error
   above 1e-2 N). A saturated answer's rotor below 1e-3 T_max keeps the previous angles with
   the thrust of f along them (never in an exact answer). The fast path is taken only if no
   hinge moves more than 0.05 rad from the previous answer: else (a) with the term answers,
   so that the return from saturation to the pseudo-inverse is gradual. M is rebuilt (and
   the QPs refactorised) only when a previous angle moved 0.1 rad, or a floored thrust 50 %,
   since it was.
   Lift floor (``lift_floor`` = L_f N, off by default, and ``up`` given: the world's up axis
   in the body frame, R_E2B e_z; ``tiltquad.sim`` passes it when the allocator has a floor).
   A saturated answer then keeps at least L = min(up . u, L_f, h(up)) of lift, h(up) the
   largest lift the QPs' limits allow (a support function over the rotors' polytope
   vertices, less 1e-6 of the summed T_max), before the torque: the order is the exact
   lexicographic one floor, torque, force. With g = A_u^T up: a torque-first answer with
   g . f >= L stands (it is the optimum with the row as well); else QP (b) with the row
   g . f >= L added; if that is infeasible, or the torque was out of reach anyway, the
   torque level alone, min 1/2 ||A_tau f - tau||^2 + delta/2 ||f||^2 (delta = 1e-9) with the
   row, then QP (b) with the torque it reached (the least force error given it). Same force
   objective and continuity term as (b); ``qp_step`` stays ``torque_first`` (torque met) or
   ``weighted`` (torque error least above the floor) and ``"lift_floor"`` is listed in
   ``active`` when the row binds. Feasible demands (QP (a) and the fast path) and every
   verdict are unchanged; L_f = m g or a little more keeps a vehicle with a failed rotor in
   the air where the torque-first answer would give up lift to hold the attitude. Not in
   layer 3: a floored answer out of the rate limits' reach is re-solved by the rate step's
   own (b) and (c), without the row.

3. Rate-aware step (``servo_rate`` rad/s for both hinges, ``thrust_rate`` N/s, ``dt`` s; off
   by default; needs the previous answer). If layer 2's commands move some healthy rotor
   further than rate x dt from the previous ones, QPs (a), (b), (c) (same objectives, from the
   step layer 2 ended at) are solved again over the set each rotor can reach in one period,
   a convex polyhedral inner approximation about the previous angles (a0, b0) and thrust T0:
   servo within [a0 - da, a0 + da] (two exact half-spaces through the origin), push within
   [b0 - da, b0 + da] (half-spaces in (x, s) with s = (y, z) . (-sin a0, cos a0), exact at the
   servo angle a0; the joint limits' push faces use z, the same at a0 = 0), thrust below
   min(T_max, T0 + dT) (the polytope scaled) and above T0 - dT (d_t . f >= T0 - dT along the
   direction nearest layer 2's inside the angle box, an inner bound of ||f|| >= T0 - dT), all
   intersected with the joint limits; da = servo_rate dt, dT = thrust_rate dt (less 1e-9
   relative). The commands are then clipped to these boxes: every hinge moves at most da and
   every thrust at most dT per call, exactly. Stage ``"rate"``; rate limits at their bound
   are listed as ``servo_rate[i]``, ``push_rate[i]``, ``thrust_rate[i]``. The verdict is about
   the rate-limited commands (a demand out of reach within one period is infeasible).

After each layer the angles come from atan2 and are clipped to the margin-reduced ranges (in
layer 3 the rate boxes), the thrust to [T_min, T_max] (0 on failed rotors), and where an angle
is undefined the previous one is held: both angles when T_i is below ``hold_thrust``, the servo
angle alone when the thrust lies along the arm (sqrt(y^2 + z^2) below ``hold_thrust``). The
achieved wrench is recomputed from these commands, so ``residual = achieved - demanded`` is
exactly what the vehicle would produce.

Verdict and margin (dimensionless, in units of each rotor's T_max):

* ``feasible`` <=> every component of the residual is at most ``tolerance`` (N, N m).
* feasible: margin = min over healthy rotors i and limits of (Euclidean distance from f_i to the
  limit) / T_max,i >= 0. Every rotor can move its thrust vector by margin T_max in any direction
  without reaching a limit, so every wrench w + dw with ||(A_h^+ dw)_i|| <= margin T_max,i is
  attainable (a certificate, conservative).
* infeasible: margin = -max_i ||(A^+ r)_i|| / T_max,i < 0, with A^+ the pseudo-inverse of the
  intact vehicle: the largest per-rotor thrust-vector change (as a fraction of T_max) that the
  least-norm correction of the residual r would need.

Also here: :func:`check_trajectory` (a whole planned trajectory, instant by instant) and
:func:`paper_reference_wrenches` (the wrench the paper's 6-DOF reference needs, by inverse
dynamics of eq. (3)).
"""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import daqp
import mujoco
import numpy as np
from scipy.spatial import HalfspaceIntersection

from . import _kernels, frames
from .model import RotorGeometry, rotor_geometry, vehicle_params, wrench_map
from .plants import damping_force, damping_torque
from .trajectories import PAPER_REFERENCE, Reference
from .uncertainty import Uncertainty

WRENCH_COMPONENTS: tuple[str, ...] = ("u_x", "u_y", "u_z", "tau_x", "tau_y", "tau_z")
"""Names of the wrench components [u; tau_b], used in error messages."""

DEFAULT_TILT_MARGIN = math.radians(5.0)
"""Default angle kept clear of every hinge limit, rad (5 deg: away from the gimbal's singular
horizontal thrust, where the servo angle is ill defined)."""

# Polytope designs inside the thrust ball: rings of facet normals over the upper hemisphere,
# (normals per ring, polar angle of each ring in deg; the first ring is the top facet). Polar
# angles were optimised (Nelder-Mead) for the largest inscribed-to-circumscribed ratio rho; rho
# itself is recomputed from the vertices at construction.
_BALL_DESIGNS: dict[int, tuple[tuple[int, ...], tuple[float, ...]]] = {
    19: ((1, 6, 12), (0.0, 40.232, 72.460)),
    37: ((1, 6, 12, 18), (0.0, 28.569, 50.494, 76.956)),
    61: ((1, 6, 12, 18, 24), (0.0, 22.172, 38.878, 58.736, 79.664)),
    87: ((1, 6, 12, 18, 23, 27), (0.0, 17.447, 32.506, 49.084, 64.743, 81.507)),
}

_INF = 1e30  # DAQP's infinity
_EPS_REG = 1e-6  # regularisation of QPs (b) and (c), relative to the unit weight of ||A_u f - u||^2
_TORQUE_WEIGHT = 1e4  # W of QP (c)
_EPS_TORQUE_LEVEL = 1e-9  # regularisation of the lift floor's torque level (unique minimiser)
# Demands with a component beyond this many times the summed T_max (N, or N m) are scaled down,
# keeping their direction, before a QP sees them: the QP data stay in a sane floating-point
# range (DAQP fails on q ~ 1e8). The residual is still against the original demand.
_DEMAND_CAP = 1e3
# Speed only (see Allocator._qp): above this pseudo-inverse violation (of T_max) try QP (b) first.
_ORDER_VIOLATION = 0.10
# With (b) first, (a) is tried when (b)'s force error is below this (N): (b)'s regularisation
# alone leaves at most ~3e-4 N on a feasible demand.
_NEAR_FEASIBLE = 1e-2
_TORQUE_DIRECTIONS = 64  # directions of the torque support check (speed only)
# Continuity: the fast path's answer is taken only if no hinge angle moves more than this (rad)
# from the previous answer's.
_ACCEPT_ANGLE = 0.05
_RATE_SHRINK = 1e-9
# The continuity metric is rebuilt when a previous angle moved more than this (rad) since it
# was, or a thrust (floored) by more than this fraction.
_METRIC_ANGLE = 0.1
_METRIC_THRUST = 0.5
_FLOAT_MAX = float(np.finfo(float).max)


# --------------------------------------------------------------------------------------------
# Results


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
            rotors; in layer 3 also ``"servo_rate[i]"``, ``"push_rate[i]"``,
            ``"thrust_rate[i]"`` (a rate limit at its bound). Tilt limits of an idle rotor
            (thrust ~ 0, where all meet) are not listed.
        stage: ``"pinv"`` (layer 1), ``"qp"`` (layer 2) or ``"rate"`` (layer 3: the rate
            limits changed the answer).
        qp_step: ``""`` for pinv; ``"exact"``, ``"torque_first"``, ``"weighted"`` for QPs (a),
            (b), (c) of the module docstring (in layer 3: over the reachable set);
            ``"fallback"`` if every QP failed (the clipped pseudo-inverse answer, or in layer 3
            layer 2's answer clipped to the rate boxes; not expected in practice).
        failed: indices of the failed rotors (thrust 0, angles held), sorted.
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
    "push", "f", "active", "stage", "qp_step", "failed",
), "Allocation._make must fill every field"


def _pinv_answer(problem: _Problem, margin: float, w: np.ndarray, big: np.ndarray,
                 out: np.ndarray) -> Allocation:
    """The feasible layer-1 answer from `_kernels.alloc_pinv`'s ``big`` and ``out`` (made
    read-only, as their views in the answer) for the demand ``w`` (6,)."""
    nf = problem.n_f
    n = nf // 3
    out.setflags(write=False)
    big.setflags(write=False)
    w.setflags(write=False)
    return Allocation._make(
        True, margin, big[nf + 6 : nf + 12], big[nf : nf + 6], w, out[:n], out[n : 2 * n],
        out[2 * n : 3 * n], out[3 * n :], big[:nf].reshape(n, 3), problem.failed_names,
        "pinv", "", problem.failed,
    )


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


# --------------------------------------------------------------------------------------------
# The thrust-ball polytope


def ball_polytope(facets: int) -> tuple[np.ndarray, float]:
    """Unit facet normals of a polytope inside the unit half-ball, and its ratio rho.

    The polytope is {f : n_k . f <= rho, z >= 0}: its vertices lie on the unit sphere (so it is
    inside the ball) and it contains the half-ball of radius rho.

    Args:
        facets: number of facets K, one of 19, 37, 61, 87.

    Returns:
        normals, shape (K, 3), and rho (dimensionless, < 1).

    Raises:
        ValueError: no design with that many facets.
    """
    if facets not in _BALL_DESIGNS:
        raise ValueError(f"ball_facets must be one of {sorted(_BALL_DESIGNS)}, got {facets!r}")
    counts, polar_deg = _BALL_DESIGNS[facets]
    normals = []
    for ring, (count, polar) in enumerate(zip(counts, polar_deg, strict=True)):
        theta = math.radians(polar)
        for j in range(count):
            azimuth = 2 * math.pi * (j + 0.5 * (ring % 2)) / count
            normals.append(
                [math.sin(theta) * math.cos(azimuth), math.sin(theta) * math.sin(azimuth),
                 math.cos(theta)]
            )
    normals_arr = np.array(normals)
    halfspaces = np.vstack([np.hstack([normals_arr, -np.ones((facets, 1))]), [0.0, 0.0, -1.0, 0.0]])
    vertices = HalfspaceIntersection(halfspaces, np.array([0.0, 0.0, 0.3])).intersections
    rho = 1.0 / float(np.linalg.norm(vertices, axis=1).max())
    return normals_arr, rho


# --------------------------------------------------------------------------------------------
# One set of healthy rotors: precomputed matrices and QP workspaces


class _Problem:
    """Everything precomputed for one set of healthy rotors (pseudo-inverse, QP models)."""

    def __init__(self, alloc: Allocator, failed: frozenset[int]) -> None:
        n = alloc.n_rotors
        self.failed = tuple(sorted(failed))
        self.healthy = tuple(i for i in range(n) if i not in failed)
        nh = len(self.healthy)
        self.nh = nh
        self.cols = np.array([3 * i + k for i in self.healthy for k in range(3)], dtype=int)
        a = alloc.wrench_matrix[:, self.cols]
        self.a = a
        self.failed_names = tuple(f"failed[{i}]" for i in self.failed)
        self.rank = int(np.linalg.matrix_rank(a)) if nh else 0
        self.fast = nh > 0 and self.rank == 6
        self.n_f = 3 * n
        self.fast_rotors = tuple(
            (3 * i, float(alloc.thrust_max[i]), *alloc._servo_lim[i], *alloc._push_lim[i])
            for i in self.healthy
        )
        self.fast_rotor_array = np.array(self.fast_rotors, dtype=float).reshape(-1, 6)
        # For _finish: (j, servo lo, hi, push lo, hi, thrust lo, hi).
        self.finish_rotors = tuple(
            (j, slo, shi, plo, phi, alloc.thrust_min, tmax)
            for j, tmax, slo, shi, plo, phi in self.fast_rotors
        )
        if nh == 0:
            return
        pinv = np.linalg.pinv(a)
        self.pinv_full = np.zeros((3 * n, 6))
        self.pinv_full[self.cols] = pinv
        # Layer 1 in one product: [f; A f; A f - w; tilt slacks / T_max] = fast_matrix @ w.
        face_rows = [
            -(normal @ self.pinv_full[3 * i : 3 * i + 3]) / alloc.thrust_max[i]
            for i in self.healthy
            for normal in alloc._face_normals[i]
        ]
        achieved = alloc.wrench_matrix @ self.pinv_full
        self.fast_matrix = np.vstack(
            [self.pinv_full, achieved, achieved - np.eye(6), np.array(face_rows).reshape(-1, 6)]
        )

        # Equality rows in an orthonormal basis of range(A_h): no dependent rows for DAQP when a
        # rank is lost; a demand outside the range then gets a residual, never a wrong verdict.
        self.range_basis_t = np.ascontiguousarray(_range_basis(a).T)
        a_u, a_tau = a[:3], a[3:]
        self.a_u_t = np.ascontiguousarray(a_u.T)
        self.a_tau_t = np.ascontiguousarray(a_tau.T)
        self.torque_basis_t = np.ascontiguousarray(_range_basis(a_tau).T)

        # Inequality rows g . f <= b: tilt half-spaces, then the polytope, per healthy rotor.
        rows, upper, g_names = [], [], []
        for slot, i in enumerate(self.healthy):
            normals = list(alloc._face_normals[i]) + list(alloc.ball_normals)
            g_names += [(i, True, f"{name}[{i}]") for name in alloc._face_names[i]]
            g_names += [(i, False, f"thrust_max[{i}]")] * len(alloc.ball_normals)
            for normal in normals:
                row = np.zeros(3 * nh)
                row[3 * slot : 3 * slot + 3] = normal
                rows.append(row)
            upper += [0.0] * len(alloc._face_normals[i])
            upper += [alloc.ball_ratio * alloc.thrust_max[i]] * len(alloc.ball_normals)
        g = np.array(rows)
        g_upper = np.array(upper)
        bound_lo = np.tile([-_INF, -_INF, alloc.thrust_min], nh)
        bound_hi = np.full(3 * nh, _INF)
        bound_names = [
            (i, False, f"thrust_min[{i}]") if k == 2 else None
            for i in self.healthy
            for k in range(3)
        ]

        settings = {"primal_tol": 1e-10, "iter_limit": 2000}
        eye = np.eye(3 * nh)
        # (a) exact: min 1/2 ||f||^2 s.t. A_h f = w (Q^T A_h f = Q^T w if rank is lost).
        e_a = a if self.fast else self.range_basis_t @ a
        self.qp_exact = _Qp(eye, e_a, g, g_upper, bound_lo, bound_hi, settings,
                            bound_names, g_names)
        # (b) torque first: min 1/2 ||A_u f - u||^2 + eps/2 ||f||^2
        #     s.t. Q_tau^T (A_tau f - tau) = 0.
        h_b = a_u.T @ a_u + _EPS_REG * eye
        self.qp_torque = _Qp(h_b, self.torque_basis_t @ a_tau, g, g_upper, bound_lo, bound_hi,
                             settings, bound_names, g_names)
        # (c) weighted, inequality constraints only.
        h_c = a_tau.T @ a_tau + (a_u.T @ a_u + _EPS_REG * eye) / _TORQUE_WEIGHT
        self.qp_weighted = _Qp(h_c, None, g, g_upper, bound_lo, bound_hi, settings,
                               bound_names, g_names)
        # The same with the continuity term 1/2 (f - f_prev)^T M (f - f_prev) (used when the
        # previous answer is given; M changes every call): their own workspaces, so each
        # warm-starts from its own history.
        mu = alloc.continuity
        self.mu = mu
        self.h_a, self.h_b, self.h_c = eye, h_b, h_c
        e_b = self.torque_basis_t @ a_tau
        self.qp_exact_prox = _Qp(eye * (1 + mu), e_a, g, g_upper, bound_lo, bound_hi,
                                 settings, bound_names, g_names)
        self.qp_torque_prox = _Qp(h_b + mu * eye, e_b, g, g_upper, bound_lo, bound_hi,
                                  settings, bound_names, g_names)
        self.qp_weighted_prox = _Qp(h_c + (mu / _TORQUE_WEIGHT) * eye, None, g, g_upper,
                                    bound_lo, bound_hi, settings, bound_names, g_names)
        # Layer 3 (rate limits): per healthy rotor 5 rows that change every call (servo hi /
        # lo, push hi / lo, thrust lower bound) before its polytope rows; built on first use.
        self._rate_setup = (eye, e_a, e_b, h_b, h_c, bound_lo, bound_hi, settings, bound_names,
                            len(alloc.ball_normals), alloc.ball_normals)
        self.rate_qps: tuple[_Qp, _Qp, _Qp] | None = None
        # The lift floor (``lift_floor`` of the allocator, with ``up``): QPs (b) and (c) with one
        # more row, g . f >= L with g = A_u^T up, rewritten every call; built on first use.
        self._lift_setup = (h_b, e_b, h_c, g, g_upper, bound_lo, bound_hi, settings,
                            bound_names, g_names)
        self.lift_qps: tuple[_Qp, _Qp] | None = None
        self.zero_q = np.zeros(3 * nh)
        self.continuity: _Continuity | None = None  # the last continuity metric
        self.separator: np.ndarray | None = None  # the last saturated answer's normal
        self.metric_version = 0
        # Flat indices of the 3 x 3 diagonal blocks of a (3 nh x 3 nh) matrix, rotor by rotor.
        self.block_index = np.array(
            [(3 * s + r) * 3 * nh + 3 * s + c for s in range(nh) for r in range(3)
             for c in range(3)], dtype=int)

        self.cols_list = self.cols.tolist()
        # Demand -> QP data in one product: (b) [q; e] and (c) q.
        pick_u, pick_tau = np.eye(6)[:3], np.eye(6)[3:]
        self.torque_map = np.vstack([-self.a_u_t @ pick_u, self.torque_basis_t @ pick_tau])
        self.weighted_map = -(self.a_tau_t @ pick_tau + self.a_u_t @ pick_u / _TORQUE_WEIGHT)
        # Support function of the QPs' attainable torque set, h(d) = max d . A_tau f over the
        # limits, in fixed directions d: tau with d . tau > h(d) for some d is out of reach,
        # so QP (b) is skipped (speed only). Separable: a sum over rotors of a max over the
        # vertices of each rotor's QP set.
        directions = _sphere_directions(_TORQUE_DIRECTIONS)
        support = np.zeros(len(directions))
        for slot, i in enumerate(self.healthy):
            vertices = alloc._rotor_vertices(i)
            torque_i = a_tau[:, 3 * slot : 3 * slot + 3] @ vertices.T  # (3, vertices)
            support += (directions @ torque_i).max(axis=1)
        self.torque_dirs = directions @ pick_tau  # (M, 6): d . tau = torque_dirs @ w
        self.torque_support = support.tolist()
        # The same for whole wrenches, in any one direction d: h(d) = sum over rotors of the
        # max over the rotor's vertices v of (A_i v) . d; rows A_i v, grouped by rotor.
        # Padded to the same count per rotor (repeating a vertex) for one reshape.
        points = [(a[:, 3 * slot : 3 * slot + 3] @ alloc._rotor_vertices(i).T).T
                  for slot, i in enumerate(self.healthy)]
        count = max((len(p) for p in points), default=0)
        self.wrench_points = np.vstack(
            [np.vstack([p, np.repeat(p[:1], count - len(p), axis=0)]) for p in points]
        ) if points else np.zeros((0, 6))
        self.wrench_shape = (nh, count)
        # Body-frame thrust vectors R_i v of every rotor's QP-set vertices v, for the support
        # function of the attainable force in a direction (the largest lift along ``up``).
        self.force_points = np.ascontiguousarray(self.wrench_points[:, :3])

    def lift_workspaces(self) -> tuple[_Qp, _Qp]:
        """The two lift-floor workspaces, built on first use, each with the row g . f >= L
        first among the inequality rows (its coefficients and lower bound are written every
        call; H is passed every call): QP (b) (torque first), and the torque level alone,
        min 1/2 ||A_tau f - tau||^2 + delta/2 ||f||^2 (delta = _EPS_TORQUE_LEVEL)."""
        if self.lift_qps is None:
            (h_b, e_b, h_c, g, g_upper, bound_lo, bound_hi, settings, bound_names,
             g_names) = self._lift_setup
            row = self.a_u_t @ np.array([0.0, 0.0, 1.0])  # a placeholder, rewritten per call
            rows = np.vstack([row, g])
            upper = np.concatenate([[_INF], g_upper])
            names = [(self.healthy[0], False, "lift_floor"), *g_names]
            self.h_torque_level = (self.a_tau_t @ self.a_tau_t.T
                                   + _EPS_TORQUE_LEVEL * np.eye(3 * self.nh))
            self.lift_qps = (
                _Qp(h_b, e_b, rows, upper, bound_lo, bound_hi, settings, list(bound_names),
                    list(names)),
                _Qp(self.h_torque_level, None, rows, upper, bound_lo, bound_hi, settings,
                    list(bound_names), list(names)),
            )
        return self.lift_qps

    def lift_support(self, up: np.ndarray) -> float:
        """The largest lift (N) the QPs' limits allow along the unit vector ``up`` (body
        frame), whatever the torque: sum over the healthy rotors of the max over the rotor's
        vertices of up . R_i v."""
        values = self.force_points @ up
        values.shape = self.wrench_shape
        return float(values.max(axis=1).sum())

    def rate_workspaces(self) -> tuple[_Qp, _Qp, _Qp]:
        """The three layer-3 workspaces (exact, torque first, weighted), built on first use."""
        if self.rate_qps is None:
            (eye, e_a, e_b, h_b, h_c, bound_lo, bound_hi, settings, bound_names, k,
             normals) = self._rate_setup
            nh = self.nh
            rows, upper, names = [], [], []
            # Placeholder rate rows (the untilted cone, no lower thrust bound): overwritten.
            placeholder = ([0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0],
                           [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0])
            for slot, i in enumerate(self.healthy):
                for r, normal in enumerate(list(placeholder) + list(normals)):
                    row = np.zeros(3 * nh)
                    row[3 * slot : 3 * slot + 3] = normal
                    rows.append(row)
                    upper.append(0.0 if r < 4 else _INF if r == 4 else 1.0)
                    names.append((i, r < 4, ""))
            g, g_upper = np.array(rows), np.array(upper)
            self.rate_qps = tuple(
                _Qp(h, e, g, g_upper, bound_lo, bound_hi, settings, list(bound_names),
                    list(names))
                for h, e in ((eye, e_a), (h_b, e_b), (h_c, None))
            )
            stride = 5 + k
            for qp in self.rate_qps:
                ncol = 3 * nh
                rows_index, upper_index, ball_index = [], [], []
                for slot in range(nh):
                    r0 = qp.n_eq + slot * stride  # the rotor's first row in qp.rows
                    for r in range(5):
                        rows_index += [(r0 + r) * ncol + 3 * slot + c for c in range(3)]
                        upper_index.append(qp.g_start + slot * stride + r)
                    ball_index += [qp.g_start + slot * stride + 5 + r for r in range(k)]
                qp.rate_index = (np.array(rows_index), np.array(upper_index),
                                 np.array(ball_index), qp.names[: qp.g_start])
        return self.rate_qps


_FLOAT64 = np.dtype(np.float64)


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _sphere_directions(count: int) -> np.ndarray:
    """Nearly uniform unit vectors on the sphere (Fibonacci lattice), shape (count, 3)."""
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    r = np.sqrt(1 - z * z)
    phi = math.pi * (3 - math.sqrt(5)) * k
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _range_basis(a: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the column space of a, shape (rows, rank)."""
    u, s, _ = np.linalg.svd(a, full_matrices=False)
    rank = int(np.sum(s > s[0] * 1e-10)) if s.size and s[0] > 0 else 0
    return u[:, :rank]


class _Continuity:
    """The continuity term of one call: M (the metric, built at angles and thrusts ``at``),
    the QP matrices with it, and the linear term M f_prev."""

    __slots__ = ("at", "m", "h_a", "h_b", "h_c", "version", "lin")

    def __init__(self, at: list[tuple[float, float, float]], m: np.ndarray, h_a: np.ndarray,
                 h_b: np.ndarray, h_c: np.ndarray, version: int) -> None:
        self.at, self.m, self.h_a, self.h_b, self.h_c = at, m, h_a, h_b, h_c
        self.version = version
        self.lin = np.zeros(0)


class _Qp:
    """A DAQP workspace: min 1/2 x^T H x + q^T x s.t. lo <= x <= hi, E x = e, G x <= g.

    Set up once; each solve updates q and/or e and warm-starts from the last active set.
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
        bound_names: list[tuple[int, bool, str] | None],
        g_names: list[tuple[int, bool, str]],
    ) -> None:
        n_eq = 0 if e is None else e.shape[0]
        self.n_bounds = len(bound_lo)
        self.n_eq = n_eq
        self.eq = slice(self.n_bounds, self.n_bounds + n_eq)
        rows = g if e is None else np.vstack([e, g])
        self.rows = np.ascontiguousarray(rows, dtype=float)  # E and G (layer 3 edits G rows)
        self.g_start = self.n_bounds + n_eq  # index of the first G row among all constraints
        self.upper = np.concatenate([bound_hi, np.zeros(n_eq), g_upper])
        self.lower = np.concatenate([bound_lo, np.zeros(n_eq), np.full(len(g_upper), -_INF)])
        # Per constraint (bounds, equalities, rows): (rotor, is a tilt face, label) or None.
        self.names: list[tuple[int, bool, str] | None] = bound_names + [None] * n_eq + g_names
        sense = np.zeros(len(self.upper), dtype=np.int32)
        sense[self.eq] = 5  # equality
        self.h_version = 0  # the continuity metric its H holds (layer 2's prox workspaces)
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
    ) -> tuple[list[float], np.ndarray, _Qp, float] | None:
        """Update q and/or e (and H if given), solve. Returns the minimiser x (a list), the
        multipliers, this workspace and the optimal cost; None if DAQP finds no solution
        (infeasible or failed)."""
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

    def solve_all(
        self, q: np.ndarray, e: np.ndarray | None, h: np.ndarray
    ) -> tuple[list[float], np.ndarray, _Qp, float] | None:
        """Like ``solve``, after ``rows``, ``upper`` and ``lower`` were edited in place:
        every datum updated at once."""
        if e is not None:
            self.upper[self.eq] = e
            self.lower[self.eq] = e
        self.model.update(H=h, f=q, A=self.rows, bupper=self.upper, blower=self.lower)
        return self._run()

    def _run(self) -> tuple[list[float], np.ndarray, _Qp, float] | None:
        x, fval, exitflag, info = self.model.solve()
        if exitflag != 1:
            return None
        xl = x.tolist()
        if not math.isfinite(sum(xl)):
            return None
        return xl, info["lam"], self, fval


# --------------------------------------------------------------------------------------------
# The allocator


class Allocator:
    """Wrench -> tilt angles and rotor speeds for a tiltquad (module docstring for the math).

    Built once from the compiled model; every number (A, T_max, k_f, joint ranges) comes from
    ``tiltquad.model.rotor_geometry`` / ``wrench_map``. The pseudo-inverse and the QP workspaces
    of the default set of healthy rotors are precomputed; other sets (``failed=`` of
    :meth:`allocate`) are built on first use and cached.

    Args:
        model_or_geometry: a compiled tiltquad ``MjModel`` or its ``RotorGeometry``.
        tilt_margin: angle kept clear of every hinge limit (and of +-pi/2), rad, >= 0.
        thrust_min: minimum thrust of a healthy rotor, N (imposed as f_z >= thrust_min).
        failed: rotors (0-based indices) failed by default: thrust 0, angles held.
        ball_facets: facets K of the polytope inside each thrust ball (19, 37, 61 or 87): more
            facets, less attainable set lost (rho closer to 1), slightly slower QPs.
        tolerance: largest residual component of a feasible answer, N and N m.
        hold_thrust: below this thrust (N) a rotor's angles are undefined and held.
        continuity: mu >= 0, the weight of the continuity term of the QPs when the previous
            answer is given (module docstring; relative to the unit weight of the squared
            force error, N^2; 0: off, the answers of independent calls).
        servo_rate: slew-rate limit of both hinges of every rotor, rad/s (None: none). A
            hobby servo: 0.1 s per 60 deg, about 10 rad/s.
        thrust_rate: rate limit of each rotor's thrust, N/s (None: none). Consistent with the
            model's 30 ms first-order rotor lag: T_max / 0.03 s = 667 N/s.
        dt: the period between consecutive calls, s (the control period: 1 ms in
            ``tiltquad.sim``), for the rate limits.
        lift_floor: L_f, N (None: off, the default). With ``up`` given to
            :meth:`allocate`, a saturated answer keeps at least min(demanded lift, L_f, the
            largest attainable lift) of force along ``up`` before the torque is met (module
            docstring, "lift floor"). The vehicle's weight m g, or a little more, keeps it in
            the air when the demand is out of reach; feasible demands are unaffected.

    Raises:
        TypeError: ``model_or_geometry`` is neither a ``mujoco.MjModel`` nor a
            ``RotorGeometry`` (a path: load it with `tiltquad.model.load_model`).
        ValueError: a negative or non-finite ``tilt_margin``, one that leaves no tilt range, a
            ``thrust_min`` outside [0, rho T_max), an unknown rotor index in ``failed``, an
            unknown ``ball_facets``, a non-positive ``tolerance`` / negative ``hold_thrust``, a
            negative or non-finite ``continuity``, a non-positive or non-finite rate or
            ``dt``, a ``lift_floor`` that is not None or a positive finite number. The
            message names the value.
    """

    def __init__(
        self,
        model_or_geometry: mujoco.MjModel | RotorGeometry,
        *,
        tilt_margin: float = DEFAULT_TILT_MARGIN,
        thrust_min: float = 0.0,
        failed: Iterable[int] = (),
        ball_facets: int = 61,
        tolerance: float = 1e-6,
        hold_thrust: float = 1e-9,
        continuity: float = 1.0,
        servo_rate: float | None = None,
        thrust_rate: float | None = None,
        dt: float = 1e-3,
        lift_floor: float | None = None,
    ) -> None:
        if not isinstance(model_or_geometry, (mujoco.MjModel, RotorGeometry)):
            raise TypeError(
                "model_or_geometry must be a mujoco.MjModel or a RotorGeometry, got "
                f"{type(model_or_geometry).__name__} {model_or_geometry!r}; load an MJCF file "
                "with tiltquad.model.load_model(path)"
            )
        geometry = (
            model_or_geometry
            if isinstance(model_or_geometry, RotorGeometry)
            else rotor_geometry(model_or_geometry)
        )
        self.geometry: RotorGeometry = geometry
        """The rotor geometry every number comes from."""
        self.n_rotors: int = geometry.n_rotors
        """Number of rotors n."""
        self.wrench_matrix: np.ndarray = wrench_map(geometry)
        """A, shape (6, 3n): [u; tau_b] = A f."""
        self.wrench_matrix.setflags(write=False)
        self._pinv_full = np.linalg.pinv(self.wrench_matrix)
        self.thrust_max: np.ndarray = geometry.thrust_max
        """T_max, shape (n,), N."""
        self.kf: float = geometry.kf

        if not (_is_real(tilt_margin) and math.isfinite(tilt_margin)):
            raise ValueError(f"tilt_margin must be a finite number of radians, got {tilt_margin!r}")
        if tilt_margin < 0:
            raise ValueError(f"tilt_margin must be >= 0 rad, got {tilt_margin!r}")
        self.tilt_margin = float(tilt_margin)
        half_pi = math.pi / 2
        servo_lim = np.clip(geometry.servo_range, -half_pi, half_pi) + [tilt_margin, -tilt_margin]
        push_lim = np.clip(geometry.push_range, -half_pi, half_pi) + [tilt_margin, -tilt_margin]
        for name, lim in (("servo", servo_lim), ("push", push_lim)):
            bad = np.flatnonzero((lim[:, 0] > 0) | (lim[:, 1] < 0))
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"tilt_margin {tilt_margin!r} rad leaves rotor {i} no {name} range around 0 "
                    f"(joint range {getattr(geometry, name + '_range')[i].tolist()} rad)"
                )
        self.servo_limits: np.ndarray = servo_lim
        """Effective servo range per rotor [lo, hi] (joint range in [-pi/2, pi/2], less the
        margin), shape (n, 2), rad."""
        self.push_limits: np.ndarray = push_lim
        """Effective push range per rotor, shape (n, 2), rad."""
        self._face_normals, self._face_names = self._tilt_faces()

        self.ball_normals, self.ball_ratio = ball_polytope(ball_facets)
        """Polytope facet normals (K, 3) and rho: the QPs' thrust set is inside the ball and
        contains rho times it."""

        if not (_is_real(thrust_min) and math.isfinite(thrust_min)):
            raise ValueError(f"thrust_min must be a finite number of newtons, got {thrust_min!r}")
        if not 0 <= thrust_min < self.ball_ratio * float(self.thrust_max.min()):
            raise ValueError(
                f"thrust_min must be in [0, {self.ball_ratio * self.thrust_max.min():.4g}) N "
                f"(rho T_max), got {thrust_min!r}"
            )
        self.thrust_min = float(thrust_min)
        if not (_is_real(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be a positive number, got {tolerance!r}")
        self.tolerance = float(tolerance)
        if not (_is_real(hold_thrust) and hold_thrust >= 0):
            raise ValueError(f"hold_thrust must be >= 0 N, got {hold_thrust!r}")
        self.hold_thrust = float(hold_thrust)
        if not (_is_real(continuity) and math.isfinite(continuity) and continuity >= 0):
            raise ValueError(f"continuity must be a finite number >= 0, got {continuity!r}")
        self.continuity = float(continuity)
        for name, value in (("servo_rate", servo_rate), ("thrust_rate", thrust_rate)):
            if value is not None and not (_is_real(value) and value > 0 and value < math.inf):
                raise ValueError(f"{name} must be None or a positive finite number, "
                                 f"got {value!r}")
        if not (_is_real(dt) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if lift_floor is not None and not (
                _is_real(lift_floor) and 0 < lift_floor < math.inf):
            raise ValueError(f"lift_floor must be None or a positive finite number of newtons, "
                             f"got {lift_floor!r}")
        self.lift_floor = None if lift_floor is None else float(lift_floor)
        """L_f, N, or None (module docstring, "lift floor")."""
        self.servo_rate = None if servo_rate is None else float(servo_rate)
        self.thrust_rate = None if thrust_rate is None else float(thrust_rate)
        self.dt = float(dt)
        self._rate = servo_rate is not None or thrust_rate is not None
        # Per-period steps, less 1e-9 relative so that round-off never takes a command past them.
        self._servo_step = (math.inf if servo_rate is None
                            else self.servo_rate * self.dt * (1 - _RATE_SHRINK))
        self._thrust_step = (math.inf if thrust_rate is None
                             else self.thrust_rate * self.dt * (1 - _RATE_SHRINK))
        # The fast path's answer is taken only if no angle moves further than this from the
        # previous answer's (nor beyond the rate limits); else the QPs (continuity) answer.
        self._step_check = self.continuity > 0.0 or self._rate
        self._accept_angle = min(_ACCEPT_ANGLE if self.continuity > 0.0 else math.inf,
                                 self._servo_step)
        self._accept_thrust = self._thrust_step
        self._continuity_scale = [float(t) for t in self.thrust_max]
        self._continuity_floor = [0.05 * float(t) for t in self.thrust_max]
        self._soft_hold = [1e-3 * float(t) for t in self.thrust_max]
        # Layer 3 constraint labels per rotor: (rotor, is a tilt face, label).
        self._rate_labels = [
            tuple((i, name[0] in "sp", f"{name}[{i}]")
                  for name in ("servo_rate", "servo_hi", "servo_lo", "push_rate", "push_hi",
                               "push_lo", "thrust_rate", "thrust_max"))
            for i in range(self.n_rotors)
        ]

        # Scalars for the hot path.
        self._tmax = [float(t) for t in self.thrust_max]
        self._servo_lim = [(float(lo), float(hi)) for lo, hi in servo_lim]
        self._push_lim = [(float(lo), float(hi)) for lo, hi in push_lim]
        self._demand_cap = _DEMAND_CAP * float(self.thrust_max.sum())
        self._tmax_sum = float(self.thrust_max.sum())

        self._faces_py = [[tuple(map(float, g)) for g in normals] for normals in self._face_normals]
        self._inv_kf = 1.0 / self.kf
        self._inv_tmax = [1.0 / t for t in self._tmax]
        self._idle_thrust = [1e-6 * t for t in self._tmax]  # N: tilt faces of a rotor below
        self._achieved_residual = np.block(
            [[self.wrench_matrix, np.zeros((6, 6))], [self.wrench_matrix, -np.eye(6)]]
        )
        self._zeros = np.zeros(self.n_rotors)
        self._zeros.setflags(write=False)
        self._problems: dict[frozenset[int], _Problem] = {}
        self.failed: tuple[int, ...] = tuple(sorted(self._check_failed(failed)))
        """Rotors failed by default."""
        self._default = self._problem(frozenset(self.failed))

    # ---------------------------------------------------------------------------------------

    def _tilt_faces(self) -> tuple[list[np.ndarray], list[list[str]]]:
        """Per rotor, unit normals g with g . f <= 0 for the tilt limits that are not the
        hemisphere itself (a limit at +-pi/2 is z >= 0)."""
        normals, names = [], []
        for i in range(self.n_rotors):
            a_lo, a_hi = self.servo_limits[i]
            b_lo, b_hi = self.push_limits[i]
            rows, labels = [], []
            candidates = [
                (a_hi, [0.0, -math.cos(a_hi), -math.sin(a_hi)], "servo_hi"),
                (-a_lo, [0.0, math.cos(a_lo), math.sin(a_lo)], "servo_lo"),
                (b_hi, [math.cos(b_hi), 0.0, -math.sin(b_hi)], "push_hi"),
                (-b_lo, [-math.cos(b_lo), 0.0, math.sin(b_lo)], "push_lo"),
            ]
            for limit, row, label in candidates:
                if limit < math.pi / 2 - 1e-12:
                    rows.append(row)
                    labels.append(label)
            normals.append(np.array(rows).reshape(-1, 3))
            names.append(labels)
        return normals, names

    def _rotor_vertices(self, i: int) -> np.ndarray:
        """Vertices of rotor i's QP set (polytope, tilt half-spaces, f_z >= T_min), (V, 3), N."""
        halfspaces = [[*g, 0.0] for g in self._face_normals[i]]
        halfspaces += [[*g, -self.ball_ratio * self.thrust_max[i]] for g in self.ball_normals]
        halfspaces.append([0.0, 0.0, -1.0, self.thrust_min])
        height = 0.5 * (self.thrust_min + self.ball_ratio * self.thrust_max[i])
        inside = np.array([0.0, 0.0, height])
        return HalfspaceIntersection(np.array(halfspaces), inside).intersections

    def _check_failed(self, failed: Iterable[int]) -> frozenset[int]:
        out = set()
        for i in failed:
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                raise ValueError(f"failed rotor index must be an int, got {i!r}")
            if not 0 <= i < self.n_rotors:
                raise ValueError(
                    f"failed rotor index {i!r} out of range: rotors are 0..{self.n_rotors - 1}"
                )
            out.add(int(i))
        return frozenset(out)

    def _problem(self, failed: frozenset[int]) -> _Problem:
        problem = self._problems.get(failed)
        if problem is None:
            problem = self._problems[failed] = _Problem(self, failed)
        return problem

    def attainable_rank(self, failed: Iterable[int] = ()) -> int:
        """Rank of the wrench map of the healthy rotors (6: the wrench set is 6-D)."""
        return self._problem(self._check_failed(failed)).rank

    # ---------------------------------------------------------------------------------------

    def allocate(
        self,
        wrench: Sequence[float] | np.ndarray,
        previous: Allocation | None = None,
        failed: Iterable[int] | None = None,
        *,
        up: Sequence[float] | np.ndarray | None = None,
    ) -> Allocation:
        """Allocate a body wrench to tilt angles and rotor speeds.

        Args:
            wrench: w = [u; tau_b], shape (6,): body force (N) and body torque about the core
                origin = centre of mass (N m), core body frame.
            previous: the previous answer (as in flight, one period dt before): its angles
                are held where the new ones are undefined (thrust ~ 0, or along the arm), the
                QPs keep close to it (continuity) and the rate limits are about it. None:
                an independent call, zero angles held, no rate limits.
            failed: rotors (0-based) failed for this call; None uses the allocator's default.
            up: the world's up axis (z, against gravity) in the body frame, R^T e_z = R_E2B e_z
                (any nonzero length; normalised), shape (3,). Only with ``lift_floor`` set:
                then a saturated answer keeps the lift floor (module docstring). None (the
                default), or without ``lift_floor``: the answer does not depend on it.

        Returns:
            An :class:`Allocation`; its commands are always finite and within limits.

        Raises:
            TypeError: the wrench is complex (its imaginary part would be dropped).
            ValueError: the wrench is not 6 numbers, or a component is NaN or infinite (the
                message names it), or ``failed`` names an unknown rotor, or ``up`` is not 3
                finite numbers with a nonzero norm.
        """
        if type(wrench) is np.ndarray and wrench.dtype is _FLOAT64:
            w = wrench.copy()  # the hot path (faster than np.array(wrench, dtype=float))
        else:
            raw = np.asarray(wrench)  # a list of complex numbers becomes a complex array
            if raw.dtype.kind == "c":
                raise TypeError(f"wrench must be real (N, N m), got complex {raw.tolist()}")
            w = np.array(raw, dtype=float)
        if w.shape != (6,):
            raise ValueError(f"wrench must have shape (6,) = [u; tau_b], got shape {w.shape}")
        wl = w.tolist()
        if not math.isfinite(sum(wl)):  # a NaN or inf makes the sum non-finite
            for k, value in enumerate(wl):
                if not math.isfinite(value):
                    raise ValueError(
                        f"wrench component {k} ({WRENCH_COMPONENTS[k]}) is {value}: not finite"
                    )
        lift = None if up is None else self._check_up(up)
        if failed is None:
            problem = self._default
        else:
            key = failed if isinstance(failed, frozenset) else frozenset(failed)
            problem = self._problems.get(key)
            if problem is None:
                problem = self._problem(self._check_failed(key))
        if previous is not None:
            hold_servo, hold_push = previous.servo, previous.push
        else:
            hold_servo = hold_push = self._zeros

        cap = self._demand_cap
        if not problem.fast or max(wl) > cap or min(wl) < -cap:
            if problem.nh == 0:
                return self._finish(w, [0.0] * (3 * self.n_rotors), problem, hold_servo,
                                    hold_push, "pinv", "")
            return self._qp(w, wl, problem, hold_servo, hold_push, previous=previous,
                            lift=lift)

        # Layer 1: pseudo-inverse, accepted inside the exact limits (one compiled call).
        n, nf = self.n_rotors, problem.n_f
        big = np.empty(problem.fast_matrix.shape[0])
        out = np.empty(4 * n)
        step_check = previous is not None and self._step_check
        code, value = _kernels.alloc_pinv(
            w, problem.fast_matrix, problem.fast_rotor_array, nf, hold_servo, hold_push,
            self.hold_thrust, self.thrust_min, self._inv_kf, step_check, self._accept_angle,
            self._accept_thrust, previous.thrust if step_check else self._zeros, big, out)
        if code == 1:  # a limit broken by `value` (/ T_max): the QPs
            return self._qp(w, wl, problem, hold_servo, hold_push, big.tolist(), value,
                            previous, lift)
        if code == 2:  # an angle to hold: the general path
            return self._finish(w, big[:nf].tolist(), problem, hold_servo, hold_push, "pinv",
                                "")
        margin = value
        if code == 3:  # far from the previous answer (continuity, rate limits): the QPs
            answer = self._qp(w, wl, problem, hold_servo, hold_push, big.tolist(), 0.0,
                              previous, lift)
            if answer.feasible or self._rate:
                return answer
            # Inside the exact balls but not the QPs' polytopes: the verdict is the
            # pseudo-inverse's (feasible), and so is the answer.
        if problem.failed:
            servo, push = out[2 * n:3 * n].tolist(), out[3 * n:].tolist()
            self._clip_held(servo, push, problem.failed)
            out[2 * n:3 * n], out[3 * n:] = servo, push
        # At full rank A A^+ = I: the residual is round-off, the answer feasible.
        return _pinv_answer(problem, margin, w, big, out)

    def _check_up(self, up: Sequence[float] | np.ndarray) -> np.ndarray | None:
        """``up`` as a unit array (3,), or None when there is no lift floor to use it for."""
        try:
            x, y, z = (float(v) for v in up)
        except (TypeError, ValueError):
            raise ValueError(f"up must be 3 numbers (the world's z axis in the body frame), "
                             f"got {up!r}") from None
        norm = math.hypot(x, y, z)
        if not (math.isfinite(norm) and norm > 0.0):
            raise ValueError(f"up must be 3 finite numbers with a nonzero norm, got {up!r}")
        if self.lift_floor is None:
            return None
        return np.array([x / norm, y / norm, z / norm])

    def _clip_held(self, servo: list[float], push: list[float], rotors: Iterable[int]) -> None:
        for i in rotors:
            slo, shi = self._servo_lim[i]
            plo, phi = self._push_lim[i]
            servo[i] = min(max(servo[i], slo), shi)
            push[i] = min(max(push[i], plo), phi)

    def _qp(
        self,
        w: np.ndarray,
        wl: list[float],
        problem: _Problem,
        hold_servo: np.ndarray,
        hold_push: np.ndarray,
        bl: list[float] | None = None,
        violation: float = 0.0,
        previous: Allocation | None = None,
        lift: np.ndarray | None = None,
    ) -> Allocation:
        """Layer 2: QPs (a) exact, (b) torque first, (c) weighted (module docstring), with
        the continuity term when ``previous`` is given, and the lift floor when ``lift`` (the
        unit up axis, body frame) is given; then layer 3 (rate limits) if set.

        The answer is: (a)'s if the demand is feasible, else (b)'s if the torque is attainable,
        else (c)'s. Only the order of trying differs: a pseudo-inverse that breaks its limits by
        more than ``_ORDER_VIOLATION`` (of T_max) is most likely infeasible, so (b) goes first
        and (a) follows only if (b) nearly meets the force too; and (b) is skipped when the
        torque is outside the support-function bound of the attainable torques.
        ``violation``: a lower bound of the pseudo-inverse's largest violation / T_max.
        """
        wq = w
        peak = max(map(abs, wl))
        if peak > self._demand_cap:
            wq = w * (self._demand_cap / peak)
        if previous is None:  # the hot path: no continuity term, no rate limits
            answer, step = self._layer2_plain(wq, wl, w, peak, problem, violation)
            if answer is None:  # every QP failed (not expected): the clipped pinv answer
                fl = bl[: problem.n_f] if bl is not None else [0.0] * (3 * self.n_rotors)
                return self._finish(w, fl, problem, hold_servo, hold_push, "qp", "fallback")
            if lift is not None and step != "exact":
                answer, step = self._lift_floor(answer, step, wq, problem, lift, None)
            names = answer[2].names
            return self._finish(
                w, answer[0] if not problem.failed else self._full_f(answer[0], problem),
                problem, hold_servo, hold_push, "qp", step,
                [names[k] for k in np.flatnonzero(answer[1]).tolist()])
        cont = None
        if problem.mu > 0.0:
            cont = self._continuity(previous, problem)
            answer, step = self._layer2(wq, wl, w, peak, problem, violation, cont,
                                        separated=self._separated(wq, peak, previous, problem))
            if answer is not None and step != "exact":
                self._remember_normal(answer, step, wq, problem)
        else:
            answer, step = self._layer2_plain(wq, wl, w, peak, problem, violation)
        if lift is not None and answer is not None and step != "exact":
            answer, step = self._lift_floor(answer, step, wq, problem, lift, cont)
        # Continuity: nearly idle rotors of a saturated answer keep their previous angles
        # (never in an exact answer, whose verdict it could change).
        soft = cont is not None and step != "exact"
        if answer is None:  # every QP failed (not expected): the clipped pseudo-inverse answer
            fl = bl[: problem.n_f] if bl is not None else [0.0] * (3 * self.n_rotors)
            step, rows = "fallback", None
        else:
            fl = answer[0] if not problem.failed else self._full_f(answer[0], problem)
            names = answer[2].names
            rows = [names[k] for k in np.flatnonzero(answer[1]).tolist()]
        if self._rate and problem.nh:
            rated = self._rate_step(w, wq, wl, peak, problem, previous, fl, step, cont, soft)
            if rated is not None:
                return rated
        return self._finish(w, fl, problem, hold_servo, hold_push, "qp", step, rows, soft)

    def _lift_floor(
        self,
        answer: tuple[list[float], np.ndarray, _Qp, float],
        step: str,
        wq: np.ndarray,
        problem: _Problem,
        up: np.ndarray,
        cont: _Continuity | None,
    ) -> tuple[tuple[list[float], np.ndarray, _Qp, float], str]:
        """The lift floor on a saturated layer-2 answer (step ``torque_first`` or
        ``weighted``), with g = A_u^T up and L = min(up . u, lift_floor, the largest lift the
        limits allow). A ``torque_first`` answer stands if g . f >= L (it is then also the
        optimum with the row g . f >= L added); else QP (b) with that row. If that is
        infeasible, or the torque was out of reach anyway (``weighted``), the torque level
        alone with the row, then QP (b) with the torque it reached: an exact lexicographic
        order (floor, torque, force) in place of (c)'s weighting. The same force objective
        (and continuity term) as layer 2's."""
        g = problem.a_u_t @ up
        top = problem.lift_support(up) - 1e-6 * self._tmax_sum
        target = min(float(wq[:3] @ up), self.lift_floor, top)
        if step == "torque_first" and (
                float(g @ np.array(answer[0])) >= target - 1e-9 * (1.0 + abs(target))):
            return answer, step
        qp_b, qp_t = problem.lift_workspaces()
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
        tau = problem.a[3:] @ np.array(least[0])
        floored = qp_b.solve_all(q_b, problem.torque_basis_t @ tau, h_b)
        return (floored if floored is not None else least), "weighted"

    @staticmethod
    def _full_f(xl: list[float], problem: _Problem) -> list[float]:
        """The QP variables (healthy rotors) as 3n thrust-vector components."""
        if not problem.failed:
            return xl
        fl = [0.0] * problem.n_f
        for k, c in enumerate(problem.cols_list):
            fl[c] = xl[k]
        return fl

    @staticmethod
    def _active_rows(
        answer: tuple[list[float], np.ndarray, _Qp, float],
    ) -> list[tuple[int, bool, str] | None]:
        """The labels of the constraints with nonzero multipliers."""
        names = answer[2].names
        return [names[k] for k in np.flatnonzero(answer[1]).tolist()]

    def _layer2_plain(
        self, wq: np.ndarray, wl: list[float], w: np.ndarray, peak: float, problem: _Problem,
        violation: float,
    ) -> tuple[tuple[list[float], np.ndarray, _Qp, float] | None, str]:
        """``_layer2`` without the continuity term (no previous answer): the hot path."""
        exact_first = violation < _ORDER_VIOLATION
        answer, step = None, "exact"
        if exact_first:
            answer = self._solve_exact(wq, problem)
        if answer is None:
            step = "weighted"
            reach = (problem.torque_dirs @ wq).tolist()
            if max(map(operator.sub, reach, problem.torque_support)) <= 1e-9 * peak:
                qb = problem.torque_map @ wq
                nx = 3 * problem.nh
                answer = problem.qp_torque.solve(qb[:nx], qb[nx:])
                step = "torque_first"
            if answer is None:
                answer = problem.qp_weighted.solve(problem.weighted_map @ wq, None)
                step = "weighted"
            elif not exact_first:
                # ||A_u x - u||^2 = 2 fval + ||u||^2 - eps ||x||^2 (fval of QP (b)).
                xl, fval = answer[0], answer[3]
                u2 = wl[0] * wl[0] + wl[1] * wl[1] + wl[2] * wl[2] if wq is w else float(
                    wq[:3] @ wq[:3])
                err2 = 2.0 * fval + u2 - _EPS_REG * sum(v * v for v in xl)
                if err2 <= _NEAR_FEASIBLE * _NEAR_FEASIBLE:
                    exact = self._solve_exact(wq, problem)
                    if exact is not None:
                        answer, step = exact, "exact"
        return answer, step

    def _solve_exact(
        self, wq: np.ndarray, problem: _Problem
    ) -> tuple[list[float], np.ndarray, _Qp, float] | None:
        """QP (a) without the continuity term; None if the demand is infeasible (or, at lost
        rank, outside the range)."""
        answer = problem.qp_exact.solve(None, wq if problem.fast else problem.range_basis_t @ wq)
        if answer is None:
            return None
        if not problem.fast and np.abs(problem.a @ np.array(answer[0]) - wq).max() > self.tolerance:
            return None
        return answer

    def _layer2(
        self,
        wq: np.ndarray,
        wl: list[float],
        w: np.ndarray,
        peak: float,
        problem: _Problem,
        violation: float,
        cont: _Continuity | None,
        qps: tuple[_Qp, _Qp, _Qp] | None = None,
        start: str = "",
        separated: bool = False,
    ) -> tuple[tuple[list[float], np.ndarray, _Qp, float] | None, str]:
        """The QP answer of layer 2 with the continuity term (or, with ``qps`` = the rate
        workspaces, of layer 3) and its step. ``cont``: the continuity term
        (``_continuity``), or None (layer 3 without it). ``start``: the step
        to begin with (layer 3: the step layer 2 ended at; the steps before it are known to
        be infeasible). ``separated``: the demand is known to be out of (a)'s reach."""
        nx = 3 * problem.nh
        if cont is not None:
            lin = cont.lin
            q_a = -lin
        else:
            lin = q_a = None
        if qps is None:
            if cont is None:
                qp_a, qp_b, qp_c = problem.qp_exact, problem.qp_torque, problem.qp_weighted
            else:
                qp_a, qp_b, qp_c = (problem.qp_exact_prox, problem.qp_torque_prox,
                                    problem.qp_weighted_prox)
        else:
            qp_a, qp_b, qp_c = qps
        if cont is None:  # the rate workspaces always take H (one update with A)
            h_a, h_b, h_c = ((None, None, None) if qps is None
                             else (problem.h_a, problem.h_b, problem.h_c))
        else:
            h_a, h_b, h_c = cont.h_a, cont.h_b, cont.h_c
        e_a = wq if problem.fast else problem.range_basis_t @ wq
        if qps is None and cont is None:
            def run(qp: _Qp, q: np.ndarray | None, e: np.ndarray | None,
                    h: np.ndarray | None) -> tuple[list[float], np.ndarray, _Qp, float] | None:
                return qp.solve(q, e, h)
        elif qps is None:
            version = cont.version

            def run(qp: _Qp, q: np.ndarray | None, e: np.ndarray | None,
                    h: np.ndarray | None) -> tuple[list[float], np.ndarray, _Qp, float] | None:
                # H only when the metric changed since this workspace's last solve.
                if qp.h_version == version:
                    return qp.solve(q, e, None)
                qp.h_version = version
                return qp.solve(q, e, h)
        else:
            write_rate_rows = self._write_rate_rows

            def run(qp: _Qp, q: np.ndarray | None, e: np.ndarray | None,
                    h: np.ndarray | None) -> tuple[list[float], np.ndarray, _Qp, float] | None:
                write_rate_rows(qp, problem)
                return qp.solve_all(q if q is not None else problem.zero_q, e, h)

        def solve_exact() -> tuple[list[float], np.ndarray, _Qp, float] | None:
            answer = run(qp_a, q_a, e_a, h_a)
            if answer is None:
                return None
            if not problem.fast and (np.abs(problem.a @ np.array(answer[0]) - wq).max()
                                     > self.tolerance):
                return None
            return answer

        exact_first = violation < _ORDER_VIOLATION and not separated
        answer, step = None, "exact"
        if separated and not start:
            start = "torque_first"
        if start in ("", "exact") and exact_first:
            answer = solve_exact()
        if answer is None:
            step = "weighted"
            reach = (problem.torque_dirs @ wq).tolist()
            if start != "weighted" and (
                max(map(operator.sub, reach, problem.torque_support)) <= 1e-9 * peak
            ):
                qb = problem.torque_map @ wq
                if cont is None:
                    answer = run(qp_b, qb[:nx], qb[nx:], h_b)
                elif exact_first or start == "torque_first":
                    answer = run(qp_b, qb[:nx] - lin, qb[nx:], h_b)
                else:
                    # With the continuity term (b)'s force error is not the least one, so it
                    # cannot rule (a) out: (b) without it decides whether (a) is tried.
                    plain = (problem.qp_torque.solve(qb[:nx], qb[nx:]) if qps is None else
                             run(qp_b, qb[:nx], qb[nx:], problem.h_b))
                    if plain is not None and self._force_error2(plain, wl, wq, w) <= (
                            _NEAR_FEASIBLE * _NEAR_FEASIBLE):
                        answer = solve_exact()
                        if answer is not None:
                            return answer, "exact"
                    answer = run(qp_b, qb[:nx] - lin, qb[nx:], h_b) if plain is not None else None
                step = "torque_first"
            if answer is None:
                q_c = problem.weighted_map @ wq
                if cont is not None:
                    q_c = q_c - lin / _TORQUE_WEIGHT
                answer = run(qp_c, q_c, None, h_c)
                step = "weighted"
            elif not exact_first and start != "torque_first" and cont is None:
                if self._force_error2(answer, wl, wq, w) <= _NEAR_FEASIBLE * _NEAR_FEASIBLE:
                    exact = solve_exact()
                    if exact is not None:
                        answer, step = exact, "exact"
        return answer, step

    def _separated(self, wq: np.ndarray, peak: float, previous: Allocation,
                   problem: _Problem) -> bool:
        """True if wq is certainly outside the QPs' attainable wrench set: beyond its
        support h(d) in the direction d normal to that set at the last saturated QP answer
        (from its KKT conditions, ``_remember_normal``), which along a saturated trajectory
        nearly always separates. Saves (a) and the plain (b) of the continuity path in
        saturation (speed only: a False never changes an answer, a True is a certificate)."""
        d = problem.separator
        if d is None or previous.feasible:
            return False
        values = problem.wrench_points @ d
        values.shape = problem.wrench_shape
        support = float(values.max(axis=1).sum())
        return float(wq @ d) > support + 1e-9 * (1.0 + peak)

    @staticmethod
    def _remember_normal(answer: tuple[list[float], np.ndarray, _Qp, float], step: str,
                         wq: np.ndarray, problem: _Problem) -> None:
        """Store d, a normal of the QPs' attainable wrench set at a saturated answer x, for
        ``_separated``: from the KKT conditions, A^T d is in the normal cone of the limits at
        x, with d = [u - A_u x; -Q_tau lambda_eq] for QP (b) (lambda_eq: the multipliers of
        Q_tau^T A_tau f = Q_tau^T tau) and d = [(u - A_u x) / W; tau - A_tau x] for (c)."""
        x = np.array(answer[0])
        if step == "torque_first":
            lam = answer[1][answer[2].eq]
            d = np.concatenate([wq[:3] - problem.a[:3] @ x, -(problem.torque_basis_t.T @ lam)])
        else:
            d = wq - problem.a @ x
            d[:3] *= 1.0 / _TORQUE_WEIGHT
        norm = math.sqrt(float(d @ d))
        problem.separator = d / norm if norm > 0.0 and math.isfinite(norm) else None

    @staticmethod
    def _force_error2(
        answer: tuple[list[float], np.ndarray, _Qp, float], wl: list[float], wq: np.ndarray,
        w: np.ndarray,
    ) -> float:
        """||A_u x - u||^2 of a QP (b) answer without the continuity term, from its optimal
        cost: 2 fval + ||u||^2 - eps ||x||^2."""
        xl, fval = answer[0], answer[3]
        u2 = wl[0] * wl[0] + wl[1] * wl[1] + wl[2] * wl[2] if wq is w else float(wq[:3] @ wq[:3])
        return 2.0 * fval + u2 - _EPS_REG * sum(v * v for v in xl)

    def _rate_step(
        self,
        w: np.ndarray,
        wq: np.ndarray,
        wl: list[float],
        peak: float,
        problem: _Problem,
        previous: Allocation,
        fl: list[float],
        step: str,
        cont: _Continuity | None,
        soft: bool,
    ) -> Allocation | None:
        """Layer 3. None if layer 2's thrust vectors ``fl`` are within the rate limits of
        ``previous`` for every healthy rotor; else the same lexicographic QPs over the set each
        rotor can reach in one period dt (module docstring), the commands clipped to the rate
        boxes."""
        d_angle, d_thrust = self._servo_step, self._thrust_step
        rate_servo = d_angle < math.inf
        rho = self.ball_ratio
        tmin, hold, soft_hold = self.thrust_min, self.hold_thrust, self._soft_hold
        prev_a, prev_b = previous.servo.tolist(), previous.push.tolist()
        prev_t = previous.thrust.tolist()
        sin, cos, atan2, hypot = math.sin, math.cos, math.atan2, math.hypot
        edge = math.pi / 2 - 1e-12
        boxes, inside = [], True
        values, uppers, ball_uppers, labels = [], [], [], []
        k = len(self.ball_normals)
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
            # Layer 2's commands for this rotor (as _finish makes them, before clipping).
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
            uppers += (0.0 if ahi < edge else _INF, 0.0 if alo > -edge else _INF,
                       0.0 if bhi < edge else _INF, 0.0 if blo > -edge else _INF,
                       -min(t0 - d_thrust, 0.9 * rho * thi) if t0 > d_thrust else _INF)
            ball_uppers.append(rho * thi)
            names = self._rate_labels[i]
            labels += (names[0] if a0 + d_angle < shi else names[1],
                       names[0] if a0 - d_angle > slo else names[2],
                       names[3] if b0 + d_angle < phi else names[4],
                       names[3] if b0 - d_angle > plo else names[5],
                       names[6])
            labels += [names[6] if t0 + d_thrust < tmax else names[7]] * k
        if inside:
            return None
        self._rate_data = (np.array(values), np.array(uppers), np.repeat(ball_uppers, k),
                           labels)
        qps = problem.rate_workspaces()
        answer, rstep = self._layer2(wq, wl, w, peak, problem, 0.0, cont, qps,
                                     step if step != "fallback" else "exact")
        hold_servo, hold_push = previous.servo, previous.push
        if answer is None:  # not expected: layer 2's answer clipped to the rate boxes
            return self._finish(w, fl, problem, hold_servo, hold_push, "rate", "fallback",
                                None, soft, boxes)
        return self._finish(w, self._full_f(answer[0], problem), problem, hold_servo,
                            hold_push, "rate", rstep, self._active_rows(answer), soft, boxes)

    def _write_rate_rows(self, qp: _Qp, problem: _Problem) -> None:
        """Write this call's rate rows (``_rate_step``) into a layer-3 workspace."""
        values, uppers, ball_uppers, labels = self._rate_data
        rows_index, upper_index, ball_index, prefix = qp.rate_index
        qp.rows.flat[rows_index] = values
        qp.upper[upper_index] = uppers
        qp.upper[ball_index] = ball_uppers
        qp.names = prefix + labels

    def _continuity(self, previous: Allocation, problem: _Problem) -> _Continuity:
        """The continuity term 1/2 (f - f_prev)^T M (f - f_prev) about the previous commands:
        per healthy rotor M_i = mu (d d^T + (T_s / T~)^2 (e_a e_a^T / cos^2 b + e_b e_b^T)),
        (d, e_a, e_b) the thrust axis and the unit tangents of the servo and push motions at
        angles (a, b), T~ = max(T, T_floor): the linearised mu (dT^2 + T_s^2 (da^2 + db^2)).
        M is a weighting, and changing it costs a refactorisation in every QP: it is rebuilt
        only when some rotor's previous angles moved more than _METRIC_ANGLE from those it was
        built at, or T~ by more than _METRIC_THRUST relative. The linear term M f_prev is
        always the current one."""
        servo, push, thrust = (previous.servo.tolist(), previous.push.tolist(),
                               previous.thrust.tolist())
        floor = self._continuity_floor
        healthy = problem.healthy
        cache = problem.continuity
        if cache is not None:
            for (a0, b0, t0), i in zip(cache.at, healthy, strict=True):
                t = thrust[i] if thrust[i] > floor[i] else floor[i]
                if (abs(servo[i] - a0) > _METRIC_ANGLE or abs(push[i] - b0) > _METRIC_ANGLE
                        or abs(t - t0) > _METRIC_THRUST * t0):
                    cache = None
                    break
        if cache is None:
            mu = problem.mu
            scale = self._continuity_scale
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
            cache = problem.continuity = _Continuity(
                at, m, problem.h_a + m, problem.h_b + m, problem.h_c + m / _TORQUE_WEIGHT,
                problem.metric_version)
        f_prev = previous.f.reshape(-1)
        cache.lin = cache.m @ (f_prev[problem.cols] if problem.failed else f_prev)
        return cache

    def _finish(
        self,
        w: np.ndarray,
        fl: list[float],
        problem: _Problem,
        hold_servo: np.ndarray,
        hold_push: np.ndarray,
        stage: str,
        qp_step: str,
        qp_active: list[tuple[int, bool, str] | None] | None = None,
        soft_hold: bool = False,
        boxes: list[tuple[float, float, float, float, float, float]] | None = None,
    ) -> Allocation:
        """Commands from thrust vectors fl (3n floats): atan2 (held where undefined), clipping,
        then the achieved wrench, verdict, margin and active limits. ``qp_active``: the QP's
        active constraints (from its multipliers); None: found from the slacks. ``soft_hold``:
        a rotor below ``_soft_hold`` N keeps the held angles, with the thrust of f along them.
        ``boxes``: per healthy rotor (servo lo, hi, push lo, hi, thrust lo, hi) to clip to in
        place of the limits (layer 3)."""
        n = self.n_rotors
        hold = self.hold_thrust
        inv_kf = self._inv_kf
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
        soft = self._soft_hold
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
                s = self._rotor_slack(i, t, fx, fy, fz)
                if s < slack:
                    slack = s
        if problem.failed:
            self._clip_held(servo, push, problem.failed)

        f_arr = np.array(fcmd)
        achieved = self.wrench_matrix @ f_arr
        residual = achieved - w
        peak = max(map(abs, residual.tolist()))
        feasible = peak <= self.tolerance
        if not feasible:
            margin = -self._correction(residual, peak)
        elif problem.nh:
            if not with_slack:
                for j, *_ in problem.fast_rotors:
                    t = thrust[j // 3]
                    s = self._rotor_slack(j // 3, t, fcmd[j], fcmd[j + 1], fcmd[j + 2])
                    if s < slack:
                        slack = s
            margin = slack if slack > 0.0 else 0.0
        else:
            margin = 0.0
        if qp_active is None:
            active = self._active_by_slack(fcmd, thrust, problem)
        else:
            active = []
            idle = self._idle_thrust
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
        return Allocation._make(
            feasible, margin, residual, achieved, w, out[:n], out[n : 2 * n], out[2 * n : 3 * n],
            out[3 * n :], f_arr.reshape(n, 3), tuple(active), stage, qp_step, problem.failed,
        )

    def _rotor_slack(self, i: int, t: float, fx: float, fy: float, fz: float) -> float:
        """Smallest distance (N) of rotor i's thrust vector to its exact limits, / T_max."""
        tmax = self._tmax[i]
        s = tmax - t
        if fz - self.thrust_min < s:
            s = fz - self.thrust_min
        for gx, gy, gz in self._faces_py[i]:
            sf = -(gx * fx + gy * fy + gz * fz)
            if sf < s:
                s = sf
        return s / tmax

    def _active_by_slack(
        self, fcmd: list[float], thrust: list[float], problem: _Problem
    ) -> list[str]:
        """Limits within 1e-7 T_max of their bound, for answers that did not come from a QP."""
        active = []
        tmin = self.thrust_min
        for j, tmax, *_ in problem.fast_rotors:
            i = j // 3
            limit = 1e-7 * tmax
            fx, fy, fz = fcmd[j], fcmd[j + 1], fcmd[j + 2]
            if fz - tmin <= limit:
                active.append(f"thrust_min[{i}]")
            if tmax - thrust[i] <= limit:
                active.append(f"thrust_max[{i}]")
            if thrust[i] > self._idle_thrust[i]:
                for (gx, gy, gz), name in zip(self._faces_py[i], self._face_names[i], strict=True):
                    if -(gx * fx + gy * fy + gz * fz) <= limit:
                        active.append(f"{name}[{i}]")
        return active

    def _correction(self, residual: np.ndarray, scale: float) -> float:
        """max_i ||(A^+ r)_i|| / T_max,i for the intact vehicle, finite for any finite r
        (scale = max |r_k| > 0)."""
        if scale > 1e150:  # keep the product finite
            c = (self._pinv_full @ (residual * (1e150 / scale))).tolist()
            factor = scale / 1e150
        else:
            c = (self._pinv_full @ residual).tolist()
            factor = 1.0
        hypot, inv = math.hypot, self._inv_tmax
        value = 0.0
        for i in range(self.n_rotors):
            v = hypot(c[3 * i], c[3 * i + 1], c[3 * i + 2]) * inv[i]
            if v > value:
                value = v
        return min(value * factor, _FLOAT_MAX)


# --------------------------------------------------------------------------------------------
# Trajectories


@dataclass(frozen=True)
class TrajectoryReport:
    """Feasibility of a wrench trajectory, instant by instant (N instants, n rotors).

    Attributes:
        times: sample times, shape (N,), s.
        feasible: per instant, shape (N,), bool.
        margin: per instant (see :class:`Allocation`), shape (N,).
        thrust: shape (N, n), N. servo, push: shape (N, n), rad.
        fraction_feasible: share of feasible instants, in [0, 1].
        fraction_qp: share of instants answered by a QP (the pseudo-inverse broke a limit).
        worst_margin: the smallest margin; worst_time: when (s).
        max_residual: the largest residual component over the trajectory, N or N m.
        saturated: time ranges (t_start, t_end) in s where some limit is active.
        saturated_limits: per range, the limits active in it.
        infeasible: time ranges where the demand is infeasible.
        peak_thrust: the largest T_i, N; peak_thrust_time (s), peak_thrust_rotor (0-based
            index; MuJoCo rotor ``thrust{index+1}``).
        thrust_max: T_max of that rotor, N.
        peak_servo, peak_push: the largest |alpha_i|, |beta_i|, rad.
        peak_tilt: the largest angle between a thrust vector and its arm's z axis,
            arccos(cos alpha cos beta), rad.
    """

    times: np.ndarray
    feasible: np.ndarray
    margin: np.ndarray
    thrust: np.ndarray
    servo: np.ndarray
    push: np.ndarray
    fraction_feasible: float
    fraction_qp: float
    worst_margin: float
    worst_time: float
    max_residual: float
    saturated: tuple[tuple[float, float], ...]
    saturated_limits: tuple[tuple[str, ...], ...]
    infeasible: tuple[tuple[float, float], ...]
    peak_thrust: float
    peak_thrust_time: float
    peak_thrust_rotor: int
    thrust_max: float
    peak_servo: float
    peak_push: float
    peak_tilt: float


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, end] (inclusive) of consecutive True entries."""
    runs, start = [], None
    for k, flag in enumerate(flags.tolist()):
        if flag and start is None:
            start = k
        elif not flag and start is not None:
            runs.append((start, k - 1))
            start = None
    if start is not None:
        runs.append((start, len(flags) - 1))
    return runs


def check_trajectory(
    allocator: Allocator,
    times: Sequence[float] | np.ndarray,
    wrenches: Sequence[Sequence[float]] | np.ndarray,
    *,
    failed: Iterable[int] | None = None,
) -> TrajectoryReport:
    """Allocate a whole wrench trajectory in order (each call given the previous answer: its
    angles held where undefined, the continuity term, the allocator's rate limits if set).

    Args:
        allocator: the allocator.
        times: sample times, shape (N,), s, N >= 1.
        wrenches: demanded [u; tau_b] per instant, shape (N, 6), N and N m.
        failed: failed rotors for every instant (None: the allocator's default).

    Returns:
        The :class:`TrajectoryReport`.

    Raises:
        TypeError: ``times`` or ``wrenches`` is complex (its imaginary part would be dropped).
        ValueError: shapes do not match, or a wrench is not finite (names instant and component).
    """
    t, w = np.asarray(times), np.asarray(wrenches)
    for name, raw in (("times", t), ("wrenches", w)):
        if raw.dtype.kind == "c":
            raise TypeError(f"{name} must be real, got a {raw.dtype} array of shape {raw.shape}")
    t = np.asarray(t, dtype=float)
    w = np.asarray(w, dtype=float)
    if t.ndim != 1 or t.size == 0 or w.shape != (t.size, 6):
        raise ValueError(f"need times (N,) and wrenches (N, 6), got {t.shape} and {w.shape}")
    failed_set = None if failed is None else frozenset(failed)
    answers: list[Allocation] = []
    previous = None
    for k in range(t.size):
        try:
            previous = allocator.allocate(w[k], previous, failed_set)
        except ValueError as err:
            raise ValueError(f"at t = {t[k]:.6g} s (instant {k}): {err}") from err
        answers.append(previous)
    feasible = np.array([a.feasible for a in answers])
    margin = np.array([a.margin for a in answers])
    thrust = np.array([a.thrust for a in answers])
    servo = np.array([a.servo for a in answers])
    push = np.array([a.push for a in answers])
    saturated_flags = np.array(
        [any(not s.startswith("failed") for s in a.active) or not a.feasible for a in answers]
    )
    ranges, limits = [], []
    for start, end in _runs(saturated_flags):
        ranges.append((float(t[start]), float(t[end])))
        names = sorted({s for a in answers[start : end + 1] for s in a.active
                        if not s.startswith("failed")})
        limits.append(tuple(names))
    worst = int(np.argmin(margin))
    peak_k, peak_i = np.unravel_index(int(np.argmax(thrust)), thrust.shape)
    tilt = np.arccos(np.clip(np.cos(servo) * np.cos(push), -1.0, 1.0))
    tilt = np.where(thrust > allocator.hold_thrust, tilt, 0.0)
    return TrajectoryReport(
        times=t,
        feasible=feasible,
        margin=margin,
        thrust=thrust,
        servo=servo,
        push=push,
        fraction_feasible=float(feasible.mean()),
        fraction_qp=float(np.mean([a.stage == "qp" for a in answers])),
        worst_margin=float(margin[worst]),
        worst_time=float(t[worst]),
        max_residual=float(max(np.abs(a.residual).max() for a in answers)),
        saturated=tuple(ranges),
        saturated_limits=tuple(limits),
        infeasible=tuple(
            (float(t[s]), float(t[e])) for s, e in _runs(~feasible)
        ),
        peak_thrust=float(thrust[peak_k, peak_i]),
        peak_thrust_time=float(t[peak_k]),
        peak_thrust_rotor=int(peak_i),
        thrust_max=float(allocator.thrust_max[peak_i]),
        peak_servo=float(np.abs(servo).max()),
        peak_push=float(np.abs(push).max()),
        peak_tilt=float(tilt.max()),
    )


def format_report(report: TrajectoryReport) -> str:
    """A human-readable block of a :class:`TrajectoryReport` (for the CLI)."""
    n = report.times.size
    deg = math.degrees

    def ranges(items: tuple[tuple[float, float], ...]) -> str:
        if not items:
            return "none"
        shown = ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in items[:8])
        return shown + (f", ... ({len(items)} ranges)" if len(items) > 8 else "")

    lines = [
        f"allocation along the trajectory: {n} instants, t = {report.times[0]:.3f} .. "
        f"{report.times[-1]:.3f} s",
        f"  feasible:     {100 * report.fraction_feasible:.1f} % "
        f"({int(report.feasible.sum())} / {n}); answered by QP: {100 * report.fraction_qp:.1f} %",
        f"  worst margin: {report.worst_margin:+.4f} at t = {report.worst_time:.3f} s "
        f"(slack / T_max; < 0: infeasible)",
        f"  max residual: {report.max_residual:.3g} (N, N m)",
        f"  saturation:   {ranges(report.saturated)}",
    ]
    for (a, b), names in list(zip(report.saturated, report.saturated_limits, strict=True))[:8]:
        lines.append(f"                {a:.3f}-{b:.3f} s: {', '.join(names) or 'infeasible'}")
    lines += [
        f"  infeasible:   {ranges(report.infeasible)}",
        f"  peak thrust:  {report.peak_thrust:.3f} N "
        f"({100 * report.peak_thrust / report.thrust_max:.1f} % of T_max) on rotor "
        f"{report.peak_thrust_rotor + 1} (index {report.peak_thrust_rotor}) at "
        f"t = {report.peak_thrust_time:.3f} s",
        f"  peak tilt:    servo {report.peak_servo:.3f} rad ({deg(report.peak_servo):.1f} deg), "
        f"push {report.peak_push:.3f} rad ({deg(report.peak_push):.1f} deg), "
        f"off the arm's z {report.peak_tilt:.3f} rad ({deg(report.peak_tilt):.1f} deg)",
    ]
    return "\n".join(lines)


def _r1_dot(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """Time derivative of R1(eta) (eq. 2), shape (3, 3)."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    dphi, dtheta = float(eta_dot[0]), float(eta_dot[1])
    return np.array(
        [
            [0.0, 0.0, -ct * dtheta],
            [0.0, -sf * dphi, cf * ct * dphi - sf * st * dtheta],
            [0.0, -cf * dphi, -sf * ct * dphi - cf * st * dtheta],
        ]
    )


def paper_reference_wrenches(
    model: mujoco.MjModel,
    times: Sequence[float] | np.ndarray,
    *,
    uncertainty: Uncertainty | None = None,
    reference: Reference = PAPER_REFERENCE,
) -> np.ndarray:
    """The body wrench that makes the vehicle follow a 6-DOF reference exactly (eq. 3 inverted).

    With eta_d, xi_d and their derivatives from ``reference``:

        u     = R_E2B(eta_d) (m xi_d'' - m g - F_f(xi_d')),
        tau_b = I w_d' + w_d x I w_d - tau_f^b(w_d),
        w_d   = R1(eta_d) eta_d',   w_d' = R1 eta_d'' + R1' eta_d',

    m and g from the model (``vehicle_params``; g = [0, 0, -9.81] m/s^2, z up), I(t) the true
    inertia (Table 1: nominal + ``uncertainty.inertia_variation``), F_f = -d(t)|xi'| xi' (Table
    2) and tau_f^b = -g(t)|w| w (Table 1), as in ``PaperPlant`` (frozen inertia).

    Args:
        model: the compiled tiltquad model.
        times: sample times, shape (N,), s.
        uncertainty: true time-varying parameters; None means Tables 1 and 2
            (``Uncertainty()``), ``Uncertainty.none()`` a rigid body in vacuum.
        reference: the 6-DOF reference (default: the paper's, Sect. 4).

    Returns:
        [u; tau_b] per instant, shape (N, 6), N and N m, body frame, about the centre of mass.
    """
    params = vehicle_params(model)
    unc = uncertainty if uncertainty is not None else Uncertainty()
    mass = params.mass
    out = []
    for t in np.asarray(times, dtype=float).tolist():
        att = reference.attitude(t)
        pos = reference.position(t)
        eta, eta_dot, eta_ddot = att.pos, att.vel, att.acc
        force_world = mass * pos.acc - mass * params.gravity - damping_force(
            pos.vel, unc.trans_damping(t)
        )
        u = frames.rot_e2b(eta) @ force_world
        r1 = frames.r1(eta)
        omega = r1 @ eta_dot
        omega_dot = r1 @ eta_ddot + _r1_dot(eta, eta_dot) @ eta_dot
        inertia = unc.inertia(t, params.inertia)
        tau = (
            inertia * omega_dot
            + np.cross(omega, inertia * omega)
            - damping_torque(omega, unc.rot_damping(t))
        )
        out.append(np.concatenate([u, tau]))
    return np.array(out).reshape(-1, 6)
