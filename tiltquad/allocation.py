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
   c. weighted:     min 1/2 ||A_tau f - tau||^2 + 1/(2 W) ||A_u f - u||^2 + eps/2 ||f||^2

   (all also s.t. the limits). (a) is tried first: if it is feasible the demand is met exactly,
   and its answer is the minimum-norm one, which is the pseudo-inverse answer whenever that one is
   feasible, so the allocation is continuous across the switch of layers. If (a) is infeasible,
   (b) meets the torque exactly and minimises the force error (attitude before position: exact
   lexicographic order, eps = 1e-6 only makes the solution unique). If the torque itself is out of
   reach, (c) trades the torque error against the force error with weight W = 1e4 (in (N m)^2
   against N^2): the torque error is then within about 1e-4 of its minimum (a documented heavy
   weighting instead of a second lexicographic QP: such demands are absurd, and one QP is cheaper).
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
# Demands beyond this many times the summed T_max (N; N m per m of arm) are scaled down, keeping
# their direction, before a QP sees them: the QP data stay in a sane floating-point range.
_DEMAND_CAP = 1e6
_FLOAT_MAX = float(np.finfo(float).max)


# --------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True)
class Allocation:
    """The answer of :meth:`Allocator.allocate` for one demanded wrench (n rotors; n = 4).

    Arrays are read-only. Rotor i is array index i (MuJoCo names ``thrust{i+1}``,
    ``servo{i+1}``, ``push{i+1}``).

    Attributes:
        feasible: the commands reproduce the demand: every |residual component| <= the
            allocator's ``tolerance`` (N, N m).
        margin: dimensionless (module docstring): >= 0 when feasible, the smallest distance of a
            rotor's thrust vector to its limits over T_max; < 0 when infeasible, minus the
            largest per-rotor least-norm correction of the residual over T_max.
        residual: achieved - demanded wrench, shape (6,), [N; N m].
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
    def _make(cls, *values: Any) -> Allocation:
        # The hot path's constructor: fills the instance dict directly, bypassing the frozen
        # dataclass __init__ (one object.__setattr__ per field, ~5 us on a slow CPython).
        obj = object.__new__(cls)
        obj.__dict__.update(zip(_ALLOCATION_FIELDS, values, strict=True))
        return obj


_ALLOCATION_FIELDS = tuple(f.name for f in fields(Allocation))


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
        # Layer 1 in one product: [f; A f; tilt slacks / T_max] = fast_matrix @ w.
        face_rows = [
            -(normal @ self.pinv_full[3 * i : 3 * i + 3]) / alloc.thrust_max[i]
            for i in self.healthy
            for normal in alloc._face_normals[i]
        ]
        self.fast_matrix = np.vstack(
            [self.pinv_full, alloc.wrench_matrix @ self.pinv_full]
            + [np.array(face_rows).reshape(-1, 6)]
        )

        # Equality rows in an orthonormal basis of range(A_h): no dependent rows for DAQP when a
        # rank is lost; a demand outside the range then gets a residual, never a wrong verdict.
        self.range_basis_t = np.ascontiguousarray(_range_basis(a).T)
        a_u, a_tau = a[:3], a[3:]
        self.a_u_t = np.ascontiguousarray(a_u.T)
        self.a_tau_t = np.ascontiguousarray(a_tau.T)
        self.torque_basis_t = np.ascontiguousarray(_range_basis(a_tau).T)

        # Inequality rows g . f <= b: tilt half-spaces, then the polytope, per healthy rotor.
        rows, upper = [], []
        for slot, i in enumerate(self.healthy):
            for normal in list(alloc._face_normals[i]) + list(alloc.ball_normals):
                row = np.zeros(3 * nh)
                row[3 * slot : 3 * slot + 3] = normal
                rows.append(row)
            upper += [0.0] * len(alloc._face_normals[i])
            upper += [alloc.ball_ratio * alloc.thrust_max[i]] * len(alloc.ball_normals)
        g = np.array(rows)
        g_upper = np.array(upper)
        bound_lo = np.tile([-_INF, -_INF, alloc.thrust_min], nh)
        bound_hi = np.full(3 * nh, _INF)

        settings = {"primal_tol": 1e-10, "iter_limit": 2000}
        eye = np.eye(3 * nh)
        # (a) exact: min 1/2 ||f||^2 s.t. Q^T A_h f = Q^T w.
        self.qp_exact = _Qp(eye, self.range_basis_t @ a, g, g_upper, bound_lo, bound_hi, settings)
        # (b) torque first: min 1/2 ||A_u f - u||^2 + eps/2 ||f||^2 s.t. Q_tau^T (A_tau f - tau) = 0.
        h_b = a_u.T @ a_u + _EPS_REG * eye
        self.qp_torque = _Qp(
            h_b, self.torque_basis_t @ a_tau, g, g_upper, bound_lo, bound_hi, settings
        )
        # (c) weighted, inequality constraints only.
        h_c = a_tau.T @ a_tau + (a_u.T @ a_u + _EPS_REG * eye) / _TORQUE_WEIGHT
        self.qp_weighted = _Qp(h_c, None, g, g_upper, bound_lo, bound_hi, settings)


def _range_basis(a: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the column space of a, shape (rows, rank)."""
    u, s, _ = np.linalg.svd(a, full_matrices=False)
    rank = int(np.sum(s > s[0] * 1e-10)) if s.size and s[0] > 0 else 0
    return u[:, :rank]


