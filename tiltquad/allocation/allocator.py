"""The `Allocator` facade: its arguments, the cache of precomputations per set of healthy
rotors, and `Allocator.allocate`, which runs the layers in order (docs/allocation.md,
"Layers"):

1. the pseudo-inverse, accepted inside the exact limits (`tiltquad.allocation.pinv`);
2. otherwise the QPs (`tiltquad.allocation.qp`), with the continuity term when the previous
   answer is given (`tiltquad.allocation.continuity`) and the lift floor when ``up`` is
   (`tiltquad.allocation.lift`);
3. then, with rate limits, the rate-aware step (`tiltquad.allocation.rates`);

each layer's thrust vectors turned into the `Allocation` by `tiltquad.allocation.answer`.
`Allocator.fast_path` and `Allocator.answer_from_fast_path` give compiled callers layer 1.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import mujoco
import numpy as np

from ..model import RotorGeometry, rotor_geometry
from .answer import WRENCH_COMPONENTS, Allocation, finish, pinv_answer
from .continuity import continuity_term
from .lift import lift_floor as apply_lift_floor
from .pinv import ANGLE_UNDEFINED, LIMIT_BROKEN, STEP_TOO_FAR, FastPath, alloc_pinv_arrays
from .priority import allocate_failed
from .problem import Problem
from .qp import active_rows, layer2, layer2_plain, remember_normal, separated
from .rates import rate_step
from .settings import Settings

DEFAULT_TILT_MARGIN = math.radians(5.0)
"""Default angle kept clear of every hinge limit, rad (5 deg: away from the gimbal's singular
horizontal thrust, where the servo angle is ill defined)."""

_FLOAT64 = np.dtype(np.float64)


def _setting(name: str, doc: str) -> property:
    """A read-only attribute of the allocator: its `Settings` field ``name``."""
    return property(lambda self: getattr(self._settings, name), doc=doc)


class Allocator:
    """Wrench -> tilt angles and rotor speeds for a tiltquad (docs/allocation.md for the math).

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
            answer is given (`tiltquad.allocation.continuity`; relative to the unit weight of
            the squared force error, N^2; 0: off, the answers of independent calls).
        servo_rate: slew-rate limit of both hinges of every rotor, rad/s (None: none). A
            hobby servo: 0.1 s per 60 deg, about 10 rad/s.
        thrust_rate: rate limit of each rotor's thrust, N/s (None: none). Consistent with the
            model's 30 ms first-order rotor lag: T_max / 0.03 s = 667 N/s.
        dt: the period between consecutive calls, s (the control period: 1 ms in
            ``tiltquad.sim``), for the rate limits.
        lift_floor: L_f, N (None: off, the default). With ``up`` given to
            :meth:`allocate`, a saturated answer keeps at least min(demanded lift, L_f, the
            largest attainable lift) of force along ``up`` before the torque is met
            (`tiltquad.allocation.lift`). The vehicle's weight m g, or a little more, keeps it
            in the air when the demand is out of reach; feasible demands are unaffected.
        failure_priority: with failed rotors, a demand out of reach is allocated in the order
            lift floor, roll/pitch torque, force, yaw torque (`tiltquad.allocation.priority`;
            default); False: the order of the intact vehicle (lift floor, torque, force).
            Not with rate limits.

    Raises:
        TypeError: ``model_or_geometry`` is neither a ``mujoco.MjModel`` nor a
            ``RotorGeometry`` (a path: load it with `tiltquad.model.load_model`).
        ValueError: a negative or non-finite ``tilt_margin``, one that leaves no tilt range, a
            ``thrust_min`` outside [0, rho T_max), an unknown rotor index in ``failed``, an
            unknown ``ball_facets``, a non-positive ``tolerance`` / negative ``hold_thrust``, a
            negative or non-finite ``continuity``, a non-positive or non-finite rate or
            ``dt``, a ``lift_floor`` that is not None or a positive finite number, a
            ``failure_priority`` that is not a bool. The message names the value.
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
        failure_priority: bool = True,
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
        self._settings = Settings(
            geometry, tilt_margin=tilt_margin, thrust_min=thrust_min, ball_facets=ball_facets,
            tolerance=tolerance, hold_thrust=hold_thrust, continuity=continuity,
            servo_rate=servo_rate, thrust_rate=thrust_rate, dt=dt, lift_floor=lift_floor,
            failure_priority=failure_priority)
        self._problems: dict[frozenset[int], Problem] = {}
        self.failed: tuple[int, ...] = tuple(sorted(self._check_failed(failed)))
        """Rotors failed by default."""
        self._default = self._problem(frozenset(self.failed))

    geometry = _setting("geometry", "The rotor geometry every number comes from.")
    n_rotors = _setting("n_rotors", "Number of rotors n.")
    wrench_matrix = _setting("wrench_matrix", "A, shape (6, 3n): [u; tau_b] = A f (read-only).")
    thrust_max = _setting("thrust_max", "T_max, shape (n,), N.")
    kf = _setting("kf", "k_f, N / (rad/s)^2: T = k_f omega^2.")
    tilt_margin = _setting("tilt_margin", "Angle kept clear of every hinge limit, rad.")
    servo_limits = _setting(
        "servo_limits", "Effective servo range per rotor [lo, hi] (joint range in "
        "[-pi/2, pi/2], less the margin), shape (n, 2), rad.")
    push_limits = _setting("push_limits", "Effective push range per rotor, shape (n, 2), rad.")
    ball_normals = _setting(
        "ball_normals", "Polytope facet normals, shape (K, 3): the QPs' thrust set is inside "
        "the ball and contains ``ball_ratio`` times it.")
    ball_ratio = _setting("ball_ratio", "rho of the thrust polytope (`ball_polytope`).")
    thrust_min = _setting("thrust_min", "T_min of a healthy rotor, N.")
    tolerance = _setting("tolerance", "Largest residual component of a feasible answer, N, N m.")
    hold_thrust = _setting("hold_thrust", "Below this thrust (N) an angle is held.")
    continuity = _setting("continuity", "mu, the weight of the continuity term (0: off).")
    lift_floor = _setting("lift_floor", "L_f, N, or None (`tiltquad.allocation.lift`).")
    failure_priority = _setting("failure_priority", "Whether failed rotors get the failure "
                                "priorities (`tiltquad.allocation.priority`).")
    servo_rate = _setting("servo_rate", "Hinge slew-rate limit, rad/s, or None.")
    thrust_rate = _setting("thrust_rate", "Thrust rate limit, N/s, or None.")
    dt = _setting("dt", "The period between consecutive calls, s (for the rate limits).")

    # Private names the white-box tests read (the public form of the rest: `fast_path`).
    _face_normals = _setting("face_normals", "Per rotor its tilt half-space normals (f, 3).")
    _zeros = _setting("zeros", "n zeros (read-only): the angles held without a previous answer.")

    # ---------------------------------------------------------------------------------------

    def _check_failed(self, failed: Iterable[int]) -> frozenset[int]:
        out = set()
        n = self._settings.n_rotors
        for i in failed:
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                raise ValueError(f"failed rotor index must be an int, got {i!r}")
            if not 0 <= i < n:
                raise ValueError(f"failed rotor index {i!r} out of range: rotors are 0..{n - 1}")
            out.add(int(i))
        return frozenset(out)

    def _problem(self, failed: frozenset[int]) -> Problem:
        """The precomputation for the healthy rotors of ``failed``'s complement (cached)."""
        problem = self._problems.get(failed)
        if problem is None:
            problem = self._problems[failed] = Problem(self._settings, failed)
        return problem

    def _problem_of(self, failed: Iterable[int] | None) -> Problem:
        """``failed`` checked (None: the default set) and its precomputation."""
        if failed is None:
            return self._default
        return self._problem(self._check_failed(failed))

    def attainable_rank(self, failed: Iterable[int] = ()) -> int:
        """Rank of the wrench map of the healthy rotors (6: the wrench set is 6-D)."""
        return self._problem(self._check_failed(failed)).rank

    def fast_path(self, failed: Iterable[int] | None = None) -> FastPath | None:
        """Layer 1 of a set of healthy rotors for a compiled caller of
        `tiltquad.allocation.pinv.alloc_pinv` (the kernel `allocate` runs).

        Args:
            failed: the failed rotors (0-based); None: the allocator's default ``failed``.

        Returns:
            The `FastPath` (read-only arrays, shared by every call), or None when that rotor
            set has no fast path (no healthy rotor, or a wrench map of rank < 6).

        Raises:
            ValueError: ``failed`` names an unknown rotor.
        """
        return self._problem_of(failed).fast_path

    def answer_from_fast_path(
        self,
        failed: Iterable[int] | None,
        margin: float,
        w: np.ndarray,
        big: np.ndarray,
        cmd: np.ndarray,
    ) -> Allocation:
        """The `Allocation` of a fast-path kernel call that returned
        `tiltquad.allocation.pinv.ACCEPTED`: the answer `allocate` gives for that demand.

        Args:
            failed: the failed rotors of the `FastPath` used (None: the default).
            margin: the kernel's value.
            w: the demand, shape (6,), N and N m.
            big, cmd: the kernel's outputs, shapes (rows of ``FastPath.matrix``,) and (4 n,).
                ``w``, ``big`` and ``cmd`` become the answer's storage and are made read-only
                (pass copies to reuse buffers); ``cmd``'s held angles of failed rotors are
                clipped to their ranges.

        Raises:
            ValueError: ``failed`` names an unknown rotor or a set without a fast path, or an
                array is not a float64 array of its shape.
        """
        problem = self._problem_of(failed)
        if problem.fast_path is None:
            raise ValueError(f"rotor set with failed {problem.failed} has no fast path")
        n = self._settings.n_rotors
        for name, value, shape in (("w", w, (6,)), ("big", big, (problem.fast_matrix.shape[0],)),
                                   ("cmd", cmd, (4 * n,))):
            if not isinstance(value, np.ndarray):
                raise ValueError(f"{name} must be a float64 array of shape {shape}, got "
                                 f"{type(value).__name__} {value!r}")
            if value.dtype != _FLOAT64 or value.shape != shape:
                raise ValueError(f"{name} must be a float64 array of shape {shape}, got "
                                 f"{value.dtype} of shape {value.shape}")
        return pinv_answer(problem, float(margin), w, big, cmd)

    # ---------------------------------------------------------------------------------------

    def allocate(
        self,
        wrench: Sequence[float] | np.ndarray,
        previous: Allocation | None = None,
        failed: Iterable[int] | None = None,
        *,
        up: Sequence[float] | np.ndarray | None = None,
        layer1: tuple[int, float, np.ndarray, np.ndarray] | None = None,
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
                then a saturated answer keeps the lift floor (`tiltquad.allocation.lift`).
                None (the default), or without ``lift_floor``: the answer does not depend on
                it.
            layer1: layer 1's result for this demand, ``previous`` and rotor set when the
                caller made it already (the flight loop, `tiltquad.allocation.pinv.alloc_pinv`
                on `fast_path`): (code, value, big, cmd); the arrays become the answer's (the
                caller does not write them afterwards). None: layer 1 is evaluated here.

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
        s = self._settings
        if previous is not None:
            hold_servo, hold_push = previous.servo, previous.push
        else:
            hold_servo = hold_push = s.zeros

        fp = problem.fast_path
        cap = s.demand_cap
        if fp is None or max(wl) > cap or min(wl) < -cap:
            if problem.nh == 0:
                return finish(s, w, [0.0] * (3 * s.n_rotors), problem, hold_servo, hold_push,
                              "pinv", "")
            return self._qp(w, wl, problem, hold_servo, hold_push, previous=previous,
                            lift=lift)

        # Layer 1: pseudo-inverse, accepted inside the exact limits (one compiled call; the
        # demand is within the cap).
        nf = fp.n_f
        if layer1 is not None:
            code, value, big, cmd = layer1
        else:
            matrix, rotors, nf, hold, tmin, inv_kf, check, angle, thrust, _ = fp
            big = np.empty(matrix.shape[0])
            cmd = np.empty(4 * s.n_rotors)
            step_check = previous is not None and check
            code, value = alloc_pinv_arrays(
                w, matrix, rotors, nf, hold_servo, hold_push, hold, tmin, inv_kf, step_check,
                angle, thrust, previous.thrust if step_check else s.zeros, big, cmd)
        if code == LIMIT_BROKEN:  # by `value` (/ T_max): the QPs
            return self._qp(w, wl, problem, hold_servo, hold_push, big.tolist(), value,
                            previous, lift)
        if code == ANGLE_UNDEFINED:  # an angle to hold: the general path
            return finish(s, w, big[:nf].tolist(), problem, hold_servo, hold_push, "pinv", "")
        margin = value
        if code == STEP_TOO_FAR:  # from the previous answer: the QPs
            answer = self._qp(w, wl, problem, hold_servo, hold_push, big.tolist(), 0.0,
                              previous, lift)
            if answer.feasible or s.rate:
                return answer
            # Inside the exact balls but not the QPs' polytopes: the verdict is the
            # pseudo-inverse's (feasible), and so is the answer.
        # At full rank A A^+ = I: the residual is round-off, the answer feasible.
        return pinv_answer(problem, margin, w, big, cmd)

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
        if self._settings.lift_floor is None:
            return None
        return np.array([x / norm, y / norm, z / norm])

    def _qp(
        self,
        w: np.ndarray,
        wl: list[float],
        problem: Problem,
        hold_servo: np.ndarray,
        hold_push: np.ndarray,
        bl: list[float] | None = None,
        violation: float = 0.0,
        previous: Allocation | None = None,
        lift: np.ndarray | None = None,
    ) -> Allocation:
        """Layers 2 and 3 for the demand ``w`` (6,) (``wl``: as a list) over ``problem``'s
        rotors: the QPs (a) exact, (b) torque first, (c) weighted, with the continuity term
        when ``previous`` is given and the lift floor when ``lift`` (the unit up axis, body
        frame) is given; then the rate step if the allocator has rate limits.

        The answer is: (a)'s if the demand is feasible, else (b)'s if the torque is attainable,
        else (c)'s (`tiltquad.allocation.qp`: the order of trying is a speed matter).
        ``bl``: the pseudo-inverse's `FastPath.matrix` product, if made (its f is the answer
        if every QP fails); ``violation``: a lower bound of its largest violation / T_max.
        ``hold_servo``, ``hold_push``: the angles held where undefined.
        """
        s = self._settings
        wq = w
        peak = max(map(abs, wl))
        if peak > s.demand_cap:
            wq = w * (s.demand_cap / peak)
        # ---- failed rotors: the failure priorities (`tiltquad.allocation.priority`) ----
        if problem.failed and s.failure_priority and not s.rate:
            prioritised = allocate_failed(s, w, wq, problem, hold_servo, hold_push, previous,
                                          lift)
            if prioritised is not None:
                return prioritised
        # ----
        if previous is None:  # the hot path: no continuity term, no rate limits
            answer, step = layer2_plain(s, wq, wl, w, peak, problem, violation)
            if answer is None:  # every QP failed (not expected): the clipped pinv answer
                fl = bl[: problem.n_f] if bl is not None else [0.0] * (3 * s.n_rotors)
                return finish(s, w, fl, problem, hold_servo, hold_push, "qp", "fallback")
            if lift is not None and step != "exact":
                answer, step = apply_lift_floor(s, answer, step, wq, problem, lift, None)
            return finish(
                s, w, answer[0] if not problem.failed else problem.full_f(answer[0]),
                problem, hold_servo, hold_push, "qp", step, active_rows(answer))
        cont = None
        if problem.mu > 0.0:
            cont = continuity_term(s, previous, problem)
            answer, step = layer2(s, wq, wl, w, peak, problem, violation, cont,
                                  separated=separated(wq, peak, previous, problem))
            if answer is not None and step != "exact":
                remember_normal(answer, step, wq, problem)
        else:
            answer, step = layer2_plain(s, wq, wl, w, peak, problem, violation)
        if lift is not None and answer is not None and step != "exact":
            answer, step = apply_lift_floor(s, answer, step, wq, problem, lift, cont)
        # Continuity: nearly idle rotors of a saturated answer keep their previous angles
        # (never in an exact answer, whose verdict it could change).
        soft = cont is not None and step != "exact"
        if answer is None:  # every QP failed (not expected): the clipped pseudo-inverse answer
            fl = bl[: problem.n_f] if bl is not None else [0.0] * (3 * s.n_rotors)
            step, rows = "fallback", None
        else:
            fl = answer[0] if not problem.failed else problem.full_f(answer[0])
            rows = active_rows(answer)
        if s.rate and problem.nh:
            rated = rate_step(s, w, wq, wl, peak, problem, previous, fl, step, cont, soft)
            if rated is not None:
                return rated
        return finish(s, w, fl, problem, hold_servo, hold_push, "qp", step, rows, soft)

    def _finish(
        self,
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
        """`tiltquad.allocation.answer.finish` with this allocator's settings: the answer for
        the thrust vectors ``fl`` (3n floats, N)."""
        return finish(self._settings, w, fl, problem, hold_servo, hold_push, stage, qp_step,
                      qp_active, soft_hold, boxes)
