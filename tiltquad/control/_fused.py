"""Compiled (numba) control steps of AFTNC and ANC: one call per subsystem and control step.

Why: a control step is a few hundred scalar operations around the RBF bank and the
estimation scheme; written as Python and numpy on 3-vectors it cost ~150 us a step in
interpreter overhead alone. These kernels are the controllers' only implementation of the
equations below; `tiltquad.control.aftnc` and `tiltquad.control.anc` hold the state arrays and
call them, and `tests/reference_controllers.py` is an independent numpy transcription of the
paper the tests compare them with.

Equations: the backstepping errors, virtual controls (19) / (42) with exact derivatives (Open
point 4) and the integrals chi (20) / (42) (trapezoidal rule) in `backstep`; the finite-time
terms of (30) / (48) in `finite_time_terms`; AFTNC's regressor, filters (25), (27), (45) and
control laws (30), (48) in `aftnc_rot_pre/post`, `aftnc_tra_pre/post` around the scheme of
`tiltquad.estimation` ((28)-(29), (46)-(47)); the ANC laws (49), (50) in `anc_rot_step`,
`anc_tra_step`.

Layouts (shared with the Python classes through the constants below):

* ``out`` (23,): command (tau_b or u), generalised (tau or u), estimate (F13 or F2), error
  (z1 or e1), error2 (z2 or e2), alpha, alpha_dot, 3 entries each, in that order; then the
  Frobenius norms of W_hat after the step and of L as used by the step (NaN for ANC).
* ``mem`` (`MEM_SIZE`,): chi, chi before this step's increment, e2 of the last step, a flag
  (1 once a step was taken), then per subsystem the values held from the last step:
  rotational tau (generalised, at the step start), tau_b, R1(eta); translational f2 at the
  step start, u, R_E2B(eta) (3x3 row-major).
* ``k`` (6, 3): the gains K1 ... K6 (Table 1 or 2), ``p`` = 2 beta - 1.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import _kernels
from .common import SIG_FLOOR

OUT_CMD, OUT_GEN, OUT_EST, OUT_ERR, OUT_ERR2, OUT_ALPHA, OUT_ALPHA_DOT = range(0, 21, 3)
OUT_WNORM, OUT_LNORM = 21, 22
OUT_SIZE = 23
CHI, CHI_BEFORE, E2_PREV, HAS_PREV = 0, 3, 6, 9
HELD_A, HELD_B, HELD_R = 10, 13, 16  # (tau, tau_b, R1) or (f2 start, u, R_E2B)
MEM_SIZE = 25


@njit(cache=True)
def sig(x, k):
    """sig^k(x) = sign(x) |x|^k (0 at 0)."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** k, x)


@njit(cache=True)
def backstep(x, x_dot, rp, rv, ra, k, p, finite_time, dt, mem, out):
    """Errors e1 = x - x_d, alpha, alpha_dot, e2 = x_dot - alpha into ``out``; advances chi
    in ``mem`` (the old value kept as chi-before). With finite_time, alpha = x_d_dot - K1 e1 -
    K2 sig^p(e1) (19) / (42) and alpha_dot = x_d_ddot - K1 e1_dot - K2 p |e1|^(p-1) e1_dot
    with |e1| floored at SIG_FLOOR; else the ANC form alpha = x_d_dot - K1 e1."""
    for i in range(3):
        e = x[i] - rp[i]
        ed = x_dot[i] - rv[i]
        a = rv[i] - k[0, i] * e
        ad = ra[i] - k[0, i] * ed
        if finite_time:
            a -= k[1, i] * sig(e, p)
            ad -= k[1, i] * p * max(abs(e), SIG_FLOOR) ** (p - 1.0) * ed
        out[OUT_ERR + i] = e
        out[OUT_ALPHA + i] = a
        out[OUT_ALPHA_DOT + i] = ad
        out[OUT_ERR2 + i] = x_dot[i] - a
    h = 0.5 * dt
    for i in range(3):
        mem[CHI_BEFORE + i] = mem[CHI + i]
        if mem[HAS_PREV] != 0.0:
            mem[CHI + i] = mem[CHI + i] + h * (mem[E2_PREV + i] + out[OUT_ERR2 + i])
        mem[E2_PREV + i] = out[OUT_ERR2 + i]


