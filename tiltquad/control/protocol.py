"""The controller protocol: what `tiltquad.sim.simulate` needs of a controller, and how a
controller written in Python joins the compiled flight loop.

A controller is any object with

* ``dt``: its control period, s (it must equal the plant's);
* ``reset()``: forget all internal state (called before every flight);
* ``update(state, reference)``: from the measured `tiltquad.state.State` and the reference
  sample of the step (`tiltquad.references.ReferenceSample`: eta_d, xi_d with two
  derivatives each) to the body wrench [u; tau_b]: a `tiltquad.state.Wrench`, 6 numbers
  (force u in N and torque tau_b in N m about the centre of mass, both in the body frame), or
  an object with such a ``wrench`` attribute.

Two optional parts, each its own protocol, so that a flight knows which a controller has:

* `AcceptsApplied`: ``applied(wrench)`` is called after ``update`` whenever the allocator
  could not deliver the demand, with the wrench the actuators will produce instead (for
  anti-windup, or for filters that must see the real input, as AFTNC's do);
* `LogsSignals`: ``signal_widths`` (a mapping name -> number of values, fixed) and
  ``signals()`` (the values of the last update, a mapping name -> values) are logged with
  every step: they appear in ``FlightLog.signals``, the metrics and the .rrd.

The built-in controllers (`tiltquad.control.SixDofController`) implement the same protocol
and, in addition, `CompiledController`: a ``kernel`` the loop steps without Python.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._native import Callback
from ..references import ReferenceSample, RefSample
from ..state import State, Wrench, state_from_vector

__all__ = ["AcceptsApplied", "CompiledController", "Controller", "LogsSignals",
           "PythonAdapter", "ReportsExcitation", "wrench_vector"]


@runtime_checkable
class Controller(Protocol):
    """A 6-DOF controller (module docstring)."""

    dt: float

    def reset(self) -> None: ...

    def update(self, state: State, reference: ReferenceSample) -> Any: ...


@runtime_checkable
class AcceptsApplied(Protocol):
    """Optional: told the wrench applied when the demand was cut by the actuators' limits."""

    def applied(self, wrench: Wrench) -> None: ...


@runtime_checkable
class LogsSignals(Protocol):
    """Optional: named signals logged at every step."""

    signal_widths: Mapping[str, int]

    def signals(self) -> Mapping[str, Any]: ...


@runtime_checkable
class CompiledController(Protocol):
    """A controller the loop runs as compiled code: ``kernel`` is its typed state, stepped by
    `tiltquad.control.kernels.update`; ``signal_widths`` names what its kernel writes into
    the loop's signal buffer, in order."""

    kernel: Any
    signal_widths: Mapping[str, int]


@runtime_checkable
class ReportsExcitation(Protocol):
    """Optional: the online excitation check of an estimation scheme (Remark 1):
    ``excitation()`` returns (P1's, P2's) `tiltquad.estimation.Excitation`, sampled by the
    flight every `tiltquad.sim.EXCITATION_EVERY` steps."""

    def excitation(self) -> Any: ...


def wrench_vector(value: Any, what: str = "the controller's wrench") -> np.ndarray:
    """A `Wrench`, 6 numbers, or an output with a ``wrench`` (the built-in controllers'
    `tiltquad.control.ControlOutput`) as a float array (6,) [u; tau_b].

    Raises:
        TypeError / ValueError: anything else (one line naming it and the value).
    """
    if not isinstance(value, Wrench) and isinstance(getattr(value, "wrench", None), Wrench):
        value = value.wrench
    if isinstance(value, Wrench):
        out = np.concatenate([np.asarray(value.force, dtype=float).ravel(),
                              np.asarray(value.torque, dtype=float).ravel()])
    else:
        try:
            out = np.asarray(value, dtype=float).ravel()
        except (TypeError, ValueError):
            raise TypeError(f"{what} must be a Wrench or 6 numbers [u; tau_b], got "
                            f"{value!r}") from None
    if out.shape != (6,):
        raise ValueError(f"{what} must be a Wrench or 6 numbers [u; tau_b], got "
                         f"{np.asarray(value, dtype=object).shape} values: {value!r}")
    return out


class PythonAdapter:
    """A Python `Controller` inside the compiled loop: its ``update`` (and ``applied``) as
    `tiltquad._native.Callback` s that read the measured state and the reference row of step
    k from the loop's arrays and write the demanded wrench and the signals back.

    Args:
        controller: the controller.
        loop: the flight's `tiltquad.sim.loop.LoopKernel`.
        dt: the control period, s (the state's time is k dt).
    """

    def __init__(self, controller: Controller, loop: Any, dt: float) -> None:
        self.controller = controller
        self._loop = loop
        self._block0 = loop.scalars["block0"]  # a view
        self._dt = float(dt)
        self.signal_widths: dict[str, int] = {}
        if isinstance(controller, LogsSignals):
            self.signal_widths = {str(k): int(v) for k, v in controller.signal_widths.items()}
        self._update = Callback(self._update_step)
        self._applied = Callback(self._applied_step) if isinstance(controller, AcceptsApplied) \
            else None

    @property
    def callbacks(self) -> tuple[Callback, ...]:
        """The callbacks the loop may call (to re-raise what they caught)."""
        return (self._update,) + ((self._applied,) if self._applied is not None else ())

    def kernel(self):
        """The `tiltquad.control.kernels.PythonController` the loop calls."""
        from .kernels import PythonController

        return PythonController(self._update.address,
                                self._applied.address if self._applied is not None else 0)

    def _update_step(self, k: int) -> None:
        lk = self._loop
        state = state_from_vector(k * self._dt, lk.seen.copy())
        row = lk.ref[k - int(self._block0[0])].copy()
        ref = ReferenceSample(RefSample(row[0, 0], row[0, 1], row[0, 2]),
                              RefSample(row[1, 0], row[1, 1], row[1, 2]))
        lk.wrench[:] = wrench_vector(self.controller.update(state, ref))
        if self.signal_widths:
            values = self.controller.signals()
            i = 0
            for name, width in self.signal_widths.items():
                try:
                    v = np.asarray(values[name], dtype=float).ravel()
                except KeyError:
                    raise KeyError(f"the controller's signals() has no {name!r}, which its "
                                   "signal_widths declares") from None
                if v.size != width:
                    raise ValueError(f"signal {name!r} has {v.size} values, signal_widths "
                                     f"declares {width}")
                lk.signals[i:i + width] = v
                i += width

    def _applied_step(self, k: int) -> None:
        a = self._loop.achieved.copy()
        self.controller.applied(Wrench(a[:3], a[3:]))


def check_controller(controller: Any) -> None:
    """Raise TypeError (one line, naming what is missing) unless ``controller`` follows the
    `Controller` protocol, with a positive finite ``dt``."""
    if not isinstance(controller, Controller):
        missing = [name for name in ("dt", "reset", "update") if not hasattr(controller, name)]
        raise TypeError(f"the controller {type(controller).__name__} must follow the "
                        f"tiltquad.control.Controller protocol (dt, reset(), update(state, "
                        f"reference)); missing: {', '.join(missing)}")
    dt = controller.dt
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not (
            math.isfinite(dt) and dt > 0):
        raise TypeError(f"the controller's dt must be a positive number of seconds, got {dt!r}")