class _Qp:
    """A DAQP workspace: min 1/2 x^T H x + q^T x s.t. lo <= x <= hi, E x = e, G x <= g."""

    def __init__(
        self,
        h: np.ndarray,
        e: np.ndarray | None,
        g: np.ndarray,
        g_upper: np.ndarray,
        bound_lo: np.ndarray,
        bound_hi: np.ndarray,
        settings: dict[str, float],
    ) -> None:
        n_eq = 0 if e is None else e.shape[0]
        self.n_bounds = len(bound_lo)
        self.n_eq = n_eq
        rows = g if e is None else np.vstack([e, g])
        self.upper = np.concatenate([bound_hi, np.zeros(n_eq), g_upper])
        self.lower = np.concatenate([bound_lo, np.zeros(n_eq), np.full(len(g_upper), -_INF)])
        sense = np.zeros(len(self.upper), dtype=np.int32)
        sense[self.n_bounds : self.n_bounds + n_eq] = 5  # equality
        self.model = daqp.Model()
        self.model.settings = settings
        exitflag, _ = self.model.setup(
            np.ascontiguousarray(h), np.zeros(h.shape[0]), np.ascontiguousarray(rows),
            self.upper.copy(), self.lower.copy(), sense,
        )
        if exitflag < 0:
            raise RuntimeError(f"DAQP setup failed with exit flag {exitflag}")

    def solve(self, q: np.ndarray | None, e: np.ndarray | None) -> np.ndarray | None:
        """The minimiser x, or None if DAQP reports no solution (e.g. infeasible)."""
        kwargs: dict[str, np.ndarray] = {}
        if q is not None:
            kwargs["f"] = q
        if e is not None:
            lo, hi = self.n_bounds, self.n_bounds + self.n_eq
            self.upper[lo:hi] = e
            self.lower[lo:hi] = e
            kwargs["bupper"] = self.upper
            kwargs["blower"] = self.lower
        if kwargs:
            self.model.update(**kwargs)
        x, _, exitflag, _ = self.model.solve()
        if exitflag != 1 or not np.all(np.isfinite(x)):
            return None
        return x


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

        if not (isinstance(tilt_margin, (int, float)) and math.isfinite(tilt_margin)):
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

        if not (isinstance(thrust_min, (int, float)) and math.isfinite(thrust_min)):
            raise ValueError(f"thrust_min must be a finite number of newtons, got {thrust_min!r}")
        if not 0 <= thrust_min < self.ball_ratio * float(self.thrust_max.min()):
            raise ValueError(
                f"thrust_min must be in [0, {self.ball_ratio * self.thrust_max.min():.4g}) N "
                f"(rho T_max), got {thrust_min!r}"
            )
        self.thrust_min = float(thrust_min)
        if not (isinstance(tolerance, (int, float)) and tolerance > 0):
            raise ValueError(f"tolerance must be a positive number, got {tolerance!r}")
        self.tolerance = float(tolerance)
        if not (isinstance(hold_thrust, (int, float)) and hold_thrust >= 0):
            raise ValueError(f"hold_thrust must be >= 0 N, got {hold_thrust!r}")
        self.hold_thrust = float(hold_thrust)

        # Scalars for the hot path.
        self._tmax = [float(t) for t in self.thrust_max]
        self._servo_lim = [(float(lo), float(hi)) for lo, hi in servo_lim]
        self._push_lim = [(float(lo), float(hi)) for lo, hi in push_lim]
        arm = float(np.linalg.norm(geometry.position, axis=1).mean())
        self._demand_cap = _DEMAND_CAP * float(self.thrust_max.sum()) * max(1.0, arm)

        self._faces_py = [[tuple(map(float, g)) for g in normals] for normals in self._face_normals]
        self._inv_kf = 1.0 / self.kf
        # Below this thrust (N) a rotor cannot touch the polytope (it contains rho T_max's ball).
        self._polytope_floor = [self.ball_ratio * t * (1 - 1e-7) for t in self._tmax]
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

        if not problem.fast:
            if problem.nh == 0:
                return self._finish(w, np.zeros(3 * self.n_rotors), problem, hold_servo,
                                    hold_push, "pinv", "")
            return self._qp(w, problem, hold_servo, hold_push)

        # Layer 1: pseudo-inverse, accepted inside the exact limits.
        big = problem.fast_matrix @ w
        bl = big.tolist()
        nf = problem.n_f
        margin = min(bl[nf + 6 :], default=math.inf)  # tilt slacks / T_max
        f = big[:nf]
        if margin < 0.0:
            return self._qp(w, problem, hold_servo, hold_push, f)
        n = self.n_rotors
        thrust = [0.0] * n
        servo = hold_servo.tolist()
        push = hold_push.tolist()
        hold = self.hold_thrust
        tmin = self.thrust_min
        hypot, atan2 = math.hypot, math.atan2
        for j, tmax, slo, shi, plo, phi in problem.fast_rotors:
            x, y, z = bl[j], bl[j + 1], bl[j + 2]
            yz = hypot(y, z)
            t = hypot(x, yz)
            if t > tmax or z < tmin:
                return self._qp(w, problem, hold_servo, hold_push, f)
            if yz <= hold:  # an angle to hold: the general path
                return self._finish(w, f, problem, hold_servo, hold_push, "pinv", "")
            a = atan2(-y, z)
            b = atan2(x, yz)
            # Round-off guard only: the limits were checked above.
            servo[j // 3] = slo if a < slo else shi if a > shi else a
            push[j // 3] = plo if b < plo else phi if b > phi else b
            thrust[j // 3] = t
            slack = (tmax - t if tmax - t < z - tmin else z - tmin) / tmax
            if slack < margin:
                margin = slack
        if problem.failed:
            self._clip_held(servo, push, problem.failed)
        achieved = big[nf : nf + 6]
        residual = achieved - w
        if max(map(abs, residual.tolist())) > self.tolerance:  # not expected at full rank
            return self._finish(w, f, problem, hold_servo, hold_push, "pinv", "")
        thrust_arr = np.array(thrust)
        return Allocation._make(
            True, margin, residual, achieved, w, thrust_arr, np.sqrt(thrust_arr * self._inv_kf),
            np.array(servo), np.array(push), f.reshape(n, 3), (), "pinv", "", problem.failed,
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
        problem: _Problem,
        hold_servo: np.ndarray,
        hold_push: np.ndarray,
        f_pinv: np.ndarray | None = None,
    ) -> Allocation:
        """Layer 2: QPs (a) exact, (b) torque first, (c) weighted (module docstring)."""
        wq = w
        peak = max(map(abs, w.tolist()))
        if peak > self._demand_cap:
            wq = w * (self._demand_cap / peak)
        x = problem.qp_exact.solve(None, problem.range_basis_t @ wq)
        step = "exact"
        if x is not None and not problem.fast and np.abs(problem.a @ x - wq).max() > self.tolerance:
            x = None  # a demand outside the range of a rank-deficient A_h
        if x is None:
            u, tau = wq[:3], wq[3:]
            x = problem.qp_torque.solve(-(problem.a_u_t @ u), problem.torque_basis_t @ tau)
            step = "torque_first"
            if x is None:
                q = -(problem.a_tau_t @ tau + problem.a_u_t @ u / _TORQUE_WEIGHT)
                x = problem.qp_weighted.solve(q, None)
                step = "weighted"
        f = np.zeros(3 * self.n_rotors)
        if x is None:  # every QP failed: not expected; the clipped pseudo-inverse answer
            if f_pinv is not None:
                f = f_pinv
            step = "fallback"
        else:
            f[problem.cols] = x
        return self._finish(w, f, problem, hold_servo, hold_push, "qp", step)

    def _finish(
        self,
        w: np.ndarray,
        f: np.ndarray,
        problem: _Problem,
        hold_servo: np.ndarray,
        hold_push: np.ndarray,
        stage: str,
        qp_step: str,
    ) -> Allocation:
        """Commands from thrust vectors f (3n,): atan2 (held where undefined), clipping, the
        achieved wrench, verdict, margin and active limits (plain floats: n is small)."""
        n = self.n_rotors
        hold = self.hold_thrust
        tmin = self.thrust_min
        tol = 1e-7  # activity threshold, relative to T_max
        hypot, atan2, sin, cos = math.hypot, math.atan2, math.sin, math.cos
        fl = f.tolist()
        servo = hold_servo.tolist()
        push = hold_push.tolist()
        thrust = [0.0] * n
        fcmd = [0.0] * (3 * n)
        slack = math.inf
        flagged = []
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
            cb = cos(b)
            fx, fy, fz = t * sin(b), -t * sin(a) * cb, t * cos(a) * cb
            fcmd[j], fcmd[j + 1], fcmd[j + 2] = fx, fy, fz
            # Slacks: Euclidean distances (N) to each limit, on the commanded vector.
            s = tmax - t if tmax - t < fz - tmin else fz - tmin
            for gx, gy, gz in self._faces_py[i]:
                sf = -(gx * fx + gy * fy + gz * fz)
                if sf < s:
                    s = sf
            s /= tmax
            if s < slack:
                slack = s
            if s < tol or t >= self._polytope_floor[i]:
                flagged.append(i)
        if problem.failed:
            self._clip_held(servo, push, problem.failed)

        f_arr = np.array(fcmd)
        achieved = self.wrench_matrix @ f_arr
        residual = achieved - w
        feasible = max(map(abs, residual.tolist())) <= self.tolerance
        if feasible:
            margin = max(0.0, slack) if problem.nh else 0.0
        else:
            margin = -self._correction(residual)
        active = self._active(flagged, fl, fcmd, thrust, stage) if flagged else []
        active.extend(problem.failed_names)
        thrust_arr = np.array(thrust)
        return Allocation._make(
            feasible, margin, residual, achieved, w, thrust_arr,
            np.sqrt(thrust_arr * self._inv_kf), np.array(servo), np.array(push),
            f_arr.reshape(n, 3), tuple(active), stage, qp_step, problem.failed,
        )

    def _active(
        self, rotors: list[int], fl: list[float], fcmd: list[float], thrust: list[float],
        stage: str,
    ) -> list[str]:
        """Names of the limits at their bound (relative tolerance 1e-7 of T_max)."""
        active = []
        tmin = self.thrust_min
        polytope = [False] * self.n_rotors
        if stage == "qp" and any(thrust[i] >= self._polytope_floor[i] for i in rotors):
            # A QP answer is limited by the polytope (a pseudo-inverse answer by the ball).
            reach = (self.ball_normals @ np.array(fl).reshape(-1, 3).T).max(axis=0).tolist()
            polytope = [r >= self.ball_ratio * t * (1 - 1e-7) for r, t in zip(reach, self._tmax)]
        for i in rotors:
            tmax = self._tmax[i]
            limit = 1e-7 * tmax
            fx, fy, fz = fcmd[3 * i : 3 * i + 3]
            if fz - tmin <= limit:
                active.append(f"thrust_min[{i}]")
            if polytope[i] or tmax - thrust[i] <= limit:
                active.append(f"thrust_max[{i}]")
            if thrust[i] > 1e-6 * tmax:  # an idle rotor: every tilt face meets at the apex
                for (gx, gy, gz), name in zip(self._faces_py[i], self._face_names[i], strict=True):
                    if -(gx * fx + gy * fy + gz * fz) <= limit:
                        active.append(f"{name}[{i}]")
        return active

    def _correction(self, residual: np.ndarray) -> float:
        """max_i ||(A^+ r)_i|| / T_max,i for the intact vehicle, finite for any finite r."""
        scale = max(map(abs, residual.tolist()))
        c = (self._pinv_full @ (residual / scale)).tolist()
        value = max(
            math.hypot(c[3 * i], c[3 * i + 1], c[3 * i + 2]) / self._tmax[i]
            for i in range(self.n_rotors)
        )
        return min(value * scale, _FLOAT_MAX)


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
        peak_thrust: the largest T_i, N; peak_thrust_time (s), peak_thrust_rotor (index).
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
        f"{report.peak_thrust_rotor} at t = {report.peak_thrust_time:.3f} s",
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
