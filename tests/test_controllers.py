"""AFTNC (Sect. 3.3-3.4) and ANC ((49), (50)): gains, first-step outputs, closed loop."""

import dataclasses
import math

import numpy as np
import pytest

from tiltquad import frames
from tiltquad.control import (
    RotationalGains,
    TranslationalGains,
    make_controller,
)
from tiltquad.plants import PaperPlant
from tiltquad.references import PAPER_REFERENCE, Combined, Constant
from tiltquad.state import State, VehicleParams
from tiltquad.uncertainty import Uncertainty

PARAMS = VehicleParams(2.878, np.array([0.04463, 0.04463, 0.08844]), np.array([0, 0, -9.81]))


def test_defaults_are_tables_1_and_2():
    r, t = RotationalGains(), TranslationalGains()
    assert (r.k1, r.k2, r.k3, r.k4, r.k5, r.k6) == ((0.6,) * 3, (1.6,) * 3, (0.4,) * 3,
                                                    (1.6,) * 3, (0.4,) * 3, (2.0,) * 3)
    assert (r.c, r.gamma, r.ell, r.delta, r.nodes) == (0.1, 0.4, 0.01, 100.0, 512)
    assert r.beta == pytest.approx(99 / 101)
    assert (t.k1, t.k2, t.k3, t.k4, t.k5, t.k6) == ((2.1,) * 3, (3.0,) * 3, (1.4,) * 3,
                                                    (3.0,) * 3, (1.4,) * 3, (3.0,) * 3)
    assert (t.c, t.gamma, t.ell, t.delta, t.nodes) == (0.01, 0.1, 0.01, 100.0, 125)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.c = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("field, value, match", [
    ("beta", 1.0, "beta must be in"), ("beta", 0.0, "beta must be in"),
    ("k3", (0.4, -1.0, 0.4), "k3 must be 3 positive"), ("gamma", 0.0, "gamma must be positive"),
    ("nodes", 1, "nodes must be an integer >= 2"), ("delta", float("nan"), "delta must be"),
])
def test_bad_gains_are_rejected_with_their_name(field, value, match):
    with pytest.raises(ValueError, match=match):
        RotationalGains(**{field: value})


@pytest.mark.parametrize("name", ["aftnc", "anc"])
def test_at_rest_on_the_reference_the_output_is_hover(name):
    ctrl = make_controller(name, PARAMS)
    ref = Combined(attitude=Constant((0.0, 0.0, 0.0)), position=Constant((0.0, 0.0, 0.0)))
    z = np.zeros(3)
    out = ctrl.update(State(0.0, z, z, z, z, z), ref)
    np.testing.assert_allclose(out.wrench.force, [0, 0, PARAMS.mass * 9.81], rtol=1e-12)
    np.testing.assert_allclose(out.wrench.torque, 0, atol=1e-15)


@pytest.mark.parametrize("name", ["aftnc", "anc"])
def test_generalised_torque_is_r1_transpose_body_torque(name):
    ctrl = make_controller(name, PARAMS)
    eta = np.array([0.3, -0.6, 0.2])
    s = State(0.0, np.zeros(3), np.zeros(3), eta, np.array([0.1, 0.2, -0.3]),
              frames.r1(eta) @ np.array([0.1, 0.2, -0.3]))
    out = ctrl.update(s, PAPER_REFERENCE)
    np.testing.assert_allclose(frames.r1(eta).T @ out.rotational.command,
                               out.rotational.generalised, rtol=1e-12)
    # Body force u = m R_E2B v, so R_E2B^T u / m is the world-frame virtual input.
    assert np.linalg.norm(out.wrench.force) > 0


def test_first_step_filters_start_as_documented():
    # Open point 6: S11f(0) = S11(z(0)) makes the filtered S11 derivative 0 at t = 0, and
    # every other filter starts at 0, so P1(0) stays 0; e2f(0) = e2(0) likewise for Q2.
    ctrl = make_controller("aftnc", PARAMS)
    z = np.zeros(3)
    ctrl.update(State(0.0, z, z, z, z, z), PAPER_REFERENCE)
    assert ctrl.rotational.scheme.excitation().lambda_max == 0.0
    assert np.all(ctrl.rotational.scheme.leak == 0)
    assert np.all(ctrl.translational.scheme.leak == 0)


@pytest.mark.parametrize("name", ["aftnc", "anc"])
def test_closed_loop_converges_on_the_paper_plant(name):
    plant = PaperPlant(PARAMS, Uncertainty())
    ctrl = make_controller(name, PARAMS)
    s = plant.state
    errs = []
    for _ in range(3000):
        out = ctrl.update(s, PAPER_REFERENCE)
        errs.append(np.concatenate([out.rotational.error, out.translational.error]))
        s = plant.step(out.wrench)
    errs = np.abs(np.array(errs))
    assert errs[0].max() > 1.0  # starts 1.5 rad / 1.3 m away
    limit = 0.1 if name == "aftnc" else 0.6
    assert errs[2500:].max() < limit, errs[2500:].max(axis=0)


