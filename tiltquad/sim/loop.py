"""The flight loop: one compiled function, `fly`, that runs control steps k0 ... k1 - 1.

One control step (`control_step`), whatever the plant, controller or allocator:

    measure    the plant's state vector; the yaw unwrapped against the previous step (so a
               reference that turns several times is tracked); sensor noise added from the
               pre-drawn block (the state the controller sees)
    reference  the pre-sampled reference row of step k (`tiltquad.references.sample_block`)
    govern     the reference governor (`tiltquad.resilience.governor`; none: the reference as
               it is): the row the controller tracks and the log records
    control    the controller's update: a compiled step (AFTNC, ANC) or a Python controller
               called through a `tiltquad._native.Callback`
    record     the log row and the exit checks (a non-finite state or command, a runaway
               tracking error, the Euler singularity, the floor)
    act        the allocator (its compiled pseudo-inverse layer, or its QPs in Python through
               a callback) and the controller told the applied wrench when the demand was
               cut; or, without an allocator, the wrench as it is; the command to the plant
    physics    the plant's control period (`tiltquad.plants.kernels.advance`); not after the
               last step of the flight, whose row and command are logged
    detect     the fault detector (`tiltquad.resilience.detector`; none: nothing), which stops
               the loop (DETECTED) when it finds a rotor that lost its thrust, so that the
               flight tells the allocator

Every component is a typed state (a NamedTuple of its arrays) and the stages dispatch on its
type at compile time: `tiltquad.plants.kernels` (the plants), `tiltquad.control.kernels` (the
controllers), `tiltquad.sim.actuation` (the allocation stage), `tiltquad.resilience.governor`
and `tiltquad.resilience.detector` (None: no such stage). `tiltquad.sim.flight`
drives `fly` from Python between the steps where something happens outside the loop (a fault,
a ring-buffer wrap, a reference or noise block, a hook); run one step at a time it is the
step-by-step path, the same code.

The loop's own state is `LoopKernel`: its scalars (`LOOP_STATE`), the state vectors, the
reference and noise blocks, the demanded and applied wrench and the controller's signals; the
log's columns are `LogColumns`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, types
from numba.extending import overload

from .. import frames
from ..control.kernels import update
from ..plants.kernels import OK as PLANT_OK
from ..plants.kernels import advance, log_command, log_row, read_state, touching_floor
from ..resilience.detector import detect
from ..resilience.governor import govern
from .actuation import act

#: Why `fly` returned (``LoopKernel.info[0]``; ``info[1]`` is the step k it stopped at).
CONTINUE = 0  #: steps [k0, k1) done
LAST = 1  #: the last row of the flight recorded (step k == last)
NON_FINITE = 2  #: a state or command entry is NaN or inf (info: value)
RUNAWAY = 3  #: a tracking error beyond the runaway bound (value: the largest |error|)
SINGULAR = 4  #: |theta| beyond the pitch limit (value: theta)
FLOOR = 5  #: a vehicle geom touches the floor
PLANT_FAILED = 6  #: the physics step failed (info[2]: status, info[3]: physics step)
CALLBACK = 7  #: a Python component raised (the caller re-raises it)
COMMAND_REFUSED = 8  #: the plant refused a command (not finite)
DETECTED = 9  #: the detector declared a rotor lost after step k's physics (resume at k + 1)

#: Scalars of the loop (a structured array of one record).
LOOP_STATE = np.dtype([
    ("dt", "f8"),             # control period, s
    ("pitch_limit", "f8"),    # |theta| beyond this stops the flight (singularity), rad
    ("runaway", "f8"),        # a tracking error beyond this stops it (diverged), rad or m
    ("last", "i8"),           # the last step of the flight: its row is recorded, no action
    ("base", "i8"),           # the step of log row 0 (ring buffer)
    ("block0", "i8"),         # the step of row 0 of the reference and noise blocks
    ("noisy", "i8"),          # 1: add the noise block to the measured state
    ("has_psi", "i8"),        # 1 once a yaw was measured (for the unwrapping)
    ("psi", "f8"),            # the last measured yaw, unwrapped, rad
    ("value", "f8"),          # the value of an exit check
])


class LoopKernel(NamedTuple):
    """The loop's own state."""

    scalars: np.ndarray   # (1,) LOOP_STATE
    info: np.ndarray      # (4,) int64: reason, step, detail, detail
    sv: np.ndarray        # (15,) the true state vector of the step
    seen: np.ndarray      # (15,) the state the controller sees (noise added)
    ref: np.ndarray       # (B, 2, 3, 3) reference block: rows from block0
    noise: np.ndarray     # (B, 12) noise block [xi, xi_dot, eta, eta_dot] (zeros: none)
    wrench: np.ndarray    # (6,) the controller's demand [u (N); tau_b (N m)], body frame
    achieved: np.ndarray  # (6,) the wrench the actuators were commanded to produce
    signals: np.ndarray   # (S,) the controller's extra signals of the step


