"""Calls between compiled code and the outside: C function pointers called from numba kernels.

The flight loop is one compiled function (`tiltquad.sim.loop`). Two kinds of work inside a step
are not compiled numba code:

* MuJoCo's ``mj_step`` (C): called through its address in the library the ``mujoco`` package
  loaded (`mj_step_address`), with the addresses of ``mjModel`` and ``mjData``;
* Python: a controller, reference governor or QP allocator written in Python, a physics step
  through the bindings, a floor-contact query. Each is a `Callback`: a Python function of one
  integer (the control step k) returning 0, wrapped as a C function pointer (ctypes) that the
  compiled loop calls directly, about a microsecond a call. An exception inside it is caught,
  kept, and reported to the loop as a nonzero return; the loop stops and the caller re-raises
  it (`Callback.raise_pending`).

Both are passed to kernels as integers (addresses), so that the kernels can be cached: no
address is baked into compiled code.
"""

from __future__ import annotations

import ctypes
import glob
import os
from collections.abc import Callable

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["Callback", "call_hook", "call_mj_step", "mj_step_address"]


@intrinsic
def call_mj_step(typingctx, fn, model, data):
    """``(*fn)(model, data)`` for a C function ``void f(const mjModel*, mjData*)``; fn, model,
    data are addresses (integers)."""
    sig = types.void(types.intp, types.intp, types.intp)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def call_hook(typingctx, fn, arg):
    """``(*fn)(arg)`` for a C function ``int64 f(int64)`` at address fn (a `Callback`);
    returns its result."""
    sig = types.int64(types.intp, types.int64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [ir.IntType(64)])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(f, [args[1]])

    return sig, codegen


_HOOK = ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_int64)


class Callback:
    """A Python function ``fn(k: int) -> int | None`` as a C function pointer the compiled
    loop can call (`address`). The wrapper returns fn's result (None counts as 0), or 1 after
    an exception, which it keeps for `raise_pending`. Keep the object alive while compiled
    code may call it."""

    def __init__(self, fn: Callable[[int], int | None]) -> None:
        self.fn = fn
        self.error: BaseException | None = None

        def trampoline(k: int) -> int:
            try:
                result = fn(k)
                return 0 if result is None else int(result)
            except BaseException as exc:  # reported to the loop, re-raised by the caller
                self.error = exc
                return 1

        self._c = _HOOK(trampoline)
        self.address = int(ctypes.cast(self._c, ctypes.c_void_p).value)

    def raise_pending(self) -> None:
        """Re-raise the exception the callback caught, if any (and forget it)."""
        error, self.error = self.error, None
        if error is not None:
            raise error


@njit(cache=True)
def _mj_steps(fn, model, data, count):
    """``count`` calls of the C function at ``fn`` on (model, data) (the self-check)."""
    for _ in range(count):
        call_mj_step(fn, model, data)


_ADDRESS: list[int | None] = []
_NOLOAD = getattr(os, "RTLD_NOLOAD", 0)


def mj_step_address() -> int | None:
    """Address of ``mj_step`` in the MuJoCo library the ``mujoco`` package loaded, or None if
    it cannot be found (the plant then steps through the bindings).

    The library is opened by its path in the package directory with ``RTLD_NOLOAD`` where the
    platform has it: only the copy the bindings already loaded is found, never a second one."""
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


def compiled_step_matches(model, data) -> bool:
    """Whether the compiled ``mj_step`` call gives the bindings' ``mujoco.mj_step``: two copies
    of ``data`` take three steps each way (``data`` itself is untouched) and must agree to
    round-off of the state's scale. False, without a compiled call, if there is no address
    or the bindings' steps raise (e.g. an invalid option: the flight then reports it)."""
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
    for name in ("qpos", "qvel", "act"):
        x, y = getattr(a, name), getattr(b, name)
        scale = 1.0 + float(np.abs(x).max(initial=0.0))
        if not np.allclose(x, y, rtol=0.0, atol=1e-12 * scale):
            return False
    return bool(a.time == b.time and a.time > data.time)


def disableflags_view(model) -> np.ndarray | None:
    """A writable int32 array (1,) aliasing ``model.opt.disableflags`` inside the ``mjModel``
    struct, so that compiled code can switch MuJoCo's contact detection on and off between
    physics steps; None if the field cannot be located unambiguously (the plant then keeps
    its contact setting). Found by flipping bit patterns through the bindings and looking for
    the one int32 that follows them. The view is valid while ``model`` lives."""
    nbytes = 4096  # opt lies in the first kilobytes of mjModel (its sizes, then opt)
    try:
        raw = (ctypes.c_int32 * (nbytes // 4)).from_address(int(model._address))
    except (AttributeError, TypeError, ValueError):
        return None
    words = np.ctypeslib.as_array(raw)
    original = int(model.opt.disableflags)
    candidates = None
    try:
        for pattern in (0x2A5A5, 0x15A5A, original ^ 0x3F0F):
            model.opt.disableflags = pattern
            hit = set(np.flatnonzero(words == pattern).tolist())
            candidates = hit if candidates is None else candidates & hit
    finally:
        model.opt.disableflags = original
    if candidates is None or len(candidates) != 1:
        return None
    index = candidates.pop()
    view = words[index:index + 1]
    if int(view[0]) != original:
        return None
    return view


class BoundKernel:
    """A compiled function called again and again with arguments of the same types (a
    component's own kernel state, float64 arrays): the first call goes through numba's
    dispatcher, which compiles or loads the function for those types; later calls go straight
    to that compiled version, skipping the dispatcher's type resolution of every argument
    (tens of microseconds for a NamedTuple of many arrays). The caller guarantees the types
    do not change; arguments of other types would be misread."""

    def __init__(self, dispatcher) -> None:
        self.dispatcher = dispatcher
        self._entry = None

    def __call__(self, *args):
        entry = self._entry
        if entry is not None:
            return entry(*args)
        result = self.dispatcher(*args)
        try:
            from numba import typeof

            key = tuple(typeof(a) for a in args)
            self._entry = self.dispatcher.overloads[key].entry_point
        except Exception:  # numba's internals moved: keep calling the dispatcher
            self._entry = self.dispatcher
        return result