def test_unknown_controller_is_rejected():
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        make_controller("pid", PARAMS)


def test_applied_wrench_feeds_the_filters_and_holds_the_integrals():
    from tiltquad.state import Wrench

    plant = PaperPlant(PARAMS)
    a, b = make_controller("aftnc", PARAMS), make_controller("aftnc", PARAMS)
    s = plant.state
    for _ in range(50):
        oa, ob = a.update(s, PAPER_REFERENCE), b.update(s, PAPER_REFERENCE)
        # Telling b that exactly the demand was applied, without anti-windup, changes nothing
        # (b's filters take the wrench recomputed from the applied one: equal to round-off,
        # 1e-12 of the weight m g ~ 28 N and of the torque's 1 N m scale).
        np.testing.assert_allclose(ob.wrench.force, oa.wrench.force, rtol=1e-12,
                                   atol=1e-12 * PARAMS.mass * 9.81)
        np.testing.assert_allclose(ob.wrench.torque, oa.wrench.torque, rtol=1e-12, atol=1e-12)
        b.applied(ob.wrench, anti_windup=False)
        s = plant.step(oa.wrench)
    # (the generalised torque is recomputed from tau_b: equal to round-off)
    np.testing.assert_allclose(a.rotational.scheme.leak, b.rotational.scheme.leak, rtol=1e-12,
                               atol=1e-18)
    # Now b is told that only half the wrench got through: its filters (and so L) differ,
    # and with anti-windup its integral terms keep their values of the previous step.
    out = b.update(s, PAPER_REFERENCE)
    chi_before = (b.rotational.chi_before, b.translational.chi_before)
    b.applied(Wrench(0.5 * out.wrench.force, 0.5 * out.wrench.torque))
    np.testing.assert_array_equal(b.rotational.chi, chi_before[0])
    np.testing.assert_array_equal(b.translational.chi, chi_before[1])
    a.update(s, PAPER_REFERENCE)
    s = plant.step(out.wrench)
    a.update(s, PAPER_REFERENCE)
    b.update(s, PAPER_REFERENCE)
    assert np.abs(a.rotational.scheme.leak - b.rotational.scheme.leak).max() > 1e-6
    assert np.abs(a.translational.scheme.leak - b.translational.scheme.leak).max() > 1e-6


def test_anc_weights_follow_the_sigma_modification_law():
    # dW = Gamma (S1bar z2 - c W), Euler step: check one step against the formula in numpy.
    ctrl = make_controller("anc", PARAMS)
    rot = ctrl.rotational
    rng = np.random.default_rng(4)
    rot.w13[:] = rng.normal(size=rot.w13.shape)
    before = rot.w13.copy()
    eta, eta_dot = np.array([0.2, -0.1, 0.3]), np.array([0.5, 0.1, -0.2])
    s = State(0.0, np.zeros(3), np.zeros(3), eta, eta_dot, frames.r1(eta) @ eta_dot)
    out = ctrl.update(s, PAPER_REFERENCE)
    alpha, alpha_dot = out.rotational.alpha, out.rotational.alpha_dot
    s13 = rot.net13(np.concatenate([eta[:2], eta_dot, alpha, alpha_dot]))
    z2 = out.rotational.error2
    np.testing.assert_allclose(out.rotational.estimate, before.T @ s13, rtol=1e-12)
    g = RotationalGains()
    np.testing.assert_allclose(
        rot.w13, before + 1e-3 * g.gamma * (np.outer(s13, z2) - g.c * before), rtol=1e-12)


@pytest.mark.parametrize("name, fast, steps", [("aftnc", True, 1500), ("aftnc", False, 600),
                                               ("anc", True, 1500)])
def test_compiled_steps_match_a_numpy_transcription_of_the_paper(name, fast, steps):
    # The compiled controller (tiltquad.control._fused) flies the paper plant; the oracle
    # (tests/reference_controllers.py: plain numpy, Lemma 3's RBF formula, dense P) sees the
    # same states. m1 = 64, m2 = 32 nodes keep the dense P cheap (the kernels do not depend
    # on the size); AFTNC's fast scheme truncates its low-rank factor along the way.
    from reference_controllers import ReferenceAFTNC, ReferenceANC

    rg, tg = RotationalGains(nodes=64), TranslationalGains(nodes=32)
    plant = PaperPlant(PARAMS)
    ctrl = make_controller(name, PARAMS, fast=fast, rotational_gains=rg,
                           translational_gains=tg)
    oracle = (ReferenceAFTNC if name == "aftnc" else ReferenceANC)(PARAMS, rg, tg)
    s = plant.state
    worst, truncations = 0.0, 0
    for _ in range(steps):
        rank = ctrl.rotational.scheme.rank if name == "aftnc" and fast else 0
        out = ctrl.update(s, PAPER_REFERENCE)
        if name == "aftnc" and fast:
            truncations += ctrl.rotational.scheme.rank < rank
        u, tau_b, f13, f2 = oracle.update(s, PAPER_REFERENCE)
        got = np.concatenate([out.wrench.force, out.wrench.torque, out.rotational.estimate,
                              out.translational.estimate])
        want = np.concatenate([u, tau_b, f13, f2])
        worst = max(worst, float(np.max(np.abs(got - want) / (np.abs(want) + 1e-3))))
        s = plant.step(out.wrench)
    print(f"\n{name} fast={fast}: worst relative difference {worst:.1e}, "
          f"{truncations} truncations")
    assert worst < 1e-9, worst
    assert np.abs(out.rotational.estimate).max() > 1e-3  # the networks have learnt something
    assert truncations >= (5 if name == "aftnc" and fast else 0)


