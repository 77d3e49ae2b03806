"""The estimation-error-based scheme of Sect. 3.2: filters, P/Q/L against their closed forms,
and the fast (low-rank) scheme against the dense oracle on a real closed-loop run."""

import dataclasses
import math

import numpy as np
import pytest

from tiltquad import _kernels
from tiltquad.control import make_controller
from tiltquad.estimation import (
    MAX_RANK,
    RANK_RTOL,
    DenseScheme,
    FirstOrderFilter,
    LowRankScheme,
)
from tiltquad.plants import PaperPlant
from tiltquad.references import PAPER_REFERENCE
from tiltquad.state import VehicleParams

PARAMS = VehicleParams(2.878, np.array([0.04463, 0.04463, 0.08844]), np.array([0, 0, -9.81]))


def test_filter_is_exact_for_linear_input():
    ell, dt = 0.01, 1e-3
    f = FirstOrderFilter(ell, dt, np.array([0.3]))
    # u(t) = 2 + 5 t, x(0) = 0.3: x(t) = 2 + 5 t - 5 ell + (0.3 - 2 + 5 ell) exp(-t / ell).
    for k in range(200):
        f.step(np.array([2 + 5 * k * dt]), np.array([2 + 5 * (k + 1) * dt]))
    t = 200 * dt
    exact = 2 + 5 * t - 5 * ell + (0.3 - 2 + 5 * ell) * math.exp(-t / ell)
    assert f.x[0] == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("cls", [DenseScheme, LowRankScheme])
