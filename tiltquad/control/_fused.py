"""Compiled (numba) control steps of AFTNC and ANC: one call per subsystem and control step,
each on its subsystem's typed state (a NamedTuple of its arrays and constants).

Why: a control step is a few hundred scalar operations around the RBF bank and the estimation
scheme; written as Python and numpy on 3-vectors its cost would be interpreter overhead, not
arithmetic (docs/control.md). These kernels are the controllers' only implementation of the
equations below; `tiltquad.control.aftnc` and `tiltquad.control.anc` build the states and call
them (and so does the flight loop, `sixdof_update`), and `tests/reference_controllers.py` is an
independent numpy transcription of the paper the tests compare them with.

Equations (docs/paper.md): the backstepping errors, virtual controls (19) / (42) with exact
derivatives (Open point 4) and the integrals chi (20) / (42) (trapezoidal rule) in `backstep`; the
finite-time terms of (30) / (48) in `finite_time_terms`; AFTNC's regressors (24)-(25), (44), filters
(27), (45) and control laws (30), (48) in `aftnc_rot_pre/post`, `aftnc_tra_pre/post` around the
scheme of `tiltquad.estimation` ((28)-(29), (46)-(47)); the ANC laws (49), (50) in `anc_rot_step`,
`anc_tra_step`. Kinematics (R1, R_E2B, tau_b = R1^-T tau) come from `tiltquad.frames`.

Layouts (shared with the Python classes through the constants below):

* ``out`` (23,): command (tau_b or u), generalised (tau or u), estimate (F13 or F2), error
  (z1 or e1), error2 (z2 or e2), alpha, alpha_dot, 3 entries each, in that order; then the
  Frobenius norms of W_hat after the step and of L as used by the step (NaN for ANC).
* ``mem`` (`MEM_SIZE`,): chi, chi before this step's increment, e2 of the last step, a flag
  (1 once a step was taken), then per subsystem the values held from the last step:
  rotational tau (generalised, at the step start), tau_b, R1(eta); translational f2 at the
  step start, u, R_E2B(eta) (3x3 row-major); then AFTNC's rotational anti-windup: the cut
  c (the roll and pitch finite-time terms are scaled by 1 - c) and a flag (1 if the last
  demand was cut).
* ``k`` (6, 3): the gains K1 ... K6 (Table 1 or 2), ``p`` = 2 beta - 1.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import overload

from .. import _kernels, frames
from .._kernels import (
    LowRankState,
    lowrank_adapt,
    lowrank_leak_norm,
    lowrank_update,
    lowrank_weight_norm,
)
from ..rbf import RbfKernel, rbf_bank
from .common import SIG_FLOOR

OUT_CMD, OUT_GEN, OUT_EST, OUT_ERR, OUT_ERR2, OUT_ALPHA, OUT_ALPHA_DOT = range(0, 21, 3)
OUT_WNORM, OUT_LNORM = 21, 22
OUT_SIZE = 23
CHI, CHI_BEFORE, E2_PREV, HAS_PREV = 0, 3, 6, 9
HELD_A, HELD_B, HELD_R = 10, 13, 16  # (tau, tau_b, R1) or (f2 start, u, R_E2B)
CUT, WAS_CUT = 25, 26  # rotational anti-windup: 1 - the roll/pitch scale, 1 if cut last step
MEM_SIZE = 27

#: The signals a 6-DOF controller of these kernels logs, in the order `sixdof_update`
#: writes them (name, width).
SIGNALS = (("alpha1", 3), ("alpha1_dot", 3), ("alpha2_dot", 3), ("f13_hat", 3),
           ("f2_hat", 3), ("w_c_norm", 1), ("w_b_norm", 1), ("l1_norm", 1), ("l2_norm", 1))


class Core(NamedTuple):
    """What every subsystem step reads and writes: gains K1..K6 ``k`` (6, 3), ``p`` =
    2 beta - 1, the period ``dt`` (s), the held values ``mem`` and the outputs ``out``."""

    k: np.ndarray
    p: float
    dt: float
    mem: np.ndarray
    out: np.ndarray


class Filters(NamedTuple):
    """The exact first-order-hold step x <- a x + b0 u_start + b1 u_end of the filters (12),
    (27), (45) (`tiltquad.estimation.FirstOrderFilter`)."""

    a: float
    b0: float
    b1: float


#: Length of the AFTNC pre-states' scratch vector ``tmp``.
TMP_SIZE = 17


class AftncRotPre(NamedTuple):
    """AFTNC's rotational subsystem around its scheme: the RBF bank S1 = [S11; S12; S13] of
    (24)-(25) and its buffers, the filter states (27) and the coefficients of the filtered
    regressor S1f = c_s * S + c_f * Sf; the step's scratch ``tmp`` (`TMP_SIZE`,) and
    ``tmp_m`` (3, 3), so that a step allocates nothing."""

    core: Core
    bank: RbfKernel
    s1: np.ndarray
    s1_prev: np.ndarray
    fs_x: np.ndarray
    ftau_x: np.ndarray
    filters: Filters
    c_s: np.ndarray
    c_f: np.ndarray
    s11_mask: np.ndarray
    s1f: np.ndarray
    tmp: np.ndarray
    tmp_m: np.ndarray


class Adaptive(NamedTuple):
    """The adaptive law's constants: gain = Gamma dt, c, the regularisation eps of
    P^T L / |L| (Open point 5), and the first row b0 of the block S_bar sees."""

    gain: float
    c: float
    eps: float
    b0: int


class RollPitchCut(NamedTuple):
    """AFTNC's rotational anti-windup (`cut_roll_pitch`): the factor exp(-dt / release_time)
    by which the cut c decays per step once the demand is delivered again."""

    decay: float


class AftncRot(NamedTuple):
    """One rotational AFTNC step with the low-rank scheme and its anti-windup."""

    pre: AftncRotPre
    scheme: LowRankState
    adapt: Adaptive
    cut: RollPitchCut


class AftncTraPre(NamedTuple):
    """AFTNC's translational subsystem around its scheme: S2 of (44), the filters (45) of S2,
    e2 and f2, the nominal mass m_v (kg) and F_g / m_v (3,), the scheme's target (46); the
    step's scratch ``tmp`` (`TMP_SIZE`,) and ``tmp_m`` (3, 3)."""

    core: Core
    net: RbfKernel
    s2: np.ndarray
    s2_prev: np.ndarray
    fs_x: np.ndarray
    fe_x: np.ndarray
    ff_x: np.ndarray
    filters: Filters
    mass: float
    grav: np.ndarray
    ell: float
    target: np.ndarray
    tmp: np.ndarray
    tmp_m: np.ndarray


