"""Compiled flight chunks: many control steps of `tiltquad.sim.simulate` in one numba call.

Why: with the controller, the allocator's fast path, the plant's I/O and the log row each
compiled (`tiltquad.control._fused`, `tiltquad._kernels.alloc_pinv`, `tiltquad._plant_kernels`,
`tiltquad._record`) but called from Python, a MuJoCo control step spends most of its time in the
Python between those calls (docs/control.md): the reference samples, the result tuples, the
`Allocation` and `ActuatorCommand` objects, the plant's method calls. `fly_chunk` runs the same
calls in the same order from compiled code, MuJoCo's ``mj_step`` included (called through its C
entry point, see `mj_step_address`), so a chunk of steps costs what its arithmetic costs. It
flies the paper plant (`tiltquad.plants.PaperPlant`, its compiled RK4 step) the same way.

What a chunk does, per control step k (the body of `simulate`'s loop, no equation of its own):
the reference samples at t = k dt (`tiltquad.trajectories.Cosine` or ``Constant``), the
rotational and translational controller steps (AFTNC or ANC, the fused kernels), the log row
and the exit checks (`tiltquad._record.record_step`), the allocator's layer 1 (the
pseudo-inverse answer accepted inside the exact limits), the actuator commands into
``data.ctrl``, the MuJoCo-only log columns, and the plant's physics steps with their applied
forces and checks (on the paper plant: the wrench held over its RK4 step).

It stops and hands the step back to Python (which finishes it with the ordinary code and the
same arithmetic) whenever the step needs anything else: an exit code from the log row, a
demand the pseudo-inverse answer cannot take (the QPs), a physics step that needs contact
detection, or a MuJoCo step that failed (a diverged state, or a warning in strict mode).
`simulate` runs chunks only between the steps where something happens outside the control law
(faults, the ring buffer, the P excitation samples, progress calls), and only while the
allocation is not saturated. Same inputs, same bits:
`tests/test_flight_chunks.py` compares whole flights with and without chunks.

MuJoCo from compiled code: ``mj_step`` is called outside the bindings, so an ``mju_error``
inside it (which the bindings turn into ``mujoco.FatalError``) would end the process with
MuJoCo's message instead. Chunks therefore run only on a model whose step `check_step` has
just taken through the bindings, with contact detection off (no contact buffers to overflow)
and no ``mjcb_*`` callback installed (a Python callback that raised could not unwind through
compiled code).
"""

from __future__ import annotations

import ctypes
import glob
import os

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from . import _kernels, _record
from . import _plant_kernels as kern
from .control import _fused

#: Why a chunk returned (``info[0]``); ``info[1]`` is then the step k it stopped at.
DONE = 0  #: steps [k0, kend) done; state of step kend in ``sv``
RECORDED = 1  #: step k's controller and log row done (exit code, value in info[2], value)
IN_PLANT = 2  #: step k done up to its physics step info[2], which needs contact detection
PLANT_FAILED = 3  #: step k's physics step info[2] failed with `after_step` status info[3]

#: Reference kinds of `reference_args`.
COSINE, CONSTANT = 0, 1


@intrinsic
def _call_step(typingctx, fn, model, data):
    """``(*fn)(model, data)`` for a C function ``void f(const mjModel*, mjData*)``; fn, model,
    data are addresses (integers), so a compiled caller can be cached (no address is baked
    into the code)."""
    sig = types.void(types.intp, types.intp, types.intp)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def _mj_steps(fn, model, data, count):
    """``count`` calls of the C function at ``fn`` on (model, data) (the self-check)."""
    for _ in range(count):
        _call_step(fn, model, data)


_ADDRESS: list[int | None] = []
_NOLOAD = getattr(os, "RTLD_NOLOAD", 0)


def mj_step_address() -> int | None:
    """Address of ``mj_step`` in the MuJoCo library the ``mujoco`` package loaded, or None if
    it cannot be found (then `simulate` runs without chunks).

    The library is opened by its path in the package directory with ``RTLD_NOLOAD`` where
    the platform has it: only the copy the bindings already loaded is found, never a second
    one."""
    if not _ADDRESS:
        import mujoco

        address = None
        folder = os.path.dirname(mujoco.__file__)
        for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
            for path in sorted(glob.glob(os.path.join(folder, pattern))):
                try:
                    lib = ctypes.CDLL(path, mode=ctypes.DEFAULT_MODE | _NOLOAD)
                    address = ctypes.cast(lib.mj_step, ctypes.c_void_p).value
                except (OSError, AttributeError):
                    continue
                break
            if address:
                break
        _ADDRESS.append(address)
    return _ADDRESS[0]


