"""The allocator's settings, checked, and every number derived from them once.

`Settings` is built once per `Allocator` and only read afterwards, by every layer: the rotors'
feasible sets, the thrust polytope, the tolerances and holds, the continuity and rate-limit
constants, and plain-float copies of them for the per-call Python.

The feasible set of rotor i (docs/allocation.md, "The math"), with tilt margin m and minimum
thrust T_min:

    F_i = { f_i : ||f_i|| <= T_max,i,   z >= T_min,
                  a_lo + m <= alpha_i <= a_hi - m,   b_lo + m <= beta_i <= b_hi - m },

[a_lo, a_hi], [b_lo, b_hi] the joint ranges clipped to [-pi/2, pi/2]. The tilt limits are
half-spaces through the origin with unit normals g, g . f <= 0 (`tilt_faces`):

    servo hi:  y cos(a_hi) + z sin(a_hi) >= 0      servo lo:  -y cos(a_lo) - z sin(a_lo) >= 0
    push hi:  -x cos(b_hi) + z sin(b_hi) >= 0      push lo:    x cos(b_lo) - z sin(b_lo) >= 0

(the servo ones exact; the push ones put z in place of sqrt(y^2 + z^2), a convex inner
approximation exact at zero servo angle). A limit at +-pi/2 is the hemisphere z >= 0 itself
and is left out; T_min is imposed as z >= T_min.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from ..model import RotorGeometry, wrench_map
from .answer import FINISH_COLUMNS, SLACK_KINDS
from .continuity import ACCEPT_ANGLE, SOFT_HOLD, THRUST_FLOOR
from .polytope import ball_polytope
from .rates import RATE_SHRINK, rate_labels

# Demands with a component beyond this many times the summed T_max (N, or N m) are scaled down,
# keeping their direction, before a QP sees them: the QP data stay in a sane floating-point
# range (DAQP fails on q ~ 1e8). The residual is still against the original demand.
DEMAND_CAP = 1e3
IDLE = 1e-6  # of T_max: below it a rotor's tilt faces (which all meet at 0) are not reported


def is_real(value: object) -> bool:
    """A real number, not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def tilt_faces(
    servo_limits: np.ndarray, push_limits: np.ndarray
) -> tuple[list[np.ndarray], list[list[str]]]:
    """Per rotor, unit normals g with g . f <= 0 for the tilt limits that are not the
    hemisphere itself (a limit at +-pi/2 is z >= 0), shape (faces, 3), and their labels.

    Args:
        servo_limits, push_limits: [lo, hi] per rotor, shape (n, 2), rad.
    """
    normals, names = [], []
    for i in range(len(servo_limits)):
        a_lo, a_hi = servo_limits[i]
        b_lo, b_hi = push_limits[i]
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


