"""Pieces shared by the AFTNC (Sect. 3.3-3.4) and ANC (49)-(50) controllers: the RBF layouts
of S11, S12, S13 (rotational) and S2 (translational), the floor of the signed-power
derivative, and the result objects (the virtual controls and sig^k are in `control._fused`).
The equations and the open points cited here are in docs/paper.md.

Virtual-control derivatives (Open point 4): alpha_dot is computed exactly from the measured
rates and the reference's analytic second derivative,
d/dt sig^k(z) = k |z|^(k-1) z_dot, with |z| floored at ``SIG_FLOOR`` = 1e-9 where k - 1 < 0
(with k = 2 beta - 1 = 97/101 the factor is at most 2.3 there). No numerical differentiation.

RBF layouts (Open point 7; the paper gives only m1 = 512 and m2 = 125). Each network sees the
variables its function depends on (a subset, or a difference, of the paper's inputs
z = [eta, eta_dot, alpha1, alpha1_dot] and eps = [|xi_dot| o xi_dot, alpha2_dot]); yaw psi is
left out of the rotational inputs because J, C and tau_f do not depend on it:

* S11 for F11 = J(eta) z2: [phi, theta, z2] (5 inputs);
* S12 for F12 = (C - J_dot) z2: [phi, theta, eta_dot, z2] (8 inputs);
* S13 for F13 = tau_f - C alpha1 - J alpha1_dot: [phi, theta, eta_dot, alpha1, alpha1_dot] (11);
* S2 for F2 = F_f / m_v - alpha2_dot: [|xi_dot| o xi_dot, alpha2_dot] (6).

Centres are scrambled Halton points with a different seed per network (so S11, S12, S13 are
different functions and the blocks of S1 cannot be linearly dependent by construction), widths
equal to the mean nearest-neighbour spacing (`tiltquad.rbf`). The boxes cover the paper's
scenario with margin (docs/paper.md, "RBF layout", lists them and the ranges a flight
meets).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..rbf import RBFBank, RBFNetwork
from ..state import Wrench

#: Floor on |z| in the derivative of sig^k(z) for k < 1 (Open point 4).
SIG_FLOOR = 1e-9

# Input boxes, physical units: angles rad, rates rad/s, alpha1 rad/s, alpha1_dot rad/s^2.
_ANG = (-1.4, 1.4)
_RATE = (-3.0, 3.0)
_Z2 = (-3.0, 3.0)
_ALPHA1 = (-4.0, 4.0)
_ALPHA1_DOT = (-8.0, 8.0)
# Translational: |v| v in m^2/s^2, alpha2_dot in m/s^2.
_VV = (-8.0, 8.0)
_ALPHA2_DOT = (-20.0, 20.0)


def _box(*ranges: tuple[float, float], repeat: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.concatenate([np.full(n, r[0]) for r, n in zip(ranges, repeat)])
    hi = np.concatenate([np.full(n, r[1]) for r, n in zip(ranges, repeat)])
    return lo, hi


#: Positions of each rotational network's inputs in the vector
#: v = [phi, theta, eta_dot (3), z2 (3), alpha1 (3), alpha1_dot (3)] (14 entries).
ROTATIONAL_INPUTS = (
    [0, 1, 5, 6, 7],
    [0, 1, 2, 3, 4, 5, 6, 7],
    [0, 1, 2, 3, 4, 8, 9, 10, 11, 12, 13],
)


def rotational_bank(nodes: int, seed: int = 0) -> RBFBank:
    """S11, S12, S13 of (24) stacked as in S1 of (25), evaluated on the vector
    v of `ROTATIONAL_INPUTS`; shape (3 m1,)."""
    return RBFBank(list(rotational_networks(nodes, seed)), list(ROTATIONAL_INPUTS))


def rotational_networks(nodes: int, seed: int = 0) -> tuple[RBFNetwork, RBFNetwork, RBFNetwork]:
    """The three RBF networks S11, S12, S13 of (24), ``nodes`` = m1 nodes each."""
    seeds = np.random.SeedSequence(seed).spawn(3)
    specs = [
        _box(_ANG, _Z2, repeat=(2, 3)),
        _box(_ANG, _RATE, _Z2, repeat=(2, 3, 3)),
        _box(_ANG, _RATE, _ALPHA1, _ALPHA1_DOT, repeat=(2, 3, 3, 3)),
    ]
    return tuple(  # type: ignore[return-value]
        RBFNetwork.halton(nodes, lo, hi, seed=np.random.default_rng(s))
        for (lo, hi), s in zip(specs, seeds)
    )


def translational_network(nodes: int, seed: int = 0) -> RBFNetwork:
    """The RBF network S2 of (44), ``nodes`` = m2 nodes."""
    s = np.random.SeedSequence(seed).spawn(4)[3]
    lo, hi = _box(_VV, _ALPHA2_DOT, repeat=(3, 3))
    return RBFNetwork.halton(nodes, lo, hi, seed=np.random.default_rng(s))


class SubsystemOutput(NamedTuple):
    """One step of a subsystem controller (an immutable named tuple: cheap to make at 1 kHz).

    Attributes:
        command: the body-frame output, (3,): torque tau_b (N m) or force u (N).
        generalised: the paper's output, (3,): tau = R1^T tau_b (N m), or u itself.
        estimate: the network's estimate of the unknown term, (3,): F13 (N m) or F2 (m/s^2).
        error: tracking error z1 = eta - eta_d (rad) or e1 = xi - xi_d (m), (3,).
        error2: z2 = eta_dot - alpha1 or e2 = xi_dot - alpha2, (3,).
        alpha, alpha_dot: the virtual control and its derivative, (3,).
        weight_norm: Frobenius norm of the weights W_hat after the step.
        leak_norm: Frobenius norm of the leakage term L used by the step (NaN for ANC,
            which has none).
    """

    command: np.ndarray
    generalised: np.ndarray
    estimate: np.ndarray
    error: np.ndarray
    error2: np.ndarray
    alpha: np.ndarray
    alpha_dot: np.ndarray
    weight_norm: float
    leak_norm: float


class ControlOutput(NamedTuple):
    """One step of a 6-DOF controller: the body wrench and both subsystems' signals."""

    wrench: Wrench
    rotational: SubsystemOutput
    translational: SubsystemOutput