class AftncTra(NamedTuple):
    """One translational AFTNC step with the low-rank scheme."""

    pre: AftncTraPre
    scheme: LowRankState
    adapt: Adaptive


class AncRot(NamedTuple):
    """ANC (49) for the attitude: S13 on the rotational inputs, its weights W (m, 3)."""

    core: Core
    net: RbfKernel
    s13: np.ndarray
    w13: np.ndarray
    gain: float
    c: float


class AncTra(NamedTuple):
    """ANC (50) for the position: S2, its weights W (m, 3), m_v and F_g / m_v."""

    core: Core
    net: RbfKernel
    s2: np.ndarray
    w: np.ndarray
    gain: float
    c: float
    mass: float
    grav: np.ndarray


class SixDofKernel(NamedTuple):
    """A 6-DOF controller: a rotational (`AftncRot` or `AncRot`) and a translational
    (`AftncTra` or `AncTra`) subsystem state, coupled through R_E2B(eta) in the force."""

    rot: NamedTuple
    tra: NamedTuple


@njit(cache=True)
def sig(x, k):
    """sig^k(x) = sign(x) |x|^k (0 at 0)."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** k, x)


@njit(cache=True)
def backstep(x, x_dot, rp, rv, ra, core, finite_time):
    """Errors e1 = x - x_d, alpha, alpha_dot, e2 = x_dot - alpha into ``out``; advances chi
    in ``mem`` (the old value kept as chi-before). With finite_time, alpha = x_d_dot - K1 e1 -
    K2 sig^p(e1) (19) / (42) and alpha_dot = x_d_ddot - K1 e1_dot - K2 p |e1|^(p-1) e1_dot
    with |e1| floored at SIG_FLOOR; else the ANC form alpha = x_d_dot - K1 e1."""
    k, p, out, mem = core.k, core.p, core.out, core.mem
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
    h = 0.5 * core.dt
    for i in range(3):
        mem[CHI_BEFORE + i] = mem[CHI + i]
        if mem[HAS_PREV] != 0.0:
            mem[CHI + i] = mem[CHI + i] + h * (mem[E2_PREV + i] + out[OUT_ERR2 + i])
        mem[E2_PREV + i] = out[OUT_ERR2 + i]


@njit(cache=True)
def finite_time_terms(core, ft):
    """ft = -K3 e2 - K5 e2 (chi.chi) - K4 sig^p(e2) - K6 e2 (chi.sig^p(chi)) of (30) / (48)."""
    k, p, mem, out = core.k, core.p, core.mem, core.out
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
def release_cut(core, cut):
    """At the start of a rotational AFTNC step: the cut c decays by ``cut.decay`` if the last
    demand was delivered (held while the allocation cuts it)."""
    mem = core.mem
    if mem[WAS_CUT] == 0.0:
        mem[CUT] = cut.decay * mem[CUT]
    mem[WAS_CUT] = 0.0


@njit(cache=True)
def cut_roll_pitch(core, torque_b):
    """Anti-windup of the rotational AFTNC when the torque demand of the step was cut to the
    applied ``torque_b`` (3,): r = (tau_app . tau_dem) / |tau_dem|^2 over the roll and pitch
    body components, clipped to [0, 1] (the fraction of the roll/pitch demand delivered), and
    c = max(c, 1 - r): the roll and pitch finite-time terms of (30) are scaled by 1 - c from
    the next step on (`aftnc_rot_post`), so the demand returns toward what the rotors can
    give instead of trading the position force away for it. Nothing else changes."""
    mem, out = core.mem, core.out
    num = 0.0
    den = 0.0
    for i in range(2):
        num += torque_b[i] * out[OUT_CMD + i]
        den += out[OUT_CMD + i] * out[OUT_CMD + i]
    if den > 0.0:
        r = min(max(num / den, 0.0), 1.0)
        mem[CUT] = max(mem[CUT], 1.0 - r)
    mem[WAS_CUT] = 1.0


@njit(cache=True)
def hold_integral(core):
    """Undo this step's increment of chi (conditional integration, an anti-windup used only
    while the actuators cannot deliver the demand; the paper has no limits)."""
    mem = core.mem
    for i in range(3):
        mem[CHI + i] = mem[CHI_BEFORE + i]


@njit(cache=True)
def _held(mem, i, j):
    """Entry (i, j) of the held matrix (row-major in mem[HELD_R:HELD_R + 9])."""
    return mem[HELD_R + 3 * i + j]


@njit(cache=True)
def _transpose_times(r, v, out):
    for j in range(3):
        out[j] = r[0, j] * v[0] + r[1, j] * v[1] + r[2, j] * v[2]


@njit(cache=True)
def _held_transpose_times(mem, j, v):
    """(R^T v)[j] for the held matrix R and v (3,)."""
    return _held(mem, 0, j) * v[0] + _held(mem, 1, j) * v[1] + _held(mem, 2, j) * v[2]


@njit(cache=True)
def _rotational_inputs(eta, eta_dot, out):
    """The vector v = [phi, theta, eta_dot, z2, alpha1, alpha1_dot] (14,) the rotational
    networks read their inputs from (`tiltquad.control.common.ROTATIONAL_INPUTS`)."""
    v = np.empty(14)
    _rotational_inputs_into(eta, eta_dot, out, v)
    return v


@njit(cache=True)
def _rotational_inputs_into(eta, eta_dot, out, v):
    """`_rotational_inputs` into v (14,)."""
    v[0], v[1] = eta[0], eta[1]
    for i in range(3):
        v[2 + i] = eta_dot[i]
        v[5 + i] = out[OUT_ERR2 + i]
        v[8 + i] = out[OUT_ALPHA + i]
        v[11 + i] = out[OUT_ALPHA_DOT + i]
    return v


@njit(cache=True)
def _frobenius(w):
    """|W| (Frobenius) of a C-contiguous (m, 3) array, its squares summed in vector lanes
    (`tiltquad._kernels._dot`: a fixed order, the same bits on every CPU)."""
    flat = w.reshape(w.shape[0] * w.shape[1])
    return math.sqrt(_kernels._dot(flat, flat))


@njit(cache=True)
def _scheme_norms(scheme, out):
    out[OUT_WNORM] = lowrank_weight_norm(scheme)
    out[OUT_LNORM] = lowrank_leak_norm(scheme)


# ---------------------------------------------------------------------------------------------
# AFTNC, rotational: (19)-(30)


@njit(cache=True)
def aftnc_rot_pre(st, eta, eta_dot, rp, rv, ra):
    """Errors, S1 = [S11; S12; S13] (24)-(25) into s1, the filters (27) and the filtered
    regressor S1f = [(S11 - S11f)/l1; S12f; -S13f] into s1f: the scheme's input
    (s1f, ftau_x) for this step. The filters start as in Open point 6 on the first step."""
    core, f = st.core, st.filters
    mem = core.mem
    first = mem[HAS_PREV] == 0.0
    backstep(eta, eta_dot, rp, rv, ra, core, True)
    v = st.tmp[0:14]
    _rotational_inputs_into(eta, eta_dot, core.out, v)
    rbf_bank(v, st.bank, st.s1)
    r1 = st.tmp_m
    frames.r1_into(eta, r1)
    if first:
        for j in range(st.s1.shape[0]):
            st.fs_x[j] = st.s1[j] * st.s11_mask[j]
        st.ftau_x[:] = 0.0
    else:
        _kernels.foh_step(st.fs_x, st.s1_prev, st.s1, f.a, f.b0, f.b1)
        tau_end = st.tmp[14:17]  # tau_b held over the step; tau = R1^T tau_b moves with eta
        _transpose_times(r1, mem[HELD_B:HELD_B + 3], tau_end)
        _kernels.foh_step(st.ftau_x, mem[HELD_A:HELD_A + 3], tau_end, f.a, f.b0, f.b1)
    _kernels.combine(st.c_s, st.s1, st.c_f, st.fs_x, st.s1f)
    for i in range(3):
        for j in range(3):
            mem[HELD_R + 3 * i + j] = r1[i, j]


@njit(cache=True)
def aftnc_rot_post(st, eta):
    """The control law (30) from the estimate in out[OUT_EST:] (F13, the weights before the
    step): tau = ft - z1 - chi - F13_hat, tau_b = R1^-T tau, with the roll and pitch entries
    of ft scaled by 1 - c (the anti-windup's cut, `cut_roll_pitch`; c = 0 unless a demand was
    cut: the paper's law); holds tau, tau_b and S1 for the next step's filters."""
    core = st.core
    mem, out = core.mem, core.out
    ft = st.tmp[0:3]
    finite_time_terms(core, ft)
    for i in range(2):
        ft[i] *= 1.0 - mem[CUT]
    tau = st.tmp[3:6]
    for i in range(3):
        tau[i] = ft[i] - out[OUT_ERR + i] - mem[CHI + i] - out[OUT_EST + i]
        out[OUT_GEN + i] = tau[i]
        mem[HELD_A + i] = tau[i]
    frames.body_torque_into(eta, tau, out[OUT_CMD:OUT_CMD + 3])
    for i in range(3):
        mem[HELD_B + i] = out[OUT_CMD + i]
    _kernels.copy_into(st.s1_prev, st.s1)
    mem[HAS_PREV] = 1.0


@njit(cache=True)
def aftnc_rot_step(st, eta, eta_dot, rp, rv, ra):
    """One rotational AFTNC step with the low-rank scheme: `release_cut`, `aftnc_rot_pre`,
    the scheme's update (28) and adaptive step (30) on S1bar = [0; 0; S13] (rows b0 ...),
    then `aftnc_rot_post`. Writes ``out``."""
    pre, sc, ad = st.pre, st.scheme, st.adapt
    release_cut(pre.core, st.cut)
    aftnc_rot_pre(pre, eta, eta_dot, rp, rv, ra)
    lowrank_update(sc, pre.s1f, pre.ftau_x)
    out = pre.core.out
    m = pre.s1.shape[0] - ad.b0
    est = pre.tmp[0:3]
    lowrank_adapt(sc, pre.s1[ad.b0:ad.b0 + m], ad.b0, out[OUT_ERR2:OUT_ERR2 + 3], ad.gain,
                  ad.c, ad.eps, est)
    for i in range(3):
        out[OUT_EST + i] = est[i]
    _scheme_norms(sc, out)
    aftnc_rot_post(pre, eta)


@njit(cache=True)
def rot_applied(core, torque_b):
    """The body torque actually applied over the coming step: the held tau = R1^T tau_b and
    tau_b of the filtered torque (27)."""
    mem = core.mem
    if mem[HAS_PREV] != 0.0:
        t0 = _held_transpose_times(mem, 0, torque_b)
        t1 = _held_transpose_times(mem, 1, torque_b)
        t2 = _held_transpose_times(mem, 2, torque_b)
        mem[HELD_A], mem[HELD_A + 1], mem[HELD_A + 2] = t0, t1, t2
        for i in range(3):
            mem[HELD_B + i] = torque_b[i]


# ---------------------------------------------------------------------------------------------
# AFTNC, translational: (42)-(48)


@njit(cache=True)
def aftnc_tra_pre(st, xi, xi_dot, eta, rp, rv, ra):
    """Errors, S2(|xi_dot| o xi_dot, alpha2_dot) (44) into s2, the filters (45) and the
    scheme's target y = (e2 - e2f)/l2 - f2f (46) into target; S2f is fs_x."""
    core, f = st.core, st.filters
    mem, out = core.mem, core.out
    first = mem[HAS_PREV] == 0.0
    e2_old = st.tmp[0:3]
    _kernels.copy_into(e2_old, mem[E2_PREV:E2_PREV + 3])
    backstep(xi, xi_dot, rp, rv, ra, core, True)
    v = st.tmp[3:9]
    for i in range(3):
        v[i] = abs(xi_dot[i]) * xi_dot[i]
        v[3 + i] = out[OUT_ALPHA_DOT + i]
    rbf_bank(v, st.net, st.s2)
    r = st.tmp_m
    frames.rot_e2b_into(eta, r)
    e2 = out[OUT_ERR2:OUT_ERR2 + 3]
    if first:
        st.fs_x[:] = 0.0
        _kernels.copy_into(st.fe_x, e2)  # e2f(0) = e2(0), Open point 6
        st.ff_x[:] = 0.0
    else:
        _kernels.foh_step(st.fs_x, st.s2_prev, st.s2, f.a, f.b0, f.b1)
        _kernels.foh_step(st.fe_x, e2_old, e2, f.a, f.b0, f.b1)
        # f2 = (R_E2B^T u + F_g)/m_v with u held: its end value uses the new attitude.
        f2_end = st.tmp[9:12]
        _transpose_times(r, mem[HELD_B:HELD_B + 3], f2_end)
        for i in range(3):
            f2_end[i] = f2_end[i] / st.mass + st.grav[i]
        _kernels.foh_step(st.ff_x, mem[HELD_A:HELD_A + 3], f2_end, f.a, f.b0, f.b1)
    for i in range(3):
        st.target[i] = (e2[i] - st.fe_x[i]) / st.ell - st.ff_x[i]
        for j in range(3):
            mem[HELD_R + 3 * i + j] = r[i, j]


@njit(cache=True)
def aftnc_tra_post(st):
    """The control law (48) from the estimate in out[OUT_EST:] (F2): v = ft - e1 - chi2 -
    F_g/m_v - F2_hat, u = m_v R_E2B v; holds f2 = v + F_g/m_v, u and S2."""
    core = st.core
    mem, out = core.mem, core.out
    ft = st.tmp[0:3]
    finite_time_terms(core, ft)
    v = st.tmp[3:6]
    for i in range(3):
        v[i] = ft[i] - out[OUT_ERR + i] - mem[CHI + i] - st.grav[i] - out[OUT_EST + i]
    for i in range(3):
        ui = st.mass * (_held(mem, i, 0) * v[0] + _held(mem, i, 1) * v[1]
                        + _held(mem, i, 2) * v[2])
        out[OUT_CMD + i] = ui
        out[OUT_GEN + i] = ui
        mem[HELD_B + i] = ui
        mem[HELD_A + i] = v[i] + st.grav[i]
    _kernels.copy_into(st.s2_prev, st.s2)
    mem[HAS_PREV] = 1.0


@njit(cache=True)
def aftnc_tra_step(st, xi, xi_dot, eta, rp, rv, ra):
    """One translational AFTNC step with the low-rank scheme: `aftnc_tra_pre`, the scheme's
    update (46) and adaptive step (48) on S2, then `aftnc_tra_post`. Writes ``out``."""
    pre, sc, ad = st.pre, st.scheme, st.adapt
    aftnc_tra_pre(pre, xi, xi_dot, eta, rp, rv, ra)
    lowrank_update(sc, pre.fs_x, pre.target)
    out = pre.core.out
    est = pre.tmp[0:3]
    lowrank_adapt(sc, pre.s2, 0, out[OUT_ERR2:OUT_ERR2 + 3], ad.gain, ad.c, ad.eps, est)
    for i in range(3):
        out[OUT_EST + i] = est[i]
    _scheme_norms(sc, out)
    aftnc_tra_post(pre)


@njit(cache=True)
def tra_applied(st, force_b):
    """The body force actually applied over the coming step: the held f2 = (R_E2B^T u +
    F_g)/m_v and u of the filtered f2 (45)."""
    mem = st.core.mem
    if mem[HAS_PREV] != 0.0:
        for i in range(3):
            mem[HELD_A + i] = _held_transpose_times(mem, i, force_b) / st.mass + st.grav[i]
        for i in range(3):
            mem[HELD_B + i] = force_b[i]


# ---------------------------------------------------------------------------------------------
# ANC: (49), (50)


@njit(cache=True)
def _anc_network(v, net, s, w, gain, c, out):
    """S = S(v) into s, the estimate W^T S into out, then the sigma-modification step of W
    ((49), (50)); out gets |W| after the step (and NaN for |L|: ANC has none)."""
    rbf_bank(v, net, s)
    _kernels.sigma_mod_step(w, s, out[OUT_ERR2:OUT_ERR2 + 3], gain, c,
                            out[OUT_EST:OUT_EST + 3])
    out[OUT_WNORM] = _frobenius(w)
    out[OUT_LNORM] = np.nan


@njit(cache=True, _nrt=True)  # allocates; its callers count no references
def anc_rot_step(st, eta, eta_dot, rp, rv, ra):
    """(49): alpha1 = eta_d_dot - K1 z1, tau = -K3 z2 - z1 - W^T S13, tau_b = R1^-T tau, then
    dW = Gamma (S13 z2^T - c W) (one Euler step). The net reads S13's inputs from
    `_rotational_inputs` (an `RBFBank` of S13 alone). Writes ``out``."""
    core = st.core
    out = core.out
    backstep(eta, eta_dot, rp, rv, ra, core, False)
    _anc_network(_rotational_inputs(eta, eta_dot, out), st.net, st.s13, st.w13, st.gain,
                 st.c, out)
    k = core.k
    for i in range(3):
        out[OUT_GEN + i] = -k[2, i] * out[OUT_ERR2 + i] - out[OUT_ERR + i] - out[OUT_EST + i]
    frames.body_torque_into(eta, out[OUT_GEN:OUT_GEN + 3], out[OUT_CMD:OUT_CMD + 3])
    core.mem[HAS_PREV] = 1.0


@njit(cache=True, _nrt=True)  # allocates; its callers count no references
def anc_tra_step(st, xi, xi_dot, eta, rp, rv, ra):
    """(50): alpha2 = xi_d_dot - K1 e1, u = m_v R_E2B (-K3 e2 - e1 - F_g/m_v - W^T S2), then
    dW = Gamma (S2 e2^T - c W). Writes ``out``."""
    core = st.core
    out = core.out
    backstep(xi, xi_dot, rp, rv, ra, core, False)
    v = np.empty(6)
    for i in range(3):
        v[i] = abs(xi_dot[i]) * xi_dot[i]
        v[3 + i] = out[OUT_ALPHA_DOT + i]
    _anc_network(v, st.net, st.s2, st.w, st.gain, st.c, out)
    k, g = core.k, st.grav
    v0 = -k[2, 0] * out[OUT_ERR2] - out[OUT_ERR] - g[0] - out[OUT_EST]
    v1 = -k[2, 1] * out[OUT_ERR2 + 1] - out[OUT_ERR + 1] - g[1] - out[OUT_EST + 1]
    v2 = -k[2, 2] * out[OUT_ERR2 + 2] - out[OUT_ERR + 2] - g[2] - out[OUT_EST + 2]
    r = np.empty((3, 3))
    frames.rot_e2b_into(eta, r)
    for i in range(3):
        ui = st.mass * (r[i, 0] * v0 + r[i, 1] * v1 + r[i, 2] * v2)
        out[OUT_CMD + i] = ui
        out[OUT_GEN + i] = ui
    core.mem[HAS_PREV] = 1.0


# ---------------------------------------------------------------------------------------------
# The 6-DOF controller (the flight loop's controller stage for the built-ins)


def rot_step(st, eta, eta_dot, rp, rv, ra):
    """The rotational subsystem's step (`aftnc_rot_step` or `anc_rot_step`, by state type)."""


def tra_step(st, xi, xi_dot, eta, rp, rv, ra):
    """The translational subsystem's step (`aftnc_tra_step` or `anc_tra_step`)."""


def core_of(st):
    """The `Core` of a subsystem state."""


def applied_torque(st, torque_b):
    """Tell the rotational subsystem the applied body torque (AFTNC's filters; ANC: none)."""


def applied_force(st, force_b):
    """Tell the translational subsystem the applied body force (AFTNC's filters; ANC: none)."""


def _is(x, cls):
    return getattr(x, "instance_class", None) is cls


# `sixdof_update` and the dispatch below count no references (``_nrt=False``): numba would
# otherwise increment and decrement the count of every array of the controller's state at
# each call (docs/flight-loop.md, "Speed"). The AFTNC steps allocate nothing (their scratch
# lives in the states) and are compiled as part of it; the ANC steps allocate and are
# compiled with reference counting (``_nrt=True``).


@overload(rot_step)
def _rot_step(st, eta, eta_dot, rp, rv, ra):
    if _is(st, AftncRot):
        return lambda st, eta, eta_dot, rp, rv, ra: aftnc_rot_step(st, eta, eta_dot, rp, rv, ra)
    if _is(st, AncRot):
        return lambda st, eta, eta_dot, rp, rv, ra: anc_rot_step(st, eta, eta_dot, rp, rv, ra)


@overload(tra_step)
def _tra_step(st, xi, xi_dot, eta, rp, rv, ra):
    if _is(st, AftncTra):
        return lambda st, xi, xi_dot, eta, rp, rv, ra: aftnc_tra_step(st, xi, xi_dot, eta, rp,
                                                                       rv, ra)
    if _is(st, AncTra):
        return lambda st, xi, xi_dot, eta, rp, rv, ra: anc_tra_step(st, xi, xi_dot, eta, rp,
                                                                     rv, ra)


@overload(core_of)
def _core_of(st):
    if _is(st, AftncRot) or _is(st, AftncTra):
        return lambda st: st.pre.core
    if _is(st, AncRot) or _is(st, AncTra):
        return lambda st: st.core


@overload(applied_torque)
def _applied_torque(st, torque_b):
    if _is(st, AftncRot):
        def impl(st, torque_b):
            cut_roll_pitch(st.pre.core, torque_b)
            rot_applied(st.pre.core, torque_b)
        return impl
    if _is(st, AncRot):
        return lambda st, torque_b: None


@overload(applied_force)
def _applied_force(st, force_b):
    if _is(st, AftncTra):
        return lambda st, force_b: tra_applied(st.pre, force_b)
    if _is(st, AncTra):
        return lambda st, force_b: None


@njit(cache=True, _nrt=False)  # no reference counting (see `rot_step`'s dispatch)
def sixdof_update(ck, seen, ref, wrench, signals):
    """One 6-DOF step from the measured state vector ``seen`` (15,) and the reference row
    ``ref`` (2, 3, 3): both subsystems, the wrench [u; tau_b] into ``wrench`` (6,) and the
    `SIGNALS` into ``signals``."""
    rot_step(ck.rot, seen[6:9], seen[9:12], ref[0, 0], ref[0, 1], ref[0, 2])
    tra_step(ck.tra, seen[0:3], seen[3:6], seen[6:9], ref[1, 0], ref[1, 1], ref[1, 2])
    ro, to = core_of(ck.rot).out, core_of(ck.tra).out
    for i in range(3):
        wrench[i] = to[OUT_CMD + i]
        wrench[3 + i] = ro[OUT_CMD + i]
        signals[i] = ro[OUT_ALPHA + i]
        signals[3 + i] = ro[OUT_ALPHA_DOT + i]
        signals[6 + i] = to[OUT_ALPHA_DOT + i]
        signals[9 + i] = ro[OUT_EST + i]
        signals[12 + i] = to[OUT_EST + i]
    signals[15] = ro[OUT_WNORM]
    signals[16] = to[OUT_WNORM]
    signals[17] = ro[OUT_LNORM]
    signals[18] = to[OUT_LNORM]


@njit(cache=True)
def sixdof_applied(ck, achieved):
    """The wrench [u; tau_b] (6,) applied over the coming step when the demand was cut: the
    filters see it (AFTNC), AFTNC's roll and pitch finite-time terms are cut
    (`cut_roll_pitch`) and the integral terms chi1, chi2 hold this step (conditional
    integration); anti-windups."""
    applied_torque(ck.rot, achieved[3:6])
    applied_force(ck.tra, achieved[0:3])
    hold_integral(core_of(ck.rot))
    hold_integral(core_of(ck.tra))