class Settings:
    """The checked arguments of `Allocator` and the numbers derived from them (n rotors).

    Arrays as in `Allocator`'s attributes; the plain-float lists (``tmax``, ``servo_lim``,
    ...) are for the per-call Python, which is faster on floats than on numpy scalars.

    Raises:
        ValueError: as `Allocator` (the message names the value), in the order of its
            arguments' checks.
    """

    __slots__ = (
        "geometry", "n_rotors", "wrench_matrix", "pinv_full", "thrust_max", "kf",
        "tilt_margin", "servo_limits", "push_limits", "face_normals", "face_names",
        "ball_normals", "ball_ratio", "thrust_min", "tolerance", "hold_thrust", "continuity",
        "lift_floor", "servo_rate", "thrust_rate", "dt", "rate", "servo_step", "thrust_step",
        "step_check", "accept_angle", "accept_thrust", "continuity_scale", "continuity_floor",
        "soft_hold", "rate_labels", "tmax", "servo_lim", "push_lim", "demand_cap", "tmax_sum",
        "faces_py", "inv_kf", "inv_tmax", "idle_thrust", "zeros", "finish_rotor",
        "finish_scalars", "slack_labels", "slack_codes", "failure_priority",
    )

    def __init__(
        self,
        geometry: RotorGeometry,
        *,
        tilt_margin: float,
        thrust_min: float,
        ball_facets: int,
        tolerance: float,
        hold_thrust: float,
        continuity: float,
        servo_rate: float | None,
        thrust_rate: float | None,
        dt: float,
        lift_floor: float | None,
        failure_priority: bool = True,
    ) -> None:
        self.geometry = geometry
        self.n_rotors: int = geometry.n_rotors
        self.wrench_matrix: np.ndarray = wrench_map(geometry)
        self.wrench_matrix.setflags(write=False)
        self.pinv_full = np.linalg.pinv(self.wrench_matrix)  # A^+ of the intact vehicle
        self.thrust_max: np.ndarray = geometry.thrust_max
        self.kf: float = geometry.kf

        if not (is_real(tilt_margin) and math.isfinite(tilt_margin)):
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
        self.push_limits: np.ndarray = push_lim
        self.face_normals, self.face_names = tilt_faces(servo_lim, push_lim)

        self.ball_normals, self.ball_ratio = ball_polytope(ball_facets)

        if not (is_real(thrust_min) and math.isfinite(thrust_min)):
            raise ValueError(f"thrust_min must be a finite number of newtons, got {thrust_min!r}")
        if not 0 <= thrust_min < self.ball_ratio * float(self.thrust_max.min()):
            raise ValueError(
                f"thrust_min must be in [0, {self.ball_ratio * self.thrust_max.min():.4g}) N "
                f"(rho T_max), got {thrust_min!r}"
            )
        self.thrust_min = float(thrust_min)
        if not (is_real(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be a positive number, got {tolerance!r}")
        self.tolerance = float(tolerance)
        if not (is_real(hold_thrust) and hold_thrust >= 0):
            raise ValueError(f"hold_thrust must be >= 0 N, got {hold_thrust!r}")
        self.hold_thrust = float(hold_thrust)
        if not (is_real(continuity) and math.isfinite(continuity) and continuity >= 0):
            raise ValueError(f"continuity must be a finite number >= 0, got {continuity!r}")
        self.continuity = float(continuity)
        for name, value in (("servo_rate", servo_rate), ("thrust_rate", thrust_rate)):
            if value is not None and not (is_real(value) and value > 0 and value < math.inf):
                raise ValueError(f"{name} must be None or a positive finite number, "
                                 f"got {value!r}")
        if not (is_real(dt) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if lift_floor is not None and not (
                is_real(lift_floor) and 0 < lift_floor < math.inf):
            raise ValueError(f"lift_floor must be None or a positive finite number of newtons, "
                             f"got {lift_floor!r}")
        self.lift_floor = None if lift_floor is None else float(lift_floor)
        if not isinstance(failure_priority, bool):
            raise ValueError(f"failure_priority must be True or False, got {failure_priority!r}")
        self.failure_priority = failure_priority
        self.servo_rate = None if servo_rate is None else float(servo_rate)
        self.thrust_rate = None if thrust_rate is None else float(thrust_rate)
        self.dt = float(dt)
        self.rate = servo_rate is not None or thrust_rate is not None
        # Per-period steps, less 1e-9 relative so that round-off never takes a command past them.
        self.servo_step = (math.inf if servo_rate is None
                           else self.servo_rate * self.dt * (1 - RATE_SHRINK))
        self.thrust_step = (math.inf if thrust_rate is None
                            else self.thrust_rate * self.dt * (1 - RATE_SHRINK))
        # The fast path's answer is taken only if no angle moves further than this from the
        # previous answer's (nor beyond the rate limits); else the QPs (continuity) answer.
        self.step_check = self.continuity > 0.0 or self.rate
        self.accept_angle = min(ACCEPT_ANGLE if self.continuity > 0.0 else math.inf,
                                self.servo_step)
        self.accept_thrust = self.thrust_step
        self.continuity_scale = np.array(self.thrust_max, dtype=float)
        self.continuity_floor = THRUST_FLOOR * self.continuity_scale
        self.continuity_scale.setflags(write=False)
        self.continuity_floor.setflags(write=False)
        self.soft_hold = [SOFT_HOLD * float(t) for t in self.thrust_max]
        self.rate_labels = rate_labels(self.n_rotors)

        # Scalars for the per-call Python.
        self.tmax = [float(t) for t in self.thrust_max]
        self.servo_lim = [(float(lo), float(hi)) for lo, hi in servo_lim]
        self.push_lim = [(float(lo), float(hi)) for lo, hi in push_lim]
        self.demand_cap = DEMAND_CAP * float(self.thrust_max.sum())
        self.tmax_sum = float(self.thrust_max.sum())

        self.faces_py = [[tuple(map(float, g)) for g in normals] for normals in self.face_normals]
        self.inv_kf = 1.0 / self.kf
        self.inv_tmax = [1.0 / t for t in self.tmax]
        self.idle_thrust = [IDLE * t for t in self.tmax]  # N
        self.zeros = np.zeros(self.n_rotors)  # the angles held without a previous answer
        self.zeros.setflags(write=False)

        # For the compiled `tiltquad.allocation.answer.finish_kernel`: per rotor T_max,
        # 1 / T_max, the soft hold, the idle thrust, the tilt face count and normals; the
        # scalars; the labels of the limits found by slack, by code (SLACK_KINDS per rotor).
        n = self.n_rotors
        rotor = np.zeros((n, FINISH_COLUMNS))
        labels: list[str | None] = [None] * (SLACK_KINDS * n)
        for i in range(n):
            faces = self.face_normals[i]
            rotor[i, :5] = (self.tmax[i], self.inv_tmax[i], self.soft_hold[i],
                            self.idle_thrust[i], len(faces))
            rotor[i, 5:5 + faces.size] = faces.ravel()
            labels[SLACK_KINDS * i] = f"thrust_min[{i}]"
            labels[SLACK_KINDS * i + 1] = f"thrust_max[{i}]"
            for k, name in enumerate(self.face_names[i]):
                labels[SLACK_KINDS * i + 2 + k] = f"{name}[{i}]"
        rotor.setflags(write=False)
        self.finish_rotor = rotor
        self.finish_scalars = np.array([self.hold_thrust, self.inv_kf, self.thrust_min,
                                        self.tolerance])
        self.finish_scalars.setflags(write=False)
        self.slack_labels = labels
        self.slack_codes = np.zeros(SLACK_KINDS * n, dtype=np.int64)  # scratch