@njit(cache=True)
def finite_time_terms(k, p, mem, out, ft):
    """ft = -K3 e2 - K5 e2 (chi.chi) - K4 sig^p(e2) - K6 e2 (chi.sig^p(chi)) of (30) / (48)."""
    cc = 0.0
    cs = 0.0
    for i in range(3):
        c = mem[CHI + i]
        cc += c * c
        cs += c * sig(c, p)
    for i in range(3):
        e2 = out[OUT_ERR2 + i]
        ft[i] = (-k[2, i] * e2 - k[4, i] * e2 * cc - k[3, i] * sig(e2, p)
                 - k[5, i] * e2 * cs)


@njit(cache=True)
def r1_into(eta, r):
    """R1(eta) of eq. (2) into r (3, 3)."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    r[0, 0], r[0, 1], r[0, 2] = 1.0, 0.0, -st
    r[1, 0], r[1, 1], r[1, 2] = 0.0, cf, sf * ct
    r[2, 0], r[2, 1], r[2, 2] = 0.0, -sf, cf * ct


@njit(cache=True)
def body_torque(eta, tau, out):
    """tau_b = R1(eta)^-T tau (Open point 3) into out (3,); singular at |theta| = pi/2."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    tt, ct = math.tan(eta[1]), math.cos(eta[1])
    # R1^-1 = [[1, sf tt, cf tt], [0, cf, -sf], [0, sf / ct, cf / ct]]; out = (R1^-1)^T tau.
    out[0] = tau[0]
    out[1] = sf * tt * tau[0] + cf * tau[1] + sf / ct * tau[2]
    out[2] = cf * tt * tau[0] - sf * tau[1] + cf / ct * tau[2]


@njit(cache=True)
def rot_e2b_into(eta, r):
    """World-to-body rotation R_E2B(eta) of eq. (1) into r (3, 3)."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    sp, cp = math.sin(eta[2]), math.cos(eta[2])
    r[0, 0], r[0, 1], r[0, 2] = ct * cp, ct * sp, -st
    r[1, 0], r[1, 1], r[1, 2] = -cf * sp + sf * st * cp, cf * cp + sf * st * sp, sf * ct
    r[2, 0], r[2, 1], r[2, 2] = sf * sp + cf * st * cp, -sf * cp + cf * st * sp, cf * ct


@njit(cache=True)
def _held_matrix(mem):
    r = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            r[i, j] = mem[HELD_R + 3 * i + j]
    return r


@njit(cache=True)
def _transpose_times(r, v, out):
    for j in range(3):
        out[j] = r[0, j] * v[0] + r[1, j] * v[1] + r[2, j] * v[2]


@njit(cache=True)
def _rotational_inputs(eta, eta_dot, out):
    """The vector v = [phi, theta, eta_dot, z2, alpha1, alpha1_dot] (14,) the rotational
    networks read their inputs from (`tiltquad.control.common.ROTATIONAL_INPUTS`)."""
    v = np.empty(14)
    v[0], v[1] = eta[0], eta[1]
    for i in range(3):
        v[2 + i] = eta_dot[i]
        v[5 + i] = out[OUT_ERR2 + i]
        v[8 + i] = out[OUT_ALPHA + i]
        v[11 + i] = out[OUT_ALPHA_DOT + i]
    return v


@njit(cache=True)
def _scheme_norms(lr, out):
    out[OUT_WNORM] = _kernels.lowrank_weight_norm(lr)
    out[OUT_LNORM] = _kernels.lowrank_leak_norm(lr)


@njit(cache=True)
def _frobenius(w):
    sq = 0.0
    for j in range(w.shape[0]):
        for i in range(w.shape[1]):
            sq += w[j, i] * w[j, i]
    return math.sqrt(sq)


# ---------------------------------------------------------------------------------------------
# AFTNC, rotational: (19)-(30)


@njit(cache=True)
def aftnc_rot_pre(eta, eta_dot, rp, rv, ra, k, p, dt, mem, out, bank_idx, bank_mid,
                  bank_inv_half, bank_starts, bank_a_t, bank_row_lo, bank_row_hi, bank_b, s1,
                  s1_prev, fs_x, ftau_x, fa, fb0, fb1, c_s, c_f, s11_mask, s1f):
    """Errors, S1 = [S11; S12; S13] (24)-(25) into s1, the filters (27) and the filtered
    regressor S1f = [(S11 - S11f)/l1; S12f; -S13f] into s1f: the scheme's input
    (s1f, ftau_x) for this step. The filters start as in Open point 6 on the first step."""
    first = mem[HAS_PREV] == 0.0
    backstep(eta, eta_dot, rp, rv, ra, k, p, True, dt, mem, out)
    v = _rotational_inputs(eta, eta_dot, out)
    _kernels.rbf_bank(v, bank_idx, bank_mid, bank_inv_half, bank_starts, bank_a_t,
                      bank_row_lo, bank_row_hi, bank_b, s1)
    r1 = np.empty((3, 3))
    r1_into(eta, r1)
    if first:
        for j in range(s1.shape[0]):
            fs_x[j] = s1[j] * s11_mask[j]
        ftau_x[:] = 0.0
    else:
        _kernels.foh_step(fs_x, s1_prev, s1, fa, fb0, fb1)
        tau_end = np.empty(3)  # tau_b held over the step; tau = R1^T tau_b moves with eta
        _transpose_times(r1, mem[HELD_B:HELD_B + 3], tau_end)
        _kernels.foh_step(ftau_x, mem[HELD_A:HELD_A + 3], tau_end, fa, fb0, fb1)
    _kernels.combine(c_s, s1, c_f, fs_x, s1f)
    for i in range(3):
        for j in range(3):
            mem[HELD_R + 3 * i + j] = r1[i, j]


@njit(cache=True)
def aftnc_rot_post(eta, k, p, mem, out, s1, s1_prev):
    """The control law (30) from the estimate in out[OUT_EST:] (F13, the weights before the
    step): tau = ft - z1 - chi - F13_hat, tau_b = R1^-T tau; holds tau, tau_b and S1 for the
    next step's filters."""
    ft = np.empty(3)
    finite_time_terms(k, p, mem, out, ft)
    tau = np.empty(3)
    for i in range(3):
        tau[i] = ft[i] - out[OUT_ERR + i] - mem[CHI + i] - out[OUT_EST + i]
        out[OUT_GEN + i] = tau[i]
        mem[HELD_A + i] = tau[i]
    body_torque(eta, tau, out[OUT_CMD:OUT_CMD + 3])
    for i in range(3):
        mem[HELD_B + i] = out[OUT_CMD + i]
    s1_prev[:] = s1
    mem[HAS_PREV] = 1.0