def _finite_time_terms(sub):
    """ft of (30) from the subsystem's chi and its step's e2 (numpy, the paper's formula)."""
    g, p = sub.gains, 2.0 * sub.gains.beta - 1.0
    e2 = sub.last_outputs[12:15]
    chi = sub.chi
    sig = lambda x: np.sign(x) * np.abs(x) ** p  # noqa: E731
    return (-g.vec("k3") * e2 - g.vec("k5") * e2 * (chi @ chi) - g.vec("k4") * sig(e2)
            - g.vec("k6") * e2 * (chi @ sig(chi)))


def test_roll_pitch_anti_windup_acts_only_when_the_torque_is_cut():
    """Told the demand itself was applied, AFTNC is the paper's law (to round-off); told only
    half the roll/pitch torque got through, its next roll and pitch finite-time terms are
    halved (yaw and everything else as the paper's), held so while cut, then released as
    exp(-t / release_time)."""
    from tiltquad.control._fused import CUT
    from tiltquad.control.aftnc import AntiWindup
    from tiltquad.state import Wrench

    plant = PaperPlant(PARAMS)
    a, b = make_controller("aftnc", PARAMS), make_controller("aftnc", PARAMS)
    s = plant.state
    for _ in range(30):
        oa, ob = a.update(s, PAPER_REFERENCE), b.update(s, PAPER_REFERENCE)
        np.testing.assert_allclose(ob.wrench.torque, oa.wrench.torque, rtol=1e-12, atol=1e-12)
        b.rotational.applied(ob.wrench.torque)  # delivered in full: no cut (chi not held)
        b.translational.applied(ob.wrench.force)
        s = plant.step(oa.wrench)
    assert b.rotational._mem[CUT] < 1e-15
    rot = b.rotational
    out = b.update(s, PAPER_REFERENCE)
    tau = out.wrench.torque
    b.applied(Wrench(out.wrench.force, np.array([0.5 * tau[0], 0.5 * tau[1], 0.25 * tau[2]])))
    assert rot._mem[CUT] == pytest.approx(0.5, abs=1e-12)  # 1 - the roll/pitch fraction
    s = plant.step(out.wrench)
    out = b.update(s, PAPER_REFERENCE)
    o = rot.last_outputs
    ft = _finite_time_terms(rot)
    scale = np.array([0.5, 0.5, 1.0])
    expected = scale * ft - o[9:12] - rot.chi - o[6:9]  # tau = ft - z1 - chi - F13_hat
    np.testing.assert_allclose(o[3:6], expected, rtol=1e-10, atol=1e-12)
    # Held while cut (a smaller cut does not lower it), then released once delivered.
    b.applied(Wrench(out.wrench.force, 0.9 * out.wrench.torque))
    assert rot._mem[CUT] == pytest.approx(0.5, abs=1e-12)
    s = plant.step(out.wrench)
    out = b.update(s, PAPER_REFERENCE)
    assert rot._mem[CUT] == pytest.approx(0.5, abs=1e-12)  # the last demand was cut
    n = 20
    for _ in range(n):
        s = plant.step(out.wrench)
        out = b.update(s, PAPER_REFERENCE)
    release = AntiWindup().release_time
    assert rot._mem[CUT] == pytest.approx(0.5 * math.exp(-n * rot.dt / release), rel=1e-12)
    with pytest.raises(ValueError, match="release_time must be positive"):
        AntiWindup(release_time=0.0)


def test_applied_without_anti_windup_leaves_the_roll_pitch_terms_uncut():
    """`applied(..., anti_windup=False)` tells AFTNC's filters the applied wrench and neither
    holds chi nor cuts the roll and pitch finite-time terms."""
    from tiltquad.control._fused import CUT
    from tiltquad.state import Wrench

    plant = PaperPlant(PARAMS)
    c = make_controller("aftnc", PARAMS)
    out = c.update(plant.state, PAPER_REFERENCE)
    c.applied(Wrench(out.wrench.force, 0.5 * out.wrench.torque), anti_windup=False)
    assert c.rotational._mem[CUT] == 0.0
    c.applied(Wrench(out.wrench.force, 0.5 * out.wrench.torque))
    assert c.rotational._mem[CUT] == pytest.approx(0.5, abs=1e-12)