def check_step(model, data) -> bool:
    """Whether the compiled ``mj_step`` call gives the bindings' ``mujoco.mj_step`` to the
    bit: two copies of ``data`` take three steps each way (``data`` itself is untouched).
    False, without a compiled call, if the bindings' steps raise (e.g. an invalid option:
    the flight in Python then reports it)."""
    import mujoco

    fn = mj_step_address()
    if fn is None:
        return False
    a, b = mujoco.MjData(model), mujoco.MjData(model)
    for copy in (a, b):
        mujoco.mj_copyData(copy, model, data)
    try:
        for _ in range(3):
            mujoco.mj_step(model, a)
    except Exception:
        return False
    _mj_steps(fn, model._address, b._address, 3)
    return all(np.array_equal(getattr(a, name), getattr(b, name))
               for name in ("qpos", "qvel", "act", "qacc", "time")) and bool(a.time > data.time)


def reference_args(trajectory: object) -> tuple[int, np.ndarray] | None:
    """(kind, params (4, 3)) of a trajectory a chunk can sample: a `Cosine` (its parameters)
    or a `Constant` (the value in row 0); None for any other trajectory."""
    from .trajectories import Constant, Cosine

    if type(trajectory) is Cosine:
        return COSINE, np.array(trajectory._params, dtype=float)  # type: ignore[attr-defined]
    if type(trajectory) is Constant:
        params = np.zeros((4, 3))
        params[0] = np.asarray(trajectory.value, dtype=float)
        return CONSTANT, params
    return None


@njit(cache=True)
def _sample(kind, params, t, rows):
    if kind == COSINE:
        _kernels.cosine_sample(t, params, rows)
    else:
        for i in range(3):
            rows[0, i] = params[0, i]
            rows[1, i] = 0.0
            rows[2, i] = 0.0


@njit(cache=True)
def _mujoco_step(j, sv, rot_out, tra_out, info, fast_matrix, fast_rotors, nf, hold_thrust,
                 tmin, inv_kf, step_check, accept_angle, accept_thrust, cap, prev, prev_big,
                 cur, big, scal, w, a_margin, a_feasible, a_residual, a_speed, l_quat, l_servo,
                 l_push, l_thrust, qpos, act, quat_adr, servo_adr, push_adr, thrust_adr, ctrl,
                 rotor, kf, fn, m_addr, d_addr, n_sub, qpos_free, qvel_free, xfrc, inertia,
                 work, warnings):
    """The rest of a MuJoCo control step after the log row: the allocator's layer 1, the
    commands, the MuJoCo log columns of row j, the physics steps (new state into sv).
    Returns 0, or the reason to stop (info[2], info[3] set)."""
    n = prev.shape[0] // 4
    # The allocator's layer 1 (Allocator.allocate), for a demand within its cap.
    peak = 0.0
    for i in range(3):
        w[i] = tra_out[_fused.OUT_CMD + i]
        w[3 + i] = rot_out[_fused.OUT_CMD + i]
    for i in range(6):
        peak = max(peak, abs(w[i]))
    if not peak <= cap:
        info[2] = _record.OK
        return RECORDED
    check = step_check and scal[0] != 0.0
    held, margin = _kernels.alloc_pinv(
        w, fast_matrix, fast_rotors, nf, prev[2 * n:3 * n], prev[3 * n:], hold_thrust, tmin,
        inv_kf, check, accept_angle, accept_thrust, prev[:n], big, cur)
    if held != 0:  # the QPs or the general path: Python
        info[2] = _record.OK
        return RECORDED
    speed = cur[n:2 * n]
    if kern.set_controls(ctrl, cur[2 * n:3 * n], cur[3 * n:], speed, rotor, kf) != 0:
        info[2] = _record.OK  # not expected: Python names the bad value
        return RECORDED
    prev[:] = cur
    prev_big[:] = big
    scal[0], scal[1] = 1.0, margin
    scal[2:8] = w
    a_margin[j] = margin
    a_feasible[j] = True
    for i in range(6):
        a_residual[j, i] = big[nf + 6 + i]
    for i in range(4):
        l_quat[j, i] = qpos[quat_adr + i]
    for i in range(n):
        l_servo[j, i] = qpos[servo_adr[i]]
        l_push[j, i] = qpos[push_adr[i]]
        l_thrust[j, i] = act[thrust_adr[i]]
        a_speed[j, i] = speed[i]
    # The plant's control period: n_sub physics steps (MujocoPlant.step).
    for s in range(n_sub):
        if kern.before_step(qpos_free, qvel_free, xfrc, inertia, work) != 0:
            info[2] = s  # contact detection needed: Python switches it on
            return IN_PLANT
        _call_step(fn, m_addr, d_addr)
        status = kern.after_step(qpos_free, qvel_free, warnings, work, sv)
        if status != kern.OK:
            info[2], info[3] = s, status
            return PLANT_FAILED
    return 0