@njit(cache=True)
def aftnc_rot_step(eta, eta_dot, rp, rv, ra, k, p, dt, mem, out, bank_idx, bank_mid,
                   bank_inv_half, bank_starts, bank_a_t, bank_row_lo, bank_row_hi, bank_b, s1,
                   s1_prev, fs_x, ftau_x, fa, fb0, fb1, c_s, c_f, s11_mask, s1f, lr, gain, c,
                   eps, b13):
    """One rotational AFTNC step with the low-rank scheme (lr: its
    `tiltquad._kernels.LowRankState`): `aftnc_rot_pre`, the scheme's update (28) and adaptive
    step (30) on S1bar = [0; 0; S13] (rows b13 ...), then `aftnc_rot_post`. Writes ``out``."""
    aftnc_rot_pre(eta, eta_dot, rp, rv, ra, k, p, dt, mem, out, bank_idx, bank_mid,
                  bank_inv_half, bank_starts, bank_a_t, bank_row_lo, bank_row_hi, bank_b, s1,
                  s1_prev, fs_x, ftau_x, fa, fb0, fb1, c_s, c_f, s11_mask, s1f)
    _kernels.lowrank_update(lr, s1f, ftau_x)
    m = s1.shape[0] - b13
    est = np.empty(3)
    _kernels.lowrank_adapt(lr, s1[b13:b13 + m], b13, out[OUT_ERR2:OUT_ERR2 + 3], gain, c, eps,
                           est)
    out[OUT_EST:OUT_EST + 3] = est
    _scheme_norms(lr, out)
    aftnc_rot_post(eta, k, p, mem, out, s1, s1_prev)


@njit(cache=True)
def rot_applied(mem, torque_b):
    """The body torque actually applied over the coming step: the held tau = R1^T tau_b and
    tau_b of the filtered torque (27)."""
    if mem[HAS_PREV] != 0.0:
        tau = np.empty(3)
        _transpose_times(_held_matrix(mem), torque_b, tau)
        for i in range(3):
            mem[HELD_A + i] = tau[i]
            mem[HELD_B + i] = torque_b[i]


# ---------------------------------------------------------------------------------------------
# AFTNC, translational: (42)-(48)


