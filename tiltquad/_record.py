"""Compiled per-step bookkeeping of `tiltquad.sim.simulate`: one call writes a control
step's row of the `FlightLog` buffers from the state and the controllers' outputs
(`tiltquad.control._fused` layout) and checks the exit conditions, instead of some twenty
numpy assignments and reductions, each mostly interpreter overhead."""

from __future__ import annotations

import math

from numba import njit

from .control._fused import (
    OUT_ALPHA,
    OUT_ALPHA_DOT,
    OUT_CMD,
    OUT_ERR,
    OUT_EST,
    OUT_LNORM,
    OUT_WNORM,
)

#: Status codes of `record_step`.
OK, NON_FINITE, SINGULAR, RUNAWAY = 0, 1, 2, 3


@njit(cache=True)
def record_step(j, xi, xi_dot, eta, eta_dot, seen_xi, seen_eta, rot, tra, eta_log, eta_d,
                eta_dot_log, xi_log, xi_d, xi_dot_log, alpha1, alpha1_dot, alpha2_dot, force,
                torque, f13_hat, f2_hat, w_c, w_b, l1, l2, with_leak, pitch_limit, runaway):
    """Write row j: eta, eta_d = seen eta - z1, eta_dot, xi, xi_d = seen xi - e1, xi_dot,
    alpha1, alpha1_dot, alpha2_dot, force u = tra command, torque tau_b = rot command,
    F13_hat, F2_hat, |W_c|, |W_b| and (with_leak) |L1|, |L2|. rot, tra: the subsystems'
    output buffers (23,).

    Returns (code, value): OK; NON_FINITE (a state or command entry is NaN or inf);
    RUNAWAY (a tracking error beyond ``runaway``, value the largest |error|); SINGULAR
    (|theta| > pitch_limit, value theta), checked in that order: a state that blew up past
    the singularity within one step is a runaway, not a singularity approached."""
    total = 0.0
    err = 0.0
    for i in range(3):
        eta_log[j, i] = eta[i]
        eta_d[j, i] = seen_eta[i] - rot[OUT_ERR + i]
        eta_dot_log[j, i] = eta_dot[i]
        xi_log[j, i] = xi[i]
        xi_d[j, i] = seen_xi[i] - tra[OUT_ERR + i]
        xi_dot_log[j, i] = xi_dot[i]
        alpha1[j, i] = rot[OUT_ALPHA + i]
        alpha1_dot[j, i] = rot[OUT_ALPHA_DOT + i]
        alpha2_dot[j, i] = tra[OUT_ALPHA_DOT + i]
        force[j, i] = tra[OUT_CMD + i]
        torque[j, i] = rot[OUT_CMD + i]
        f13_hat[j, i] = rot[OUT_EST + i]
        f2_hat[j, i] = tra[OUT_EST + i]
        total += (xi[i] * xi[i] + xi_dot[i] * xi_dot[i] + eta[i] * eta[i]
                  + eta_dot[i] * eta_dot[i] + tra[OUT_CMD + i] ** 2 + rot[OUT_CMD + i] ** 2)
        err = max(err, abs(rot[OUT_ERR + i]), abs(tra[OUT_ERR + i]))
    w_c[j] = rot[OUT_WNORM]
    w_b[j] = tra[OUT_WNORM]
    if with_leak:
        l1[j] = rot[OUT_LNORM]
        l2[j] = tra[OUT_LNORM]
    if not math.isfinite(total):  # NaN and inf propagate into the sum
        return NON_FINITE, total
    if err > runaway:
        return RUNAWAY, err
    if abs(eta[1]) > pitch_limit:
        return SINGULAR, eta[1]
    return OK, 0.0