@njit(cache=True)
def fly_chunk(k0, kend, base, dt, sv, ref_kind, ref_params, rot_a, rot_n, tra_a, tra_n,
              rot_out, tra_out, cols, has_p, pitch_limit, runaway, mujoco, paper, info):
    """Control steps k0 ... kend - 1 of `tiltquad.sim.simulate` (module docstring); returns
    the value of the exit check at a RECORDED stop (0.0 otherwise) and writes
    info = [reason, k, code or physics step, after_step status].

    sv (15,): the state of step k0 on entry (xi, xi_dot, eta, eta_dot, omega_b), of the step
    it stopped at on return (the paper plant: its first 12 entries are the plant's x, stepped
    in place). rot_a / rot_n: the AFTNC / ANC rotational step's arguments (the other None),
    tra_a / tra_n likewise. cols: `record_step`'s 17 log columns; row j = k - base.

    mujoco: None, or for a `MujocoPlant` through an `Allocator` the arguments of
    `_mujoco_step` after ``info``: the allocator's fast path (prev (4 n), prev_big: the last
    allocation's [thrust; speed; servo; push] and `alloc_pinv` vector; cur, big: scratch;
    scal = [a previous allocation exists (0/1), its margin, its demand (6)]; w: scratch),
    the allocation and MuJoCo log columns, and the plant's MuJoCo views, ``work`` vector
    (`tiltquad._plant_kernels`) and addresses (``mj_step``, model, data). paper: None, or
    for a `tiltquad.plants.PaperPlant` (h, substeps, its `_kernels.paper_rk4` constants).
    """
    ref = np.empty((2, 3, 3))
    for k in range(k0, kend):
        j = k - base
        t = k * dt
        info[1] = k
        _sample(ref_kind[0], ref_params[0], t, ref[0])
        _sample(ref_kind[1], ref_params[1], t, ref[1])
        xi, xi_dot, eta, eta_dot = sv[0:3], sv[3:6], sv[6:9], sv[9:12]
        if rot_a is not None:
            _fused.aftnc_rot_step(eta, eta_dot, ref[0, 0], ref[0, 1], ref[0, 2], *rot_a)
        if rot_n is not None:
            _fused.anc_rot_step(eta, eta_dot, ref[0, 0], ref[0, 1], ref[0, 2], *rot_n)
        if tra_a is not None:
            _fused.aftnc_tra_step(xi, xi_dot, eta, ref[1, 0], ref[1, 1], ref[1, 2], *tra_a)
        if tra_n is not None:
            _fused.anc_tra_step(xi, xi_dot, eta, ref[1, 0], ref[1, 1], ref[1, 2], *tra_n)
        code, value = _record.record_step(j, xi, xi_dot, eta, eta_dot, xi, eta, rot_out,
                                          tra_out, *cols, has_p, pitch_limit, runaway)
        if code != _record.OK:
            info[0], info[2] = RECORDED, code
            return value
        if mujoco is not None:
            reason = _mujoco_step(j, sv, rot_out, tra_out, info, *mujoco)
            if reason != 0:
                info[0] = reason
                return 0.0
        if paper is not None:  # PaperPlant.step: the wrench held over the control period
            _kernels.paper_rk4(sv[:12], t, paper[0], paper[1],
                               tra_out[_fused.OUT_CMD:_fused.OUT_CMD + 3],
                               rot_out[_fused.OUT_CMD:_fused.OUT_CMD + 3], *paper[2:])
    info[0], info[1] = DONE, kend
    return 0.0