@njit(cache=True)
def aftnc_tra_pre(xi, xi_dot, eta, rp, rv, ra, k, p, dt, mem, out, net_idx, net_mid,
                  net_inv_half, net_starts, net_a_t, net_row_lo, net_row_hi, net_b, s2,
                  s2_prev, fs_x, fe_x, ff_x, fa, fb0, fb1, mass, grav, ell, target):
    """Errors, S2(|xi_dot| o xi_dot, alpha2_dot) (44) into s2, the filters (45) and the
    scheme's target y = (e2 - e2f)/l2 - f2f (46) into target; S2f is fs_x."""
    first = mem[HAS_PREV] == 0.0
    e2_old = mem[E2_PREV:E2_PREV + 3].copy()
    backstep(xi, xi_dot, rp, rv, ra, k, p, True, dt, mem, out)
    v = np.empty(6)
    for i in range(3):
        v[i] = abs(xi_dot[i]) * xi_dot[i]
        v[3 + i] = out[OUT_ALPHA_DOT + i]
    _kernels.rbf_bank(v, net_idx, net_mid, net_inv_half, net_starts, net_a_t, net_row_lo,
                      net_row_hi, net_b, s2)
    r = np.empty((3, 3))
    rot_e2b_into(eta, r)
    e2 = out[OUT_ERR2:OUT_ERR2 + 3]
    if first:
        fs_x[:] = 0.0
        fe_x[:] = e2  # e2f(0) = e2(0), Open point 6
        ff_x[:] = 0.0
    else:
        _kernels.foh_step(fs_x, s2_prev, s2, fa, fb0, fb1)
        _kernels.foh_step(fe_x, e2_old, e2, fa, fb0, fb1)
        # f2 = (R_E2B^T u + F_g)/m_v with u held: its end value uses the new attitude.
        f2_end = np.empty(3)
        _transpose_times(r, mem[HELD_B:HELD_B + 3], f2_end)
        for i in range(3):
            f2_end[i] = f2_end[i] / mass + grav[i]
        _kernels.foh_step(ff_x, mem[HELD_A:HELD_A + 3], f2_end, fa, fb0, fb1)
    for i in range(3):
        target[i] = (e2[i] - fe_x[i]) / ell - ff_x[i]
        for j in range(3):
            mem[HELD_R + 3 * i + j] = r[i, j]


@njit(cache=True)
def aftnc_tra_post(k, p, mem, out, mass, grav, s2, s2_prev):
    """The control law (48) from the estimate in out[OUT_EST:] (F2): v = ft - e1 - chi2 -
    F_g/m_v - F2_hat, u = m_v R_E2B v; holds f2 = v + F_g/m_v, u and S2."""
    ft = np.empty(3)
    finite_time_terms(k, p, mem, out, ft)
    v = np.empty(3)
    for i in range(3):
        v[i] = ft[i] - out[OUT_ERR + i] - mem[CHI + i] - grav[i] - out[OUT_EST + i]
    r = _held_matrix(mem)
    for i in range(3):
        ui = mass * (r[i, 0] * v[0] + r[i, 1] * v[1] + r[i, 2] * v[2])
        out[OUT_CMD + i] = ui
        out[OUT_GEN + i] = ui
        mem[HELD_B + i] = ui
        mem[HELD_A + i] = v[i] + grav[i]
    s2_prev[:] = s2
    mem[HAS_PREV] = 1.0


@njit(cache=True)
def aftnc_tra_step(xi, xi_dot, eta, rp, rv, ra, k, p, dt, mem, out, net_idx, net_mid,
                   net_inv_half, net_starts, net_a_t, net_row_lo, net_row_hi, net_b, s2,
                   s2_prev, fs_x, fe_x, ff_x, fa, fb0, fb1, mass, grav, ell, target, lr, gain,
                   c, eps):
    """One translational AFTNC step with the low-rank scheme (lr: its
    `tiltquad._kernels.LowRankState`): `aftnc_tra_pre`, the scheme's update (46) and adaptive
    step (48) on S2, then `aftnc_tra_post`. Writes ``out``."""
    aftnc_tra_pre(xi, xi_dot, eta, rp, rv, ra, k, p, dt, mem, out, net_idx, net_mid,
                  net_inv_half, net_starts, net_a_t, net_row_lo, net_row_hi, net_b, s2,
                  s2_prev, fs_x, fe_x, ff_x, fa, fb0, fb1, mass, grav, ell, target)
    _kernels.lowrank_update(lr, fs_x, target)
    est = np.empty(3)
    _kernels.lowrank_adapt(lr, s2, 0, out[OUT_ERR2:OUT_ERR2 + 3], gain, c, eps, est)
    out[OUT_EST:OUT_EST + 3] = est
    _scheme_norms(lr, out)
    aftnc_tra_post(k, p, mem, out, mass, grav, s2, s2_prev)


