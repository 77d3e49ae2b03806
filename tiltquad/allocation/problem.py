"""Everything precomputed for one set of healthy rotors: the pseudo-inverse and layer 1's
`FastPath`, the QP workspaces of layer 2, the data of the support checks, the setups of the
lift floor's and layer 3's workspaces (docs/allocation.md, "Layers").

With the healthy rotors' columns A_h = [A_u; A_tau] of A (u force, tau torque rows), the
demand-to-QP-data maps are linear and precomputed: QP (b) takes q = -A_u^T u and
e = Q_tau^T tau, QP (c) q = -(A_tau^T tau + A_u^T u / W), Q_tau an orthonormal basis of the
range of A_tau (`range_basis`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .answer import finish_consts
from .pinv import FastPath, fast_matrix
from .polytope import (
    rotor_vertices,
    sphere_directions,
    stacked_points,
    support_in_directions,
)
from .qp import (
    DAQP_SETTINGS,
    EPS_REG,
    INF,
    TORQUE_DIRECTIONS,
    TORQUE_WEIGHT,
    DemandData,
    Qp,
    qp_consts,
)

if TYPE_CHECKING:
    from .continuity import Continuity
    from .settings import Settings


def range_basis(a: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the column space of a, shape (rows, rank)."""
    u, s, _ = np.linalg.svd(a, full_matrices=False)
    rank = int(np.sum(s > s[0] * 1e-10)) if s.size and s[0] > 0 else 0
    return u[:, :rank]


