"""The act stage of the flight loop: the controller's demanded wrench to the plant's command.

Without an allocator (``ak`` None: the paper plant, or the MuJoCo plant's ideal-wrench mode)
the wrench goes to the plant as it is. With one (`AllocKernel`, a MuJoCo plant through a
`tiltquad.allocation.Allocator`):

1. the allocator's layer 1, compiled: the pseudo-inverse answer, accepted inside the exact
   limits and near the previous answer (`tiltquad.allocation` docs; the kernel of its
   `FastPath`);
2. otherwise the allocator itself, in Python (its QPs), through a `tiltquad._native.Callback`
   (`tiltquad.sim.flight.QpAllocation`), which writes its answer into the same arrays;
3. a change of the verdict (saturated, or feasible again) is noted with its step and margin;
   when the demand cannot be met the controller is told the wrench that will be applied
   (`tiltquad.control.kernels.applied`);
4. the actuator command (tilt angles, rotor speeds) to the plant.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import overload

from .. import frames
from .._kernels import copy_into
from .._native import call_hook
from ..allocation.pinv import ACCEPTED, FastPath, alloc_pinv
from ..control.kernels import applied
from ..plants.kernels import apply_actuators, apply_wrench

#: Scalars of the allocation stage (a structured array of one record).
ALLOC_STATE = np.dtype([
    ("has_prev", "i8"),   # 1 once an answer was made (its commands are the holds)
    ("by_kernel", "i8"),  # 1: the last answer came from the compiled layer 1
    ("use_fast", "i8"),   # 1: the rotor set has a compiled layer 1
    ("lift", "i8"),       # 1: the allocator keeps a lift floor (it needs the up axis)
    ("margin", "f8"),     # the last answer's margin
    ("feasible", "i8"),   # the last answer's verdict
    ("saturated", "i8"),  # 1 while the answers are infeasible
    ("changes", "i8"),    # verdict changes so far
    ("unmet", "i8"),      # the last answer's `Allocation.unmet` (code of
                          # `tiltquad.resilience.governor.UNMET_CODES`)
    ("layer1", "i8"),     # layer 1's code for this step's demand (-1: not evaluated)
    ("layer1_value", "f8"),  # and its value: the Python allocator takes them (no second call)
])


class AllocLog(NamedTuple):
    """The allocation columns of a flight log, one row per control step: the margin (N,),
    the verdict (N,) bool and the residual achieved - demanded (N, 6), [N; N m]."""

    margin: np.ndarray
    feasible: np.ndarray
    residual: np.ndarray


class AllocKernel(NamedTuple):
    """An `tiltquad.allocation.Allocator` as the loop runs it."""

    fast: FastPath         # layer 1 of the current set of healthy rotors
    state: np.ndarray      # (1,) ALLOC_STATE
    prev: np.ndarray       # (4 n,) the last answer: [thrust; speed; servo; push]
    cur: np.ndarray        # (4 n,) this step's answer
    big: np.ndarray        # (rows,) layer 1's [f; A f; A f - w; slacks] of this step
    prev_big: np.ndarray   # (rows,) of the last answer made by layer 1
    demand: np.ndarray     # (6,) the wrench of this step
    prev_demand: np.ndarray  # (6,) the demand of the last answer made by layer 1
    achieved: np.ndarray   # (6,) the wrench the answer produces
    residual: np.ndarray   # (6,) achieved - demand
    up: np.ndarray         # (3,) the world's up axis in the body frame (lift floor)
    rot: np.ndarray        # (3, 3) scratch: R_E2B of the measured attitude
    qp_fn: int             # Callback address: the allocator in Python
    flips: np.ndarray      # (F, 3): step, saturated (1) or feasible again (0), margin
    log: AllocLog


@njit(cache=True, _nrt=False)
def allocate(k, ak, w, eta):
    """The allocation of step k for the demand w (6,) at the measured attitude eta: layer 1
    if it takes it, else the Python allocator. Returns 0, or 1 if the Python allocator
    raised. The answer is in ``cur``, ``achieved``, ``residual`` and the state's margin and
    verdict; verdict changes go to ``flips``."""
    st = ak.state[0]
    fp = ak.fast
    for i in range(6):
        ak.demand[i] = w[i]
    if st.lift != 0:
        r = ak.rot
        frames.rot_e2b_into(eta, r)
        for i in range(3):
            ak.up[i] = r[i, 2]
    n = ak.prev.shape[0] // 4
    accepted = False
    st.layer1 = -1
    if st.use_fast != 0:
        code, value = alloc_pinv(ak.demand, fp, ak.prev[2 * n:3 * n], ak.prev[3 * n:],
                                 ak.prev[:n], st.has_prev != 0, ak.big, ak.cur)
        st.layer1, st.layer1_value = code, value
        if code == ACCEPTED:
            accepted = True
            nf = fp.n_f
            st.margin = value
            st.feasible = 1
            st.unmet = 0
            for i in range(6):
                ak.achieved[i] = ak.big[nf + i]
                ak.residual[i] = ak.big[nf + 6 + i]
            copy_into(ak.prev_big, ak.big)
            copy_into(ak.prev_demand, ak.demand)
            st.by_kernel = 1
    if not accepted:
        if call_hook(ak.qp_fn, k) != 0:
            return 1
        st.by_kernel = 0
    copy_into(ak.prev, ak.cur)
    st.has_prev = 1
    if (st.feasible != 0) == (st.saturated != 0):
        st.saturated = 0 if st.feasible != 0 else 1
        c = st.changes
        if c < ak.flips.shape[0]:
            ak.flips[c, 0] = k
            ak.flips[c, 1] = st.saturated
            ak.flips[c, 2] = st.margin
        st.changes = c + 1
    return 0


@njit(cache=True, _nrt=True)  # a controller's kernels allocate; `act` counts no references
def _applied(ck, k, achieved):
    return applied(ck, k, achieved)


def act(k, j, pk, ck, ak, lk):
    """The act stage of step k (log row j): the demand ``lk.wrench`` to the plant's command
    (module docstring). Returns 0, 1 if a Python component raised, 2 if the plant refused
    the command (not finite)."""


def _is(x, cls):
    return getattr(x, "instance_class", None) is cls


def _none(x):
    from numba import types

    return isinstance(x, (types.NoneType, types.Omitted)) or x is None


@overload(act, jit_options={"_nrt": False})  # as `allocate`
def _act(k, j, pk, ck, ak, lk):
    if _none(ak):
        def impl(k, j, pk, ck, ak, lk):
            if apply_wrench(pk, lk.wrench) != 0:
                return 2
            copy_into(lk.achieved, lk.wrench)
            return 0
        return impl
    if _is(ak, AllocKernel):
        def impl(k, j, pk, ck, ak, lk):
            if allocate(k, ak, lk.wrench, lk.seen[6:9]) != 0:
                return 1
            st = ak.state[0]
            ak.log.margin[j] = st.margin
            ak.log.feasible[j] = st.feasible != 0
            for i in range(6):
                ak.log.residual[j, i] = ak.residual[i]
                lk.achieved[i] = ak.achieved[i]
            if st.feasible == 0 and _applied(ck, k, ak.achieved) != 0:
                return 1
            n = ak.cur.shape[0] // 4
            if apply_actuators(pk, ak.cur[2 * n:3 * n], ak.cur[3 * n:], ak.cur[n:2 * n]) != 0:
                return 2
            return 0
        return impl