def test_p_and_q_match_the_integral_for_constant_regressor(cls):
    # P(t) = int_0^t e^{-delta (t - r)} s s^T dr = (1 - e^{-delta t}) / delta s s^T, same for Q.
    delta, dt, h = 100.0, 1e-3, 300
    rng = np.random.default_rng(0)
    s, y = rng.normal(size=h), rng.normal(size=3)
    scheme = cls(h, delta, dt)
    for _ in range(50):
        leak = scheme.update(s, y)
    factor = (1 - math.exp(-delta * 50 * dt)) / delta
    np.testing.assert_allclose(scheme.dense_p(), factor * np.outer(s, s), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(leak, -factor * np.outer(s, y), rtol=1e-12, atol=1e-15)
    exc = scheme.excitation()
    assert exc.rank == 1 and exc.lambda_min == 0.0
    assert exc.lambda_max == pytest.approx(factor * s @ s, rel=1e-12)


def _record_run(steps: int, subsystem: str = "rotational", noise: float = 0.0):
    """Fly AFTNC with the fast scheme on the paper plant and record every call the
    scheme of ``subsystem`` receives; ``noise`` (rad and m, standard deviation) is added to
    the measured attitude and position."""
    plant = PaperPlant(PARAMS)
    ctrl = make_controller("aftnc", PARAMS, dt=plant.dt)
    sub = getattr(ctrl, subsystem)
    sub.compiled = False  # the scheme's methods are called (and recorded) one by one
    scheme = sub.scheme
    calls = []
    update, adapt = scheme.update, scheme.estimate_then_adapt

    def rec_update(s_f, y):
        calls.append(("update", s_f.copy(), y.copy()))
        return update(s_f, y)

    def rec_adapt(s_bar, e, gain, c, eps, block=None):
        calls.append(("adapt", s_bar.copy(), e.copy(), gain, c, eps, block))
        return adapt(s_bar, e, gain, c, eps, block)

    scheme.update, scheme.estimate_then_adapt = rec_update, rec_adapt
    state = plant.state
    rng = np.random.default_rng(4)
    for _ in range(steps):
        seen = state
        if noise:
            seen = dataclasses.replace(state, eta=state.eta + rng.normal(0.0, noise, 3),
                                       xi=state.xi + rng.normal(0.0, noise, 3))
        state = plant.step(ctrl.update(seen, PAPER_REFERENCE).wrench)
    return calls, scheme.size


def _replay(calls, fast, dense):
    """Feed the recorded calls to both schemes; returns the worst relative differences of L
    and W_hat (max-norm, relative to the dense one's largest entry) and the largest rank."""
    worst_l = worst_w = 0.0
    top = 0
    for call in calls:
        if call[0] == "update":
            lf, ld = fast.update(*call[1:]), dense.update(*call[1:])
            top = max(top, fast.rank)
            worst_l = max(worst_l, np.abs(lf - ld).max() / max(np.abs(ld).max(), 1e-300))
        else:
            fast.estimate_then_adapt(*call[1:])
            dense.estimate_then_adapt(*call[1:])
            wd = dense.weights
            worst_w = max(worst_w, np.abs(fast.weights - wd).max() / np.abs(wd).max())
    return worst_l, worst_w, top


def test_fast_scheme_matches_dense_under_sensor_noise():
    # Noisy measurements excite more directions than MAX_RANK keeps: the factor sits at the
    # cap and drops its weakest direction whatever its size, every step. The dropped
    # directions carry too little of L for the oracle's tolerance to see (0.3 s of the
    # paper's flight with 0.002 rad / 0.002 m of noise).
    calls, size = _record_run(300, "rotational", noise=0.002)
    fast, dense = LowRankScheme(size, 100.0, 1e-3), DenseScheme(size, 100.0, 1e-3)
    worst_l, worst_w, top = _replay(calls, fast, dense)
    assert top == MAX_RANK
    assert worst_l < 1e-9, worst_l
    assert worst_w < 1e-9, worst_w
    assert fast.orthonormality_error() < 1e-12


@pytest.mark.parametrize("subsystem", ["rotational", "translational"])
def test_fast_scheme_matches_dense_on_a_real_run(subsystem):
    # 0.5 s of the paper's flight, several truncations of the low-rank factor.
    calls, size = _record_run(500, subsystem)
    assert size == (1536 if subsystem == "rotational" else 125)
    fast, dense = LowRankScheme(size, 100.0, 1e-3), DenseScheme(size, 100.0, 1e-3)
    worst_l = worst_w = worst_orth = 0.0
    truncations = 0
    for call in calls:
        if call[0] == "update":
            before = fast.rank
            lf, ld = fast.update(*call[1:]), dense.update(*call[1:])
            truncations += fast.rank < before
            worst_orth = max(worst_orth, fast.orthonormality_error())
            scale = max(np.abs(ld).max(), 1e-300)
            worst_l = max(worst_l, np.abs(lf - ld).max() / scale)
        else:
            ef, ed = fast.estimate_then_adapt(*call[1:]), dense.estimate_then_adapt(*call[1:])
            np.testing.assert_allclose(ef, ed, rtol=1e-9, atol=1e-12)
            wd = dense.weights
            worst_w = max(worst_w, np.abs(fast.weights - wd).max() / np.abs(wd).max())
    assert truncations >= 5  # the drop path is exercised (the rank shrinks: two drops a step)
    assert worst_l < 1e-9, worst_l
    assert worst_w < 1e-9, worst_w
    assert worst_orth < 1e-12, worst_orth  # U keeps orthonormal rows at every step
    assert fast.weight_norm() == pytest.approx(dense.weight_norm(), rel=1e-9)
    ef, ed = fast.excitation(), dense.excitation()
    assert ef.lambda_max == pytest.approx(ed.lambda_max, rel=1e-9)
    # The excited rank counts eigenvalues above RANK_RTOL lambda_max. Two eigensolvers on
    # different matrices of size n may place an eigenvalue near that threshold on either side
    # of it (their error is ~ n eps lambda_max, 3.4e-13 lambda_max for n = 1536): the fast
    # rank must count every eigenvalue of the dense P clearly above the threshold and none
    # clearly below it (a band of half the threshold each way).
    eig = np.linalg.eigvalsh(dense.dense_p())
    threshold = RANK_RTOL * ed.lambda_max
    lowest = int(np.count_nonzero(eig > 1.5 * threshold))
    highest = int(np.count_nonzero(eig > 0.5 * threshold))
    assert lowest <= ef.rank <= highest, (lowest, ef.rank, highest)
    assert lowest <= ed.rank <= highest
    # Open point 8: P1 is numerically rank deficient with the paper's parameters.
    assert ed.rank < 20 and ed.lambda_min == 0.0
    np.testing.assert_allclose(fast.dense_p(), dense.dense_p(), atol=1e-12 * ed.lambda_max)


def test_first_step_regularisation_gives_zero_gradient():
    # Open point 5: L(0) = 0, so P^T L / (|L| + eps) must be 0 (not NaN) on the first step.
    scheme = LowRankScheme(300, 100.0, 1e-3)
    scheme.update(np.zeros(300), np.zeros(3))
    est = scheme.estimate_then_adapt(np.ones(100), np.ones(3), 4e-4, 0.1, 1e-9,
                                     slice(200, 300))
    assert np.all(est == 0) and np.all(np.isfinite(scheme.weights))
    np.testing.assert_allclose(scheme.weights[200:], 4e-4, rtol=1e-15)
    assert np.all(scheme.weights[:200] == 0)


def test_rank_follows_the_excitation():
    # Regressors from a 3-dimensional subspace A for 0.1 s, then from another one, B, for
    # 0.8 s: P has rank 6 while A's part decays (a^k with a = exp(-0.1)), and rank 3 once that
    # part is below 1e-15 of P (about 350 steps). The factor's rank must follow, and P and L
    # stay those of the dense oracle.
    h, delta, dt = 300, 100.0, 1e-3
    rng = np.random.default_rng(1)
    basis = np.linalg.qr(rng.normal(size=(h, 6)))[0].T
    fast, dense = LowRankScheme(h, delta, dt), DenseScheme(h, delta, dt)
    ranks = []
    worst_l = 0.0
    for k in range(900):
        rows = basis[:3] if k < 100 else basis[3:]
        s, y = rng.normal(size=3) @ rows, rng.normal(size=3)
        lf, ld = fast.update(s, y), dense.update(s, y)
        worst_l = max(worst_l, np.abs(lf - ld).max() / np.abs(ld).max())
        ranks.append(fast.rank)
    assert ranks[99] == 3 and ranks[150] == 6 and ranks[-1] == 3, (ranks[99], ranks[150],
                                                                   ranks[-1])
    assert max(ranks) == 6
    assert worst_l < 1e-9, worst_l
    lam_max = dense.excitation().lambda_max
    np.testing.assert_allclose(fast.dense_p(), dense.dense_p(), atol=1e-12 * lam_max)
    assert fast.orthonormality_error() < 1e-12


def test_max_rank_keeps_the_strongest_directions():
    # Six excited directions of different strength, max_rank = 4: the two weakest are
    # dropped, and P is the dense P's best rank-4 approximation.
    h, delta, dt = 200, 100.0, 1e-3
    rng = np.random.default_rng(2)
    basis = np.linalg.qr(rng.normal(size=(h, 6)))[0].T
    scales = np.array([1.0, 0.7, 0.5, 0.3, 1e-4, 1e-5])
    fast, dense = LowRankScheme(h, delta, dt, max_rank=4), DenseScheme(h, delta, dt)
    for _ in range(300):
        s = (scales * rng.normal(size=6)) @ basis
        y = rng.normal(size=3)
        fast.update(s, y)
        dense.update(s, y)
        assert fast.rank <= 4
    lam, vec = np.linalg.eigh(dense.dense_p())
    best4 = (vec[:, -4:] * lam[-4:]) @ vec[:, -4:].T  # the dense P's four strongest directions
    # The dropped part of P is lam[-5] (about 3e-9 of lam_max); the fast P must be the best
    # rank-4 one far more closely than that (dropping any other direction misses by >= 0.03).
    np.testing.assert_allclose(fast.dense_p(), best4, atol=1e-3 * lam[-5])


@pytest.mark.parametrize("h", [1536, 125, 7])
@pytest.mark.parametrize("r", [0, 1, 5, 21])
def test_row_passes_match_numpy(h, r):
    """The low-rank update's two multi-row passes (`_kernels.gs_pass`, `_kernels.append_pass`)
    against their numpy formulas, with rows not orthonormal (no identity is assumed)."""
    rng = np.random.default_rng(5)
    u = rng.normal(size=(22, h))
    c, x, qw = rng.normal(size=22), rng.normal(size=h), rng.normal(size=(6, h))
    out, dots = np.empty(h), np.empty(r + 7)
    _kernels.gs_pass(u, r, c, x, out, qw, 6, dots)
    y = x - u[:r].T @ c[:r]
    np.testing.assert_allclose(out, y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dots, np.concatenate([u[:r] @ y, qw @ y, [y @ y]]),
                               rtol=1e-12, atol=1e-10)
    for nref in (0, 1, 2) if r else (0, 1):
        uu, qq = u.copy(), qw.copy()
        v, c2, y1, y2 = (rng.normal(size=h), rng.normal(size=22), rng.normal(size=h),
                         rng.normal(size=h))
        bc = np.zeros((2, 22))
        bc[:nref, :r + 1] = rng.normal(size=(nref, r + 1))
        fc = rng.normal(size=(6, 3))
        fc[3:, 0] = 0.0  # the W rows take no part of the new row
        fc[:, nref + 1:] = 0.0  # no dropped rows beyond nref
        _kernels.append_pass(uu, r, c2, 0.37, v, nref, bc, y1, y2, qq, fc, np.empty(h))
        new_row = (v - u[:r].T @ c2[:r]) * 0.37
        rows = np.vstack([u[:r], new_row]) - np.outer(bc[0, :r + 1], y1) - np.outer(
            bc[1, :r + 1], y2 if nref == 2 else y1)
        expected = u.copy()
        expected[:r + 1] = rows if nref else np.vstack([u[:r], new_row])
        np.testing.assert_allclose(uu, expected, rtol=1e-12, atol=1e-11)
        xa, xb = expected[r], expected[max(r - 1, 0)]
        np.testing.assert_allclose(
            qq, qw + np.outer(fc[:, 0], new_row) + np.outer(fc[:, 1], xa)
            + np.outer(fc[:, 2], xb), rtol=1e-12, atol=1e-11)