class Problem:
    """The precomputation for the healthy rotors of ``failed``'s complement.

    Attributes (the ones the layers share): failed, healthy (sorted indices), nh (count),
    cols (their 3 n_h columns of A), a (A_h, (6, 3 n_h)), rank (of A_h), fast (rank 6: layer
    1 applies), n_f (3 n), fast_path (the `FastPath`, None unless ``fast``), fast_matrix and
    fast_rotor_array (its matrix, if nh > 0, and rotors, also without a fast path),
    fast_rotors and finish_rotors (per healthy rotor its limits as floats), failed_names,
    failed_limits; the QP workspaces qp_exact, qp_torque, qp_weighted and their
    continuity versions qp_*_prox.
    """

    def __init__(self, s: Settings, failed: frozenset[int]) -> None:
        n = s.n_rotors
        self.failed = tuple(sorted(failed))
        self.healthy = tuple(i for i in range(n) if i not in failed)
        nh = len(self.healthy)
        self.nh = nh
        self.cols = np.array([3 * i + k for i in self.healthy for k in range(3)], dtype=int)
        a = s.wrench_matrix[:, self.cols]
        self.a = a
        self.failed_names = tuple(f"failed[{i}]" for i in self.failed)
        # For the held angles of failed rotors: (i, servo lo, hi, push lo, hi).
        self.failed_limits = tuple((i, *s.servo_lim[i], *s.push_lim[i]) for i in self.failed)
        self.rank = int(np.linalg.matrix_rank(a)) if nh else 0
        self.fast = nh > 0 and self.rank == 6
        self.n_f = 3 * n
        self.fast_rotors = tuple(
            (3 * i, float(s.thrust_max[i]), *s.servo_lim[i], *s.push_lim[i])
            for i in self.healthy
        )
        self.fast_rotor_array = np.array(self.fast_rotors, dtype=float).reshape(-1, 6)
        self.fast_rotor_array.setflags(write=False)
        # For `finish`: (j, servo lo, hi, push lo, hi, thrust lo, hi).
        self.finish_rotors = tuple(
            (j, slo, shi, plo, phi, s.thrust_min, tmax)
            for j, tmax, slo, shi, plo, phi in self.fast_rotors
        )
        # The same as arrays for `tiltquad.allocation.answer.finish_kernel`, and per failed
        # rotor (i, servo lo, hi, push lo, hi).
        self.finish_table = np.array(self.finish_rotors, dtype=float).reshape(-1, 7)
        self.failed_table = np.array(self.failed_limits, dtype=float).reshape(-1, 5)
        self.finish_table.setflags(write=False)
        self.failed_table.setflags(write=False)
        self.finish_consts = finish_consts(s, self.failed_table)
        self.slack_active: dict[int, tuple[str, ...]] = {}  # label tuples by bit mask
        self.fast_path: FastPath | None = None
        self.continuity: Continuity | None = None  # the last continuity metric
        self.metric_version = 0
        self.rate_qps: tuple[Qp, Qp, Qp] | None = None  # layer 3's, built on first use
        self.lift_qps: tuple[Qp, Qp] | None = None  # the lift floor's, built on first use
        self.h_torque_level: np.ndarray | None = None  # H of the lift floor's torque level
        if nh == 0:
            return
        pinv = np.linalg.pinv(a)
        self.pinv_full = np.zeros((3 * n, 6))
        self.pinv_full[self.cols] = pinv
        # Layer 1 in one product: [f; A f; A f - w; tilt slacks / T_max] = fast_matrix @ w.
        self.fast_matrix = fast_matrix(s.wrench_matrix, self.pinv_full, self.healthy,
                                       s.face_normals, s.thrust_max)
        self.fast_matrix.setflags(write=False)
        if self.fast:
            self.fast_path = FastPath(
                self.fast_matrix, self.fast_rotor_array, self.n_f, s.hold_thrust,
                s.thrust_min, s.inv_kf, s.step_check, s.accept_angle, s.accept_thrust,
                s.demand_cap)

        # Equality rows in an orthonormal basis of range(A_h): no dependent rows for DAQP when a
        # rank is lost; a demand outside the range then gets a residual, never a wrong verdict.
        self.range_basis_t = np.ascontiguousarray(range_basis(a).T)
        a_u, a_tau = a[:3], a[3:]
        self.a_u_t = np.ascontiguousarray(a_u.T)
        self.a_tau_t = np.ascontiguousarray(a_tau.T)
        self.torque_basis_t = np.ascontiguousarray(range_basis(a_tau).T)

        # Inequality rows g . f <= b: tilt half-spaces, then the polytope, per healthy rotor.
        rows, upper, g_names = [], [], []
        for slot, i in enumerate(self.healthy):
            normals = list(s.face_normals[i]) + list(s.ball_normals)
            g_names += [(i, True, f"{name}[{i}]") for name in s.face_names[i]]
            g_names += [(i, False, f"thrust_max[{i}]")] * len(s.ball_normals)
            for normal in normals:
                row = np.zeros(3 * nh)
                row[3 * slot : 3 * slot + 3] = normal
                rows.append(row)
            upper += [0.0] * len(s.face_normals[i])
            upper += [s.ball_ratio * s.thrust_max[i]] * len(s.ball_normals)
        g = np.array(rows)
        g_upper = np.array(upper)
        bound_lo = np.tile([-INF, -INF, s.thrust_min], nh)
        bound_hi = np.full(3 * nh, INF)
        bound_names = [
            (i, False, f"thrust_min[{i}]") if k == 2 else None
            for i in self.healthy
            for k in range(3)
        ]

        settings = dict(DAQP_SETTINGS)
        eye = np.eye(3 * nh)
        # (a) exact: min 1/2 ||f||^2 s.t. A_h f = w (Q^T A_h f = Q^T w if rank is lost).
        e_a = a if self.fast else self.range_basis_t @ a
        self.qp_exact = Qp(eye, e_a, g, g_upper, bound_lo, bound_hi, settings,
                           bound_names, g_names)
        # (b) torque first: min 1/2 ||A_u f - u||^2 + eps/2 ||f||^2
        #     s.t. Q_tau^T (A_tau f - tau) = 0.
        h_b = a_u.T @ a_u + EPS_REG * eye
        self.qp_torque = Qp(h_b, self.torque_basis_t @ a_tau, g, g_upper, bound_lo, bound_hi,
                            settings, bound_names, g_names)
        # (c) weighted, inequality constraints only.
        h_c = a_tau.T @ a_tau + (a_u.T @ a_u + EPS_REG * eye) / TORQUE_WEIGHT
        self.qp_weighted = Qp(h_c, None, g, g_upper, bound_lo, bound_hi, settings,
                              bound_names, g_names)
        # The same with the continuity term 1/2 (f - f_prev)^T M (f - f_prev) (used when the
        # previous answer is given; M changes every call): their own workspaces, so each
        # warm-starts from its own history.
        mu = s.continuity
        self.mu = mu
        self.h_a, self.h_b, self.h_c = eye, h_b, h_c
        e_b = self.torque_basis_t @ a_tau
        self.qp_exact_prox = Qp(eye * (1 + mu), e_a, g, g_upper, bound_lo, bound_hi,
                                settings, bound_names, g_names)
        self.qp_torque_prox = Qp(h_b + mu * eye, e_b, g, g_upper, bound_lo, bound_hi,
                                 settings, bound_names, g_names)
        self.qp_weighted_prox = Qp(h_c + (mu / TORQUE_WEIGHT) * eye, None, g, g_upper,
                                   bound_lo, bound_hi, settings, bound_names, g_names)
        # Layer 3 (rate limits, `tiltquad.allocation.rates.rate_workspaces`) and the lift
        # floor (`tiltquad.allocation.lift.lift_workspaces`) build theirs from these.
        self.rate_setup = (eye, e_a, e_b, h_b, h_c, bound_lo, bound_hi, settings, bound_names,
                           len(s.ball_normals), s.ball_normals)
        self.lift_setup = (h_b, e_b, h_c, g, g_upper, bound_lo, bound_hi, settings,
                           bound_names, g_names)
        self.zero_q = np.zeros(3 * nh)

        self.cols_list = self.cols.tolist()
        # Demand -> QP data in one product: (b) [q; e] and (c) q.
        pick_u, pick_tau = np.eye(6)[:3], np.eye(6)[3:]
        self.torque_map = np.vstack([-self.a_u_t @ pick_u, self.torque_basis_t @ pick_tau])
        self.weighted_map = -(self.a_tau_t @ pick_tau + self.a_u_t @ pick_u / TORQUE_WEIGHT)
        # Support function of the QPs' attainable torque set in fixed directions d: tau with
        # d . tau > h(d) for some d is out of reach, so QP (b) is skipped (speed only).
        vertices = [rotor_vertices(s.face_normals[i], s.ball_normals, s.ball_ratio,
                                   s.thrust_max[i], s.thrust_min) for i in self.healthy]
        directions = sphere_directions(TORQUE_DIRECTIONS)
        blocks = [a[:, 3 * slot : 3 * slot + 3] for slot in range(nh)]
        support = support_in_directions(directions, [b[3:] for b in blocks], vertices)
        self.torque_dirs = directions @ pick_tau  # (M, 6): d . tau = torque_dirs @ w
        self.torque_support = support
        self.torque_support.setflags(write=False)
        # The same for whole wrenches, in any one direction (`qp.separated`): rows A_i v.
        self.wrench_points, self.wrench_shape = stacked_points(blocks, vertices, 6)
        # Body-frame thrust vectors R_i v of every rotor's QP-set vertices v, for the support
        # function of the attainable force in a direction (`lift.lift_support`).
        self.force_points = np.ascontiguousarray(self.wrench_points[:, :3])
        # The per-call kernel's constants and scratch: the demand's QP data, the separator
        # (`qp.separated`).
        self.qp_consts, self.qp_sizes = qp_consts(self)
        self.demand = DemandData(3 * nh, self.torque_basis_t.shape[0])
        # The last saturated answer, its normal not yet made (`qp.remember_normal`).
        self.pending_normal: tuple | None = None

    def full_f(self, x: np.ndarray) -> np.ndarray:
        """The QP variables (healthy rotors, 3 n_h) as 3n thrust-vector components (zeros on
        failed rotors), an array."""
        if not self.failed:
            return x
        fl = np.zeros(self.n_f)
        fl[self.cols] = x
        return fl
