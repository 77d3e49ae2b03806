"""The controller stage of the flight loop: `update` and `applied` dispatch, at compile time,
on the controller's kernel state.

* `PythonController` (any object following the `tiltquad.control.Controller` protocol): the
  loop calls the Python controller through a `tiltquad._native.Callback` of its adapter
  (`tiltquad.control.protocol.PythonAdapter`), which reads the measured state and the
  reference row from the loop's arrays and writes the demanded wrench and the signals back.
* `SixDofKernel` (the built-in AFTNC and ANC): the compiled subsystem steps of
  `tiltquad.control._fused`, no Python.
"""

from __future__ import annotations

from typing import NamedTuple

from numba.extending import overload

from .._native import call_hook


class PythonController(NamedTuple):
    """A controller written in Python, as the loop calls it."""

    update_fn: int   # Callback address: the update of step k (0 ok, 1 it raised)
    applied_fn: int  # Callback address: told the applied wrench (0: the controller is not)


def update(ck, k, seen, ref, wrench, signals):
    """The controller's update of step k from the measured state vector ``seen`` (15,) and the
    reference row ``ref`` (2, 3, 3): the demanded wrench [u; tau_b] into ``wrench`` (6,) and
    the signals into ``signals``. Returns 0, or 1 if a Python controller raised."""


def applied(ck, k, achieved):
    """Tell the controller the wrench ``achieved`` (6,) applied over the coming step when the
    demand of step k could not be delivered. Returns 0, or 1 if a Python controller raised."""


def _is(x, cls):
    return getattr(x, "instance_class", None) is cls


@overload(update)
def _update(ck, k, seen, ref, wrench, signals):
    if _is(ck, PythonController):
        def impl(ck, k, seen, ref, wrench, signals):
            return 1 if call_hook(ck.update_fn, k) != 0 else 0
        return impl
    from ._fused import SixDofKernel, sixdof_update

    if _is(ck, SixDofKernel):
        def impl(ck, k, seen, ref, wrench, signals):
            sixdof_update(ck, seen, ref, wrench, signals)
            return 0
        return impl


@overload(applied)
def _applied(ck, k, achieved):
    if _is(ck, PythonController):
        def impl(ck, k, achieved):
            if ck.applied_fn == 0:
                return 0
            return 1 if call_hook(ck.applied_fn, k) != 0 else 0
        return impl
    from ._fused import SixDofKernel, sixdof_applied

    if _is(ck, SixDofKernel):
        def impl(ck, k, achieved):
            sixdof_applied(ck, achieved)
            return 0
        return impl