@njit(cache=True)
def tra_applied(mem, force_b, mass, grav):
    """The body force actually applied over the coming step: the held f2 = (R_E2B^T u +
    F_g)/m_v and u of the filtered f2 (45)."""
    if mem[HAS_PREV] != 0.0:
        f2 = np.empty(3)
        _transpose_times(_held_matrix(mem), force_b, f2)
        for i in range(3):
            mem[HELD_A + i] = f2[i] / mass + grav[i]
            mem[HELD_B + i] = force_b[i]


# ---------------------------------------------------------------------------------------------
# ANC: (49), (50)


@njit(cache=True)
def _anc_network(v, net_idx, net_mid, net_inv_half, net_starts, net_a_t, net_row_lo,
                 net_row_hi, net_b, s, w, gain, c, out):
    """S = S(v) into s, the estimate W^T S into out, then the sigma-modification step of W
    ((49), (50)); out gets |W| after the step (and NaN for |L|: ANC has none)."""
    _kernels.rbf_bank(v, net_idx, net_mid, net_inv_half, net_starts, net_a_t, net_row_lo,
                      net_row_hi, net_b, s)
    est = np.empty(3)
    _kernels.sigma_mod_step(w, s, out[OUT_ERR2:OUT_ERR2 + 3], gain, c, est)
    out[OUT_EST:OUT_EST + 3] = est
    out[OUT_WNORM] = _frobenius(w)
    out[OUT_LNORM] = np.nan


@njit(cache=True)
def anc_rot_step(eta, eta_dot, rp, rv, ra, k, dt, mem, out, net_idx, net_mid, net_inv_half,
                 net_starts, net_a_t, net_row_lo, net_row_hi, net_b, s13, w13, gain, c):
    """(49): alpha1 = eta_d_dot - K1 z1, tau = -K3 z2 - z1 - W^T S13, tau_b = R1^-T tau, then
    dW = Gamma (S13 z2^T - c W) (one Euler step). The net_* arrays read S13's inputs from
    `_rotational_inputs` (an `RBFBank` of S13 alone). Writes ``out``."""
    backstep(eta, eta_dot, rp, rv, ra, k, 1.0, False, dt, mem, out)
    _anc_network(_rotational_inputs(eta, eta_dot, out), net_idx, net_mid, net_inv_half,
                 net_starts, net_a_t, net_row_lo, net_row_hi, net_b, s13, w13, gain, c, out)
    tau = np.empty(3)
    for i in range(3):
        tau[i] = -k[2, i] * out[OUT_ERR2 + i] - out[OUT_ERR + i] - out[OUT_EST + i]
        out[OUT_GEN + i] = tau[i]
    body_torque(eta, tau, out[OUT_CMD:OUT_CMD + 3])
    mem[HAS_PREV] = 1.0


@njit(cache=True)
def anc_tra_step(xi, xi_dot, eta, rp, rv, ra, k, dt, mem, out, net_idx, net_mid, net_inv_half,
                 net_starts, net_a_t, net_row_lo, net_row_hi, net_b, s2, w, gain, c, mass,
                 grav):
    """(50): alpha2 = xi_d_dot - K1 e1, u = m_v R_E2B (-K3 e2 - e1 - F_g/m_v - W^T S2), then
    dW = Gamma (S2 e2^T - c W). Writes ``out``."""
    backstep(xi, xi_dot, rp, rv, ra, k, 1.0, False, dt, mem, out)
    v = np.empty(6)
    for i in range(3):
        v[i] = abs(xi_dot[i]) * xi_dot[i]
        v[3 + i] = out[OUT_ALPHA_DOT + i]
    _anc_network(v, net_idx, net_mid, net_inv_half, net_starts, net_a_t, net_row_lo,
                 net_row_hi, net_b, s2, w, gain, c, out)
    vv = np.empty(3)
    for i in range(3):
        vv[i] = -k[2, i] * out[OUT_ERR2 + i] - out[OUT_ERR + i] - grav[i] - out[OUT_EST + i]
    r = np.empty((3, 3))
    rot_e2b_into(eta, r)
    for i in range(3):
        ui = mass * (r[i, 0] * vv[0] + r[i, 1] * vv[1] + r[i, 2] * vv[2])
        out[OUT_CMD + i] = ui
        out[OUT_GEN + i] = ui
    mem[HAS_PREV] = 1.0