class LogColumns(NamedTuple):
    """The flight log's columns the loop writes, one row per control step (N rows; a ring
    of N rows from ``base`` with a log window)."""

    eta: np.ndarray       # (N, 3) rad, yaw unwrapped
    eta_d: np.ndarray     # (N, 3) rad
    eta_dot: np.ndarray   # (N, 3) rad/s
    xi: np.ndarray        # (N, 3) m
    xi_d: np.ndarray      # (N, 3) m
    xi_dot: np.ndarray    # (N, 3) m/s
    force: np.ndarray     # (N, 3) the demanded body force u, N
    torque: np.ndarray    # (N, 3) the demanded body torque tau_b, N m
    signals: np.ndarray   # (N, S) the controller's signals


# The loop and its own stages are compiled without numba's reference counting (``_nrt=False``;
# they allocate nothing): a compiled function otherwise increments and decrements the count of
# every array of every state passed to it at each call, a few hundred atomic operations a step
# (docs/flight-loop.md, "Speed"). Components that allocate are called through functions
# compiled with it (``_nrt=True``, which their callees inherit).
_NO_NRT = {"_nrt": False}


@njit(cache=True, _nrt=True)
def _governor_stage(gk, k, j, lk, ak, mission):
    return govern(gk, k, j, lk, ak, mission)


@njit(cache=True, _nrt=True)
def _detector_stage(dk, pk, j):
    return detect(dk, pk, j)


def _none(x):
    return isinstance(x, (types.NoneType, types.Omitted)) or x is None


def governor_stage(gk, k, j, lk, ak, mission):
    """`tiltquad.resilience.governor.govern` (nothing without a governor)."""


def detector_stage(dk, pk, j):
    """`tiltquad.resilience.detector.detect` (nothing without a detector)."""


@overload(governor_stage, jit_options=_NO_NRT)
def _governor_stage_impl(gk, k, j, lk, ak, mission):
    if _none(gk):
        return lambda gk, k, j, lk, ak, mission: 0
    return lambda gk, k, j, lk, ak, mission: _governor_stage(gk, k, j, lk, ak, mission)


@overload(detector_stage, jit_options=_NO_NRT)
def _detector_stage_impl(dk, pk, j):
    if _none(dk):
        return lambda dk, pk, j: 0
    return lambda dk, pk, j: _detector_stage(dk, pk, j)


@njit(cache=True, _nrt=False)
def measure(k, pk, lk):
    """The true state of step k into ``sv`` (yaw unwrapped) and the state the controller sees
    into ``seen`` (the noise row added; omega_b = R1(eta) eta_dot of the noisy angles)."""
    s = lk.scalars[0]
    sv, seen = lk.sv, lk.seen
    read_state(pk, sv)
    if s.has_psi != 0:
        sv[8] = frames.unwrap_angle(s.psi, sv[8])
    s.psi = sv[8]
    s.has_psi = 1
    if s.noisy != 0:
        row = lk.noise[k - s.block0]
        for i in range(12):
            seen[i] = sv[i] + row[i]
        frames.body_rates_into(seen[6:9], seen[9:12], seen[12:15])
    else:
        for i in range(15):
            seen[i] = sv[i]


