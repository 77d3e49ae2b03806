"""Control allocation: body wrench -> tilt angles and rotor speeds, with feasibility checks.

The problem (DESIGN.md "Allocation", docs/allocation.md). Rotor i has an arm-frame thrust vector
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
3. A rate-aware step (servo and rotor rate limits) is not implemented.

After each layer the angles come from atan2 and are clipped to the margin-reduced ranges, the
thrust to [T_min, T_max] (0 on failed rotors), and where an angle is undefined the previous one
is held: both angles when T_i is below ``hold_thrust``, the servo angle alone when the thrust lies
along the arm (sqrt(y^2 + z^2) below ``hold_thrust``). The achieved wrench is recomputed from these
commands, so ``residual = achieved - demanded`` is exactly what the vehicle would produce.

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

from . import frames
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
            rotors. Tilt limits of an idle rotor (thrust ~ 0, where all meet) are not listed.
        stage: ``"pinv"`` (layer 1) or ``"qp"`` (layer 2).
        qp_step: ``""`` for pinv; ``"exact"``, ``"torque_first"``, ``"weighted"`` for QPs (a),
            (b), (c) of the module docstring; ``"fallback"`` if every QP failed (the clipped
            pseudo-inverse answer, not expected in practice).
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
        self.upper = np.concatenate([bound_hi, np.zeros(n_eq), g_upper])
        self.lower = np.concatenate([bound_lo, np.zeros(n_eq), np.full(len(g_upper), -_INF)])
        # Per constraint (bounds, equalities, rows): (rotor, is a tilt face, label) or None.
        self.names: list[tuple[int, bool, str] | None] = bound_names + [None] * n_eq + g_names
        sense = np.zeros(len(self.upper), dtype=np.int32)
        sense[self.eq] = 5  # equality
        self.model = daqp.Model()
        self.model.settings = settings
        exitflag, _ = self.model.setup(
            np.ascontiguousarray(h), np.zeros(h.shape[0]), np.ascontiguousarray(rows),
            self.upper.copy(), self.lower.copy(), sense,
        )
        if exitflag < 0:
            raise RuntimeError(f"DAQP setup failed with exit flag {exitflag}")

    def solve(
        self, q: np.ndarray | None, e: np.ndarray | None
    ) -> tuple[list[float], np.ndarray, _Qp, float] | None:
        """Update q and/or e, solve. Returns the minimiser x (a list), the multipliers, this
        workspace and the optimal cost; None if DAQP finds no solution (infeasible or failed)."""
        if e is not None:
            self.upper[self.eq] = e
            self.lower[self.eq] = e
            if q is None:
                self.model.update(bupper=self.upper, blower=self.lower)
            else:
                self.model.update(f=q, bupper=self.upper, blower=self.lower)
        elif q is not None:
            self.model.update(f=q)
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

    Raises:
        ValueError: a negative or non-finite ``tilt_margin``, one that leaves no tilt range, a
            ``thrust_min`` outside [0, rho T_max), an unknown rotor index in ``failed``, an
            unknown ``ball_facets``, or a non-positive ``tolerance`` / negative ``hold_thrust``.
            The message names the value.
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
    ) -> None:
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

        # Scalars for the hot path.
        self._tmax = [float(t) for t in self.thrust_max]
        self._servo_lim = [(float(lo), float(hi)) for lo, hi in servo_lim]
        self._push_lim = [(float(lo), float(hi)) for lo, hi in push_lim]
        self._demand_cap = _DEMAND_CAP * float(self.thrust_max.sum())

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
    ) -> Allocation:
        """Allocate a body wrench to tilt angles and rotor speeds.

        Args:
            wrench: w = [u; tau_b], shape (6,): body force (N) and body torque about the core
                origin = centre of mass (N m), core body frame.
            previous: the previous answer, whose angles are held where the new ones are
                undefined (thrust ~ 0, or along the arm); None holds zero angles.
            failed: rotors (0-based) failed for this call; None uses the allocator's default.

        Returns:
            An :class:`Allocation`; its commands are always finite and within limits.

        Raises:
            ValueError: the wrench is not 6 numbers, or a component is NaN or infinite (the
                message names it), or ``failed`` names an unknown rotor.
        """
        w = np.array(wrench, dtype=float)
        if w.shape != (6,):
            raise ValueError(f"wrench must have shape (6,) = [u; tau_b], got shape {w.shape}")
        wl = w.tolist()
        if not math.isfinite(sum(wl)):  # a NaN or inf makes the sum non-finite
            for k, value in enumerate(wl):
                if not math.isfinite(value):
                    raise ValueError(
                        f"wrench component {k} ({WRENCH_COMPONENTS[k]}) is {value}: not finite"
                    )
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
            return self._qp(w, wl, problem, hold_servo, hold_push)

        # Layer 1: pseudo-inverse, accepted inside the exact limits.
        # One product: [f (3n); A f (6); A f - w (6); tilt slacks / T_max].
        big = problem.fast_matrix @ w
        bl = big.tolist()
        nf = problem.n_f
        margin = min(bl[nf + 12 :], default=math.inf)
        if margin < 0.0:
            return self._qp(w, wl, problem, hold_servo, hold_push, bl, -margin)
        n = self.n_rotors
        thrust = [0.0] * n
        speed = [0.0] * n
        servo = hold_servo.tolist()
        push = hold_push.tolist()
        hold = self.hold_thrust
        tmin = self.thrust_min
        inv_kf = self._inv_kf
        hypot, atan2, sqrt = math.hypot, math.atan2, math.sqrt
        for j, tmax, slo, shi, plo, phi in problem.fast_rotors:
            x, y, z = bl[j], bl[j + 1], bl[j + 2]
            yz = hypot(y, z)
            t = hypot(x, yz)
            if t > tmax or z < tmin:
                violation = max(t - tmax, tmin - z) / tmax
                return self._qp(w, wl, problem, hold_servo, hold_push, bl, violation)
            if yz <= hold:  # an angle to hold: the general path
                return self._finish(w, bl[:nf], problem, hold_servo, hold_push, "pinv", "")
            a = atan2(-y, z)
            b = atan2(x, yz)
            i = j // 3
            # Round-off guard only: the limits were checked above.
            servo[i] = slo if a < slo else shi if a > shi else a
            push[i] = plo if b < plo else phi if b > phi else b
            thrust[i] = t
            speed[i] = sqrt(t * inv_kf)
            slack = (tmax - t if tmax - t < z - tmin else z - tmin) / tmax
            if slack < margin:
                margin = slack
        if problem.failed:
            self._clip_held(servo, push, problem.failed)
        # At full rank A A^+ = I: the residual is round-off, the answer feasible.
        out = np.array(thrust + speed + servo + push)
        out.setflags(write=False)  # read-only, and so are the views of out and big
        big.setflags(write=False)
        w.setflags(write=False)
        return Allocation._make(
            True, margin, big[nf + 6 : nf + 12], big[nf : nf + 6], w, out[:n], out[n : 2 * n],
            out[2 * n : 3 * n], out[3 * n :], big[:nf].reshape(n, 3), problem.failed_names,
            "pinv", "", problem.failed,
        )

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
    ) -> Allocation:
        """Layer 2: QPs (a) exact, (b) torque first, (c) weighted (module docstring).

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
        exact_first = violation < _ORDER_VIOLATION
        answer, step = None, "exact"
        if exact_first:
            answer = self._solve_exact(wq, problem)
        if answer is None:
            answer, step = None, "weighted"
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
        if answer is None:  # every QP failed (not expected): the clipped pseudo-inverse answer
            fl = bl[: problem.n_f] if bl is not None else [0.0] * (3 * self.n_rotors)
            return self._finish(w, fl, problem, hold_servo, hold_push, "qp", "fallback", None)
        xl, lam, qp, _ = answer
        if problem.failed:
            fl = [0.0] * (3 * self.n_rotors)
            for k, c in enumerate(problem.cols_list):
                fl[c] = xl[k]
        else:
            fl = xl
        names = qp.names
        rows = [names[k] for k in np.flatnonzero(lam).tolist()]
        return self._finish(w, fl, problem, hold_servo, hold_push, "qp", step, rows)

    def _solve_exact(
        self, wq: np.ndarray, problem: _Problem
    ) -> tuple[list[float], np.ndarray, _Qp, float] | None:
        """QP (a); None if the demand is infeasible (or, at lost rank, outside the range)."""
        qp = problem.qp_exact
        answer = qp.solve(None, wq if problem.fast else problem.range_basis_t @ wq)
        if answer is None:
            return None
        if not problem.fast and np.abs(problem.a @ np.array(answer[0]) - wq).max() > self.tolerance:
            return None
        return answer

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
    ) -> Allocation:
        """Commands from thrust vectors fl (3n floats): atan2 (held where undefined), clipping,
        then the achieved wrench, verdict, margin and active limits. ``qp_active``: the QP's
        active constraints (from its multipliers); None: found from the slacks."""
        n = self.n_rotors
        hold = self.hold_thrust
        tmin = self.thrust_min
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
        for j, tmax, slo, shi, plo, phi in problem.fast_rotors:
            i = j // 3
            x, y, z = fl[j], fl[j + 1], fl[j + 2]
            yz = hypot(y, z)
            t = hypot(x, yz)
            a = atan2(-y, z) if yz > hold else servo[i]
            b = atan2(x, yz) if t > hold else push[i]
            a = slo if a < slo else shi if a > shi else a
            b = plo if b < plo else phi if b > phi else b
            t = tmin if t < tmin else tmax if t > tmax else t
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
    """Allocate a whole wrench trajectory in order (each answer holds the previous angles).

    Args:
        allocator: the allocator.
        times: sample times, shape (N,), s, N >= 1.
        wrenches: demanded [u; tau_b] per instant, shape (N, 6), N and N m.
        failed: failed rotors for every instant (None: the allocator's default).

    Returns:
        The :class:`TrajectoryReport`.

    Raises:
        ValueError: shapes do not match, or a wrench is not finite (names instant and component).
    """
    t = np.asarray(times, dtype=float)
    w = np.asarray(wrenches, dtype=float)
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