_CALLBACK_GETTERS: list = []


def _mujoco_callbacks() -> bool:
    """Whether any of MuJoCo's global ``mjcb_*`` callbacks is installed."""
    if not _CALLBACK_GETTERS:
        import mujoco

        _CALLBACK_GETTERS.extend(getattr(mujoco, name) for name in dir(mujoco)
                                 if name.startswith("get_mjcb_"))
    return any(get() is not None for get in _CALLBACK_GETTERS)


def _patched(obj: object) -> bool:
    """Whether an instance attribute of ``obj`` shadows a method of its class."""
    cls = type(obj)
    return any(callable(getattr(cls, name, None)) for name in getattr(obj, "__dict__", ()))


class Chunks:
    """`fly_chunk` bound to one flight: the controller's, allocator's, plant's and log's
    arrays, gathered once. Build it with `Chunks.build` (None when the flight has anything a
    chunk does not do); `simulate` calls `run` between the steps it handles itself."""

    def __init__(self, plant, controller, allocator, reference_parts, columns, has_p: bool,
                 pitch_limit: float, runaway: float, log) -> None:
        from .control.aftnc import RotationalAFTNC, TranslationalAFTNC

        rot, tra = controller.rotational, controller.translational
        is_a = isinstance(rot, RotationalAFTNC), isinstance(tra, TranslationalAFTNC)
        self._plant, self._allocator = plant, allocator
        self._sv = np.empty(15)
        self._info = np.zeros(4, dtype=np.int64)
        self._last = None  # the Allocation made from prev (to tell if Python made a newer one)
        kinds = np.array([reference_parts[0][0], reference_parts[1][0]], dtype=np.int64)
        params = np.stack([reference_parts[0][1], reference_parts[1][1]])
        self._head = (kinds, params,
                      rot._fused_args if is_a[0] else None, None if is_a[0] else rot._args,
                      tra._fused_args if is_a[1] else None, None if is_a[1] else tra._args,
                      rot._out, tra._out, tuple(columns), has_p, pitch_limit, runaway)
        mujoco = paper = None
        if allocator is not None:  # a MujocoPlant
            problem = allocator._default
            n, nf = allocator.n_rotors, problem.n_f
            self._problem, self._n = problem, n
            self._prev, self._cur = np.zeros(4 * n), np.empty(4 * n)
            rows = problem.fast_matrix.shape[0]
            self._prev_big, self._big = np.zeros(rows), np.empty(rows)
            self._scal = np.zeros(8)
            mujoco = (problem.fast_matrix, problem.fast_rotor_array, nf, allocator.hold_thrust,
                      allocator.thrust_min, allocator._inv_kf, allocator._step_check,
                      allocator._accept_angle, allocator._accept_thrust,
                      allocator._demand_cap, self._prev, self._prev_big, self._cur, self._big,
                      self._scal, np.empty(6), log.alloc_margin, log.alloc_feasible,
                      log.alloc_residual, log.rotor_speed, log.quat, log.servo, log.push,
                      log.thrust) + plant._compiled_args(mj_step_address())
        else:  # a PaperPlant
            paper = (plant.dt / plant.substeps, plant.substeps, *plant._consts)
        self._tail = (mujoco, paper, self._info)

    @classmethod
    def build(cls, plant, controller, allocator, reference, columns, has_p: bool,
              pitch_limit: float, runaway: float, log) -> Chunks | None:
        """The chunks of this flight, or None unless it flies the AFTNC (compiled,
        low-rank) or ANC controllers along a `Reference` of `Cosine` / ``Constant``
        trajectories, either on a `PaperPlant` or on a `MujocoPlant` through an `Allocator`
        with a healthy fast path and a MuJoCo library whose ``mj_step`` the chunks can call
        (`check_step`). Compiles (first flight on a machine) or loads the chunk kernel."""
        from .allocation import Allocator
        from .control import SixDofController
        from .control.aftnc import RotationalAFTNC, TranslationalAFTNC
        from .control.anc import RotationalANC, TranslationalANC
        from .plants import PaperPlant
        from .trajectories import Reference

        if type(controller) is not SixDofController:  # a subclass may change update()
            return None

        if type(plant) is PaperPlant:
            if allocator is not None:
                return None
        elif type(allocator) is not Allocator or type(plant).__name__ != "MujocoPlant":
            return None
        rot, tra = controller.rotational, controller.translational
        if any(map(_patched, (plant, allocator, controller, rot, tra))):
            return None  # a method replaced on the instance (a test's spy): Python calls it
        if not ((type(rot) is RotationalAFTNC and rot.compiled and rot._fused_args is not None)
                or type(rot) is RotationalANC):
            return None
        if not ((type(tra) is TranslationalAFTNC and tra.compiled
                 and tra._fused_args is not None) or type(tra) is TranslationalANC):
            return None
        if type(reference) is not Reference:
            return None
        parts = reference_args(reference.attitude), reference_args(reference.position)
        if None in parts:
            return None
        if allocator is not None:
            from .mujoco_plant import MujocoPlant

            if type(plant) is not MujocoPlant:
                return None
            problem = allocator._default
            if problem.failed or not problem.fast or _mujoco_callbacks():
                return None
            if not check_step(plant.model, plant.data):
                return None
        chunks = cls(plant, controller, allocator, parts, columns, has_p, pitch_limit,
                     runaway, log)
        chunks._prepare()
        return chunks

    def _prepare(self) -> None:
        """Compile `fly_chunk` for this flight's types, or load it from numba's cache, now
        (a call of zero steps), so that the flight's wall time does not include it."""
        fly_chunk(0, 0, 0, self._plant.dt, self._sv, *self._head, *self._tail)

    def usable(self) -> bool:
        """Whether the plant is in a state a chunk steps: a paper plant always; a MuJoCo
        plant in actuator mode, with contact detection off (the vehicle far from the
        floor), not failed, and no MuJoCo callback installed (module docstring)."""
        plant = self._plant
        if self._allocator is None:
            return True
        return (not plant._collide and plant._mode == "actuator" and plant._failed is None
                and not _mujoco_callbacks())

    def run(self, k: int, kend: int, base: int, state, previous):
        """Steps k ... kend - 1 from ``state`` (step k's) and the allocation ``previous``
        (None before the first; MuJoCo only). Returns (info (reason, k stopped at, code or
        physics step, status), value, state of the step stopped at (None after IN_PLANT /
        PLANT_FAILED), the latest allocation)."""
        sv, plant = self._sv, self._plant
        paper = self._allocator is None
        if paper:
            sv[:12] = plant.x
        else:
            sv[0:3], sv[3:6], sv[6:9], sv[9:12], sv[12:15] = (
                state.xi, state.xi_dot, state.eta, state.eta_dot, state.omega_b)
            prev, scal = self._prev, self._scal
            if previous is None:
                prev[:] = 0.0
                scal[0] = 0.0
            elif previous is not self._last:  # made by Python: its commands are the holds
                n = self._n
                prev[:n], prev[n:2 * n] = previous.thrust, previous.rotor_speed
                prev[2 * n:3 * n], prev[3 * n:] = previous.servo, previous.push
                scal[0] = 1.0
        value = fly_chunk(k, kend, base, plant.dt, sv, *self._head, *self._tail)
        reason, stop = int(self._info[0]), int(self._info[1])
        done = stop - k
        if paper:
            plant.x[:] = sv[:12]
            plant._steps += done
            plant.t = plant._steps * plant.dt
            return (reason, stop, int(self._info[2]), 0), value, plant.state, previous
        if done + (reason in (IN_PLANT, PLANT_FAILED)):  # allocations were made
            previous = self._last = self._allocation()
            plant._rotor_speed = np.array(previous.rotor_speed)
        plant._steps += done
        state = plant._state_from(sv) if reason in (DONE, RECORDED) else None
        return (reason, stop, int(self._info[2]), int(self._info[3])), value, state, previous

    def _allocation(self):
        """The `Allocation` the allocator's fast path returns for the chunk's last step."""
        from .allocation import _pinv_answer

        return _pinv_answer(self._problem, float(self._scal[1]), self._scal[2:8].copy(),
                            self._prev_big.copy(), self._prev.copy())