@njit(cache=True, _nrt=False)
def record(j, lk, ref, log):
    """Row j of the log from the true state, the reference and the demand, then the exit
    checks in this order: NON_FINITE (a state or demand entry is NaN or inf), RUNAWAY (a
    tracking error |seen - reference| beyond ``runaway``), SINGULAR (|theta| beyond
    ``pitch_limit``): a state that blew up past the singularity within one step is a runaway,
    not a singularity approached. Returns CONTINUE or the code (``value`` set)."""
    s = lk.scalars[0]
    sv, seen, w = lk.sv, lk.seen, lk.wrench
    total = 0.0
    err = 0.0
    for i in range(3):
        log.xi[j, i] = sv[i]
        log.xi_dot[j, i] = sv[3 + i]
        log.eta[j, i] = sv[6 + i]
        log.eta_dot[j, i] = sv[9 + i]
        log.eta_d[j, i] = ref[0, 0, i]
        log.xi_d[j, i] = ref[1, 0, i]
        log.force[j, i] = w[i]
        log.torque[j, i] = w[3 + i]
        total += (sv[i] * sv[i] + sv[3 + i] * sv[3 + i] + sv[6 + i] * sv[6 + i]
                  + sv[9 + i] * sv[9 + i] + w[i] * w[i] + w[3 + i] * w[3 + i])
        err = max(err, abs(seen[6 + i] - ref[0, 0, i]), abs(seen[i] - ref[1, 0, i]))
    for c in range(lk.signals.shape[0]):
        log.signals[j, c] = lk.signals[c]
    if not math.isfinite(total):  # NaN and inf propagate into the sum
        s.value = total
        return NON_FINITE
    if err > s.runaway:
        s.value = err
        return RUNAWAY
    if abs(sv[7]) > s.pitch_limit:
        s.value = sv[7]
        return SINGULAR
    return CONTINUE


@njit(cache=True, inline="always", _nrt=False)  # compiled once, as part of `fly`
def control_step(k, pk, ck, ak, gk, dk, lk, log, plog):
    """Control step k (module docstring). Returns CONTINUE or why the loop must stop."""
    s = lk.scalars[0]
    measure(k, pk, lk)
    j = k - s.base
    mission = lk.ref[k - s.block0]
    if governor_stage(gk, k, j, lk, ak, mission) != 0:
        return CALLBACK
    # The row the controller tracks: the mission's, or the governed row (`GovernorKernel.out`),
    # chosen here: code without reference counting cannot take an array a compiled function
    # returns.
    if gk is None:
        ref = mission
    else:
        ref = gk.out
    if update(ck, k, lk.seen, ref, lk.wrench, lk.signals) != 0:
        return CALLBACK
    code = record(j, lk, ref, log)
    log_row(pk, plog, j)
    if code != CONTINUE:
        return code
    if touching_floor(pk):
        return FLOOR
    code = act(k, j, pk, ck, ak, lk)
    if code != 0:
        return CALLBACK if code == 1 else COMMAND_REFUSED
    log_command(pk, plog, j)
    if k >= s.last:  # the last row: its command is logged, not flown
        return LAST
    status, sub = advance(pk)
    if status != PLANT_OK:
        lk.info[2], lk.info[3] = status, sub
        return PLANT_FAILED
    if detector_stage(dk, pk, j) != 0:
        return DETECTED
    return CONTINUE


@njit(cache=True, _nrt=False)
def fly(k0, k1, pk, ck, ak, gk, dk, lk, log, plog):
    """Control steps k0 ... k1 - 1 on the plant ``pk`` with the controller ``ck``, the
    allocator ``ak`` (None: the wrench goes to the plant as it is), the governor ``gk`` and
    the detector ``dk`` (None: none), the loop state ``lk``, the log columns ``log`` and the
    plant's log columns ``plog`` (None for a plant without any). Returns the reason it
    stopped (CONTINUE when every step ran); ``lk.info`` holds [reason, step, detail,
    detail]."""
    for k in range(k0, k1):
        code = control_step(k, pk, ck, ak, gk, dk, lk, log, plog)
        if code != CONTINUE:
            lk.info[0], lk.info[1] = code, k
            return code
    lk.info[0], lk.info[1] = CONTINUE, k1
    return CONTINUE
