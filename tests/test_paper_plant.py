"""PaperPlant (eq. 3) against independent oracles, and the true F13 / F2 terms."""

import numpy as np
import pytest

from tiltquad import frames
from tiltquad.plants import PaperPlant, damping_force, damping_torque, true_f2, true_f13
from tiltquad.state import VehicleParams, Wrench
from tiltquad.uncertainty import Uncertainty

PARAMS = VehicleParams(2.878, np.array([0.04463, 0.04463, 0.08844]), np.array([0, 0, -9.81]))
rng = np.random.default_rng(3)


@pytest.mark.parametrize("k", range(10))
def test_derivative_matches_euler_lagrange_form(k):
    # J eta_ddot + C eta_dot = R1^T (tau_b + tau_f^b) with the Christoffel C (frames) as oracle
    # for the plant's Newton-Euler evaluation; m xi_ddot = R_E2B^T u + F_g + F_f.
    plant = PaperPlant(PARAMS)
    t = rng.uniform(0, 20)
    x = np.concatenate([rng.normal(size=3), rng.normal(size=3),
                        rng.uniform(-1.2, 1.2, 3), rng.normal(0, 2, 3)])
    w = Wrench(rng.normal(0, 10, 3), rng.normal(0, 0.5, 3))
    dx = plant.derivative(t, x, w)
    unc = plant.uncertainty
    eta, eta_dot = x[6:9], x[9:12]
    inertia = unc.inertia(t, PARAMS.inertia)
    jm, c = frames.inertia_and_coriolis(eta, eta_dot, inertia)
    omega = frames.r1(eta) @ eta_dot
    rhs = frames.r1(eta).T @ (w.torque + damping_torque(omega, unc.rot_damping(t)))
    np.testing.assert_allclose(jm @ dx[9:12] + c @ eta_dot, rhs, rtol=1e-10, atol=1e-12)
    force = (frames.rot_e2b(eta).T @ w.force + PARAMS.weight
             + damping_force(x[3:6], unc.trans_damping(t)))
    np.testing.assert_allclose(PARAMS.mass * dx[3:6], force, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dx[0:3], x[3:6])
    np.testing.assert_allclose(dx[6:9], eta_dot)


def test_free_fall_is_exact():
    plant = PaperPlant(PARAMS, Uncertainty.none())
    for _ in range(500):
        s = plant.step(Wrench(np.zeros(3), np.zeros(3)))
    assert s.t == pytest.approx(0.5, abs=1e-15)
    np.testing.assert_allclose(s.xi, [0, 0, -0.5 * 9.81 * 0.25], atol=1e-12)


def test_torque_free_rotation_conserves_energy_and_momentum():
    # No damping, constant inertia: kinetic energy and world angular momentum are invariants.
    plant = PaperPlant(PARAMS, Uncertainty.none(), eta0=np.array([0.2, -0.3, 0.1]))
    plant.x[9:12] = [1.0, -0.5, 0.8]
    s0 = plant.state

    def invariants(s):
        body_l = PARAMS.inertia * s.omega_b
        return 0.5 * s.omega_b @ body_l, frames.rot_e2b(s.eta).T @ body_l

    e0, l0 = invariants(s0)
    for _ in range(2000):
        s = plant.step(Wrench(np.zeros(3), np.zeros(3)))
    e1, l1 = invariants(s)
    assert e1 == pytest.approx(e0, rel=1e-9)
    np.testing.assert_allclose(l1, l0, rtol=1e-9, atol=1e-12)


def test_rk4_step_is_converged():
    def run(substeps):
        plant = PaperPlant(PARAMS, substeps=substeps, eta0=np.array([0.1, 0.2, 0.3]))
        for k in range(300):
            s = plant.step(Wrench(np.array([0.5, -0.3, 30.0]),
                                  np.array([0.02 * np.sin(k / 50), 0.01, -0.01])))
        return np.concatenate([s.xi, s.eta])

    np.testing.assert_allclose(run(1), run(8), atol=1e-11)


def test_true_terms_batch():
    n = 20
    t = rng.uniform(0, 20, n)
    eta, eta_dot = rng.uniform(-1, 1, (n, 3)), rng.normal(size=(n, 3))
    a1, a1d = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    unc = Uncertainty()
    f13 = true_f13(t, eta, eta_dot, a1, a1d, PARAMS, unc)
    for k in range(n):
        jm, c = frames.inertia_and_coriolis(eta[k], eta_dot[k], unc.inertia(t[k], PARAMS.inertia))
        omega = frames.r1(eta[k]) @ eta_dot[k]
        tau_f = frames.r1(eta[k]).T @ damping_torque(omega, unc.rot_damping(t[k]))
        np.testing.assert_allclose(f13[k], tau_f - c @ a1[k] - jm @ a1d[k], rtol=1e-12,
                                   atol=1e-14)
    xi_dot, a2d = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    f2 = true_f2(t, xi_dot, a2d, PARAMS, unc)
    np.testing.assert_allclose(
        f2[3], damping_force(xi_dot[3], unc.trans_damping(t[3])) / PARAMS.mass - a2d[3])


def test_table_values():
    unc = Uncertainty()
    t = 0.7
    np.testing.assert_allclose(
        unc.inertia(t, PARAMS.inertia),
        [0.04463 + 0.01 * np.sin(2 * t), 0.04463 + 0.01 * np.sin(4 * t + 1),
         0.08844 + 0.02 * np.sin(3 * t - 2)])
    np.testing.assert_allclose(
        unc.rot_damping(t), [0.5 + 0.1 * np.sin(5 * t + 2), 0.5 + 0.2 * np.sin(2 * t - 1), 0.6])
    np.testing.assert_allclose(
        unc.trans_damping(t),
        [0.7 + 0.2 * np.cos(5 * t), 0.7 + 0.3 * np.sin(5 * t - 3), 0.7 + 0.2 * np.sin(2 * t - 1)])
