"""Tests of tiltquad.allocation.

Oracles: MuJoCo's qfrc_actuator (the commands applied to the compiled model), an exact conic
program solved by Clarabel (second-order cones for ||f_i|| <= T_max, the tilt half-spaces and
f_z >= T_min exactly as the allocator defines its feasible set), the same program over the
allocator's thrust polytope for the optimality of the priority QPs, and PaperPlant's own
dynamics for the inverse-dynamics reference wrench.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import clarabel
import mujoco
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltquad import frames
from tiltquad.allocation import (
    WRENCH_COMPONENTS,
    Allocation,
    Allocator,
    ball_polytope,
    check_trajectory,
    format_report,
    paper_reference_wrenches,
    to_json,
)
from tiltquad.model import rotor_geometry, thrust_vectors_from_angles, vehicle_params
from tiltquad.plants import PaperPlant
from tiltquad.references import PAPER_REFERENCE
from tiltquad.state import Wrench
from tiltquad.uncertainty import Uncertainty

FORWARD_RTOL = 1e-6  # forward consistency, relative
FALSE_INFEASIBLE_MAX = 0.05  # attainable demands called infeasible, fraction
# N: a demand whose deciding slack (an oracle's, or the pseudo-inverse's to its limits) is
# within this of 0 is too close to call. 100 times the verdict tolerance (1e-6 N): far above
# round-off (~1e-13 N) and DAQP's primal tolerance (1e-10), so outside the band the verdict,
# the stage and the QP step are the same on any CPU and with any BLAS or DAQP version.
ORACLE_BAND = 1e-4
DATA_DIR = Path(__file__).with_name("data")
ANGLE_ATOL = 1e-12  # rad: commands within their ranges up to this
# Two computations of one answer (other solver history, other code path to the same QP) agree
# to this: thrust vectors (N) and wrench (N, N m) to 1e-9 of T_max = 20 N (DAQP solves to
# 1e-10), hinge angles (rad) of rotors above IDLE_FRACTION T_max (below it the direction of a
# thrust vector of a few mN is ill defined).
SAME_F = 1e-9 * 20.0
SAME_ANGLE = 1e-9


def hover_wrench(model: mujoco.MjModel) -> np.ndarray:
    params = vehicle_params(model)
    return np.concatenate([-params.mass * params.gravity, np.zeros(3)])


def random_wrenches(model: mujoco.MjModel, rng: np.random.Generator, count: int,
                    force_sd: float = 20.0, torque_sd: float = 4.0) -> np.ndarray:
    """Hover plus Gaussian force (N) and torque (N m): about half of them attainable."""
    noise = np.hstack([rng.normal(size=(count, 3)) * force_sd,
                       rng.normal(size=(count, 3)) * torque_sd])
    return hover_wrench(model) + noise


def scaled_attainable_wrenches(allocator: Allocator, rng: np.random.Generator, count: int,
                               failed: tuple[int, ...]) -> np.ndarray:
    """A f for random thrust vectors inside the healthy rotors' limits, scaled by U(0.5, 1.5):
    for failure cases, where the attainable set is far from hover."""
    out = np.empty((count, 6))
    for k in range(count):
        f = np.zeros((allocator.n_rotors, 3))
        for i in range(allocator.n_rotors):
            if i in failed:
                continue
            alpha = rng.uniform(*allocator.servo_limits[i])
            beta = rng.uniform(*allocator.push_limits[i]) * 0.5
            f[i] = rng.uniform(0, allocator.thrust_max[i]) * np.array(
                [np.sin(beta), -np.sin(alpha) * np.cos(beta), np.cos(alpha) * np.cos(beta)])
        out[k] = rng.uniform(0.5, 1.5) * (allocator.wrench_matrix @ f.ravel())
    return out


def assert_within_limits(allocator: Allocator, answer: Allocation) -> None:
    geometry = allocator.geometry
    for field in ("residual", "achieved", "thrust", "rotor_speed", "servo", "push", "f"):
        assert np.all(np.isfinite(getattr(answer, field))), field
    assert math.isfinite(answer.margin)
    assert np.all(answer.thrust >= 0) and np.all(answer.thrust <= geometry.thrust_max)
    assert np.all(answer.rotor_speed <= geometry.omega_max)
    for name, angles in (("servo", answer.servo), ("push", answer.push)):
        joint = getattr(geometry, f"{name}_range")
        limits = getattr(allocator, f"{name}_limits")
        assert np.all(angles >= joint[:, 0]) and np.all(angles <= joint[:, 1]), name
        assert np.all(angles >= limits[:, 0] - ANGLE_ATOL), name
        assert np.all(angles <= limits[:, 1] + ANGLE_ATOL), name
    assert np.all(answer.thrust[list(answer.failed)] == 0)
    # The reported vectors, wrench and residual are those of the commands.
    f = thrust_vectors_from_angles(geometry, answer.servo, answer.push, answer.thrust)
    np.testing.assert_allclose(answer.f, f, atol=1e-9 * geometry.thrust_max.max())
    np.testing.assert_allclose(answer.achieved, allocator.wrench_matrix @ f.ravel(), atol=1e-8)
    np.testing.assert_allclose(answer.residual, answer.achieved - answer.demanded, rtol=0,
                               atol=1e-12 * (1 + np.abs(answer.demanded).max()))
    np.testing.assert_allclose(answer.rotor_speed, np.sqrt(answer.thrust / geometry.kf))
    assert answer.feasible == (np.abs(answer.residual).max() <= allocator.tolerance)
    assert (answer.margin >= 0) == answer.feasible


# --------------------------------------------------------------------------------------------
# Oracles


def max_min_slack(allocator: Allocator, wrench: np.ndarray, failed: tuple[int, ...] = (),
                  polytope: bool = False, components: slice = slice(0, 6)) -> float:
    """The exact convex oracle: delta* = max over f with A f = w of the smallest slack (N) of
    every healthy rotor's limits, ||f_i|| <= T_max - delta, f_iz >= T_min + delta, each tilt
    half-space g . f_i <= -delta; failed rotors f_i = 0. delta* >= 0 <=> w is attainable.
    With ``polytope`` the ball is replaced by the allocator's polytope (linear): the QPs' own
    set. ``components``: the rows of A f = w imposed (slice(3, 6): is the torque attainable?)."""
    n = allocator.n_rotors
    nvar = 3 * n + 1
    a_rows, b_rows, cones = [], [], []

    def add(rows: np.ndarray, rhs: np.ndarray, cone: object) -> None:
        a_rows.append(rows)
        b_rows.append(rhs)
        cones.append(cone)

    a = allocator.wrench_matrix[components]
    add(np.hstack([a, np.zeros((len(a), 1))]), np.asarray(wrench)[components],
        clarabel.ZeroConeT(len(a)))
    for i in range(n):
        cols = slice(3 * i, 3 * i + 3)
        if i in failed:
            rows = np.zeros((3, nvar))
            rows[:, cols] = np.eye(3)
            add(rows, np.zeros(3), clarabel.ZeroConeT(3))
            continue
        faces = allocator._face_normals[i]  # the allocator's own tilt half-spaces
        lin = np.zeros((1 + len(faces), nvar))
        lin[0, cols] = [0, 0, -1]  # z - delta >= T_min
        lin[1:, cols] = faces  # -g . f - delta >= 0
        lin[:, -1] = 1
        add(lin, np.r_[-allocator.thrust_min, np.zeros(len(faces))],
            clarabel.NonnegativeConeT(len(lin)))
        t_max = allocator.thrust_max[i]
        if polytope:
            rows = np.zeros((len(allocator.ball_normals), nvar))
            rows[:, cols] = allocator.ball_normals
            rows[:, -1] = 1
            add(rows, np.full(len(rows), allocator.ball_ratio * t_max),
                clarabel.NonnegativeConeT(len(rows)))
        else:
            rows = np.zeros((4, nvar))
            rows[0, -1] = 1  # T_max - delta
            rows[1:, cols] = -np.eye(3)
            add(rows, np.array([t_max, 0, 0, 0]), clarabel.SecondOrderConeT(4))
    cost = np.zeros(nvar)
    cost[-1] = -1
    opts = clarabel.DefaultSettings()
    opts.verbose = False
    opts.tol_gap_abs = opts.tol_gap_rel = opts.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(sp.csc_matrix((nvar, nvar)), cost,
                                    sp.csc_matrix(np.vstack(a_rows)), np.concatenate(b_rows),
                                    cones, opts)
    solution = solver.solve()
    assert str(solution.status) in ("Solved", "AlmostSolved"), solution.status
    return float(solution.x[-1])

TORQUE = slice(3, 6)


def pinv_slack(allocator: Allocator, wrench: np.ndarray, failed: tuple[int, ...] = (),
               polytope: bool = False) -> float:
    """The smallest slack (N) of the pseudo-inverse thrust vectors f = A_h^+ w of the healthy
    rotors to their limits: the exact ball ||f_i|| <= T_max (with ``polytope``: the QPs'
    polytope), f_iz >= T_min and the tilt half-spaces. For a full-rank A_h, > 0 <=> layer 1
    answers an independent call."""
    healthy = [i for i in range(allocator.n_rotors) if i not in failed]
    cols = [3 * i + k for i in healthy for k in range(3)]
    f = (np.linalg.pinv(allocator.wrench_matrix[:, cols]) @ wrench).reshape(-1, 3)
    slack = math.inf
    for fi, i in zip(f, healthy, strict=True):
        t_max = allocator.thrust_max[i]
        if polytope:
            ball = allocator.ball_ratio * t_max - float((allocator.ball_normals @ fi).max())
        else:
            ball = t_max - float(np.linalg.norm(fi))
        faces = -(allocator._face_normals[i] @ fi)
        slack = min(slack, ball, fi[2] - allocator.thrust_min, float(faces.min(initial=math.inf)))
    return float(slack)


def verdict_is_close(allocator: Allocator, wrench: np.ndarray,
                     failed: tuple[int, ...] = ()) -> bool:
    """Whether ``wrench`` is within ORACLE_BAND (N) of a boundary that decides its verdict:
    the pseudo-inverse's exact limits (layer 1 answers) or the QPs' attainable set (QP (a)
    meets the demand). Away from both the verdict is the same whatever the solver history and
    rounding (a feasible verdict <=> one of the two holds)."""
    return (abs(pinv_slack(allocator, wrench, failed)) <= ORACLE_BAND
            or abs(max_min_slack(allocator, wrench, failed, polytope=True)) <= ORACLE_BAND)


def expected_step(allocator: Allocator, wrench: np.ndarray,
                  failed: tuple[int, ...] = ()) -> tuple[str, str] | None:
    """(stage, qp_step) of an independent call (no previous answer, no ``up``) from the
    oracles: "pinv" if the pseudo-inverse is inside its exact limits, else QP (a) "exact" if
    the demand is attainable within the QPs' set, else "torque_first" if its torque is, else
    "weighted". None when a deciding slack is within ORACLE_BAND of 0 (too close to call)."""
    deciding = pinv_slack(allocator, wrench, failed)
    if abs(deciding) <= ORACLE_BAND:
        return None
    if deciding > 0:
        return "pinv", ""
    for components, step in ((slice(0, 6), "exact"), (TORQUE, "torque_first")):
        slack = max_min_slack(allocator, wrench, failed, polytope=True, components=components)
        if abs(slack) <= ORACLE_BAND:
            return None
        if slack > 0:
            return "qp", step
    return "qp", "weighted"


def assert_same_answer(a: Allocation, b: Allocation, allocator: Allocator) -> None:
    """Two computations of the answer to one demand agree to round-off at the QP's scale:
    thrust vectors, achieved wrench and residual within SAME_F (N, N m), the angles of every
    rotor above IDLE_FRACTION T_max in both within SAME_ANGLE (rad), and the verdict."""
    assert a.feasible == b.feasible
    np.testing.assert_allclose(a.f, b.f, rtol=0, atol=SAME_F)
    np.testing.assert_allclose(a.achieved, b.achieved, rtol=0, atol=SAME_F)
    np.testing.assert_allclose(a.residual, b.residual, rtol=0, atol=SAME_F)
    lit = np.minimum(a.thrust, b.thrust) > IDLE_FRACTION * allocator.thrust_max
    np.testing.assert_allclose(a.servo[lit], b.servo[lit], rtol=0, atol=SAME_ANGLE)
    np.testing.assert_allclose(a.push[lit], b.push[lit], rtol=0, atol=SAME_ANGLE)


def _qp_set_rows(allocator: Allocator, i: int, cols: slice, nvar: int) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    """Rotor i's QP set as rows G f <= h (Clarabel's nonnegative cone h - G f >= 0): the
    hemisphere z >= T_min, the tilt half-spaces and the ball polytope."""
    normals = np.vstack([[0, 0, -1], allocator._face_normals[i], allocator.ball_normals])
    block = np.zeros((len(normals), nvar))
    block[:, cols] = normals
    ball = allocator.ball_ratio * allocator.thrust_max[i]
    rhs = np.r_[-allocator.thrust_min, np.zeros(len(allocator._face_normals[i])),
                np.full(len(allocator.ball_normals), ball)]
    return block, rhs



def min_force_error_with_torque(allocator: Allocator, wrench: np.ndarray) -> float:
    """min ||A_u f - u|| s.t. A_tau f = tau over the allocator's polytope set (SOCP)."""
    a = allocator.wrench_matrix
    n = allocator.n_rotors
    nvar = 3 * n + 1  # f, s >= ||A_u f - u||
    rows = [np.hstack([a[3:], np.zeros((3, 1))])]
    rhs = [wrench[3:]]
    cones = [clarabel.ZeroConeT(3)]
    lin_rows, lin_rhs = [], []
    for i in range(n):
        cols = slice(3 * i, 3 * i + 3)
        block, block_rhs = _qp_set_rows(allocator, i, cols, nvar)
        lin_rows.append(block)
        lin_rhs.append(block_rhs)
    rows.append(np.vstack(lin_rows))
    rhs.append(np.concatenate(lin_rhs))
    cones.append(clarabel.NonnegativeConeT(len(rhs[-1])))
    soc = np.zeros((4, nvar))
    soc[0, -1] = -1
    soc[1:, : 3 * n] = -a[:3]
    rows.append(soc)
    rhs.append(np.r_[0.0, -wrench[:3]])
    cones.append(clarabel.SecondOrderConeT(4))
    cost = np.zeros(nvar)
    cost[-1] = 1
    opts = clarabel.DefaultSettings()
    opts.verbose = False
    solver = clarabel.DefaultSolver(sp.csc_matrix((nvar, nvar)), cost,
                                    sp.csc_matrix(np.vstack(rows)), np.concatenate(rhs), cones,
                                    opts)
    solution = solver.solve()
    assert str(solution.status) in ("Solved", "AlmostSolved"), solution.status
    return float(solution.x[-1])


def mujoco_wrench(model: mujoco.MjModel, data: mujoco.MjData, answer: Allocation,
                  rng: np.random.Generator) -> np.ndarray:
    """Apply the commands to the compiled model at a random pose; the body wrench [u; tau_b]
    from MuJoCo's qfrc_actuator (free joint: world force on the linear dofs, body torque about
    the body origin on the angular dofs, as in tests/test_model.py)."""
    geometry = rotor_geometry(model)
    data.qpos[:3] = rng.normal(size=3)
    quat = rng.normal(size=4)
    data.qpos[3:7] = quat / np.linalg.norm(quat)
    data.qpos[geometry.servo_qposadr] = answer.servo
    data.qpos[geometry.push_qposadr] = answer.push
    data.qvel[:] = 0
    data.ctrl[:] = 0
    data.ctrl[geometry.servo_actuator_id] = answer.servo
    data.ctrl[geometry.push_actuator_id] = answer.push
    data.ctrl[geometry.thrust_actuator_id] = answer.thrust
    data.act[model.actuator_actadr[geometry.thrust_actuator_id]] = answer.thrust
    mujoco.mj_forward(model, data)
    rot = data.xmat[geometry.body_id].reshape(3, 3)
    qfrc = data.qfrc_actuator[:6]
    return np.concatenate([rot.T @ qfrc[:3], qfrc[3:]])


# --------------------------------------------------------------------------------------------
# Forward consistency against MuJoCo


@pytest.mark.parametrize("failed", [(), (2,)], ids=["intact", "rotor2-failed"])
def test_commands_reproduce_the_demand_in_mujoco(model: mujoco.MjModel, allocator: Allocator,
                                                 failed: tuple[int, ...]) -> None:
    rng = np.random.default_rng(1 if not failed else 2)
    data = mujoco.MjData(model)
    stages = {"pinv": 0, "qp": 0}
    checked = 0
    for wrench in random_wrenches(model, rng, 1200, force_sd=12.0, torque_sd=2.0):
        answer = allocator.allocate(wrench, failed=set(failed))
        if not answer.feasible:
            continue
        produced = mujoco_wrench(model, data, answer, rng)
        err = np.linalg.norm(produced - wrench) / np.linalg.norm(wrench)
        assert err < FORWARD_RTOL, (wrench, answer)
        stages[answer.stage] += 1
        checked += 1
    assert checked >= 200 if not failed else checked >= 100
    # Both layers took part: the QP answers are checked too.
    assert stages["pinv"] >= 50 and stages["qp"] >= 50, stages


# --------------------------------------------------------------------------------------------
# Verdicts against the exact conic oracle


@pytest.mark.parametrize(
    "failed, count",
    [((), 1200), ((2,), 300), ((0, 1), 200)],
    ids=["intact", "rotor2-failed", "rotors01-failed"],
)
def test_verdicts_against_the_conic_oracle(model: mujoco.MjModel, allocator: Allocator,
                                           failed: tuple[int, ...], count: int) -> None:
    rng = np.random.default_rng(20240611 + len(failed))
    if failed:
        wrenches = scaled_attainable_wrenches(allocator, rng, count, failed)
    else:
        wrenches = random_wrenches(model, rng, count)
    called_feasible = oracle_feasible = false_infeasible = ambiguous = 0
    for wrench in wrenches:
        answer = allocator.allocate(wrench, failed=set(failed))
        assert_within_limits(allocator, answer)
        delta = max_min_slack(allocator, wrench, failed)
        if abs(delta) <= ORACLE_BAND:
            ambiguous += 1
            continue
        called_feasible += answer.feasible
        if delta > 0:
            oracle_feasible += 1
            false_infeasible += not answer.feasible
            # The margin is the slack of one solution: never above the best one.
            assert answer.margin <= delta / allocator.thrust_max.min() + 1e-7
        else:
            assert not answer.feasible, (wrench, delta)  # never feasible when it is not
    rate = false_infeasible / oracle_feasible
    print(f"\nfailed={failed}: {oracle_feasible} of {count} attainable, {called_feasible} "
          f"called feasible, false infeasible {false_infeasible} = {100 * rate:.2f} %, "
          f"{ambiguous} within {ORACLE_BAND} N of the boundary")
    assert ambiguous <= count // 100
    assert oracle_feasible >= count // 5
    assert rate <= FALSE_INFEASIBLE_MAX


def test_scaled_attainable_demands_are_always_found(model: mujoco.MjModel,
                                                    allocator: Allocator) -> None:
    """The polytope contains rho times the ball, so rho times any attainable wrench is found
    by the QP: the only demands missed are within a factor rho of the boundary."""
    rng = np.random.default_rng(5)
    found = 0
    for wrench in random_wrenches(model, rng, 300):
        answer = allocator.allocate(wrench)
        if max_min_slack(allocator, wrench) <= ORACLE_BAND:
            continue
        # w attainable exactly => rho w attainable inside the polytopes.
        assert allocator.allocate(allocator.ball_ratio * wrench).feasible
        found += answer.feasible
    assert found > 50


def test_margin_certifies_a_ball_of_attainable_wrenches(model: mujoco.MjModel,
                                                        allocator: Allocator) -> None:
    """margin m >= 0: every w + dw with ||(A^+ dw)_i|| <= m T_max is attainable."""
    rng = np.random.default_rng(8)
    pinv = np.linalg.pinv(allocator.wrench_matrix)
    tested = 0
    for wrench in random_wrenches(model, rng, 200, force_sd=8.0, torque_sd=1.0):
        answer = allocator.allocate(wrench)
        if not answer.feasible or answer.margin < 1e-3:
            continue
        for _ in range(5):
            dw = rng.normal(size=6)
            per_rotor = np.linalg.norm((pinv @ dw).reshape(4, 3), axis=1) / allocator.thrust_max
            moved = wrench + 0.999 * answer.margin / per_rotor.max() * dw
            # The 0.999 leaves >= 2e-5 N of slack in theory; 1e-6 N is the oracle's accuracy
            # with room (round-off moves the slack by ~1e-14 N).
            assert max_min_slack(allocator, moved) >= -1e-6
        tested += 1
    assert tested >= 50


# --------------------------------------------------------------------------------------------
# Infeasible demands


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(
        st.one_of(
            st.floats(min_value=-200.0, max_value=200.0),
            st.floats(min_value=-1e300, max_value=1e300),
            st.sampled_from([0.0, -0.0, 5e-324, 1e308, -1e308]),
        ),
        min_size=6,
        max_size=6,
    ),
    st.sampled_from([(), (1,), (0, 2), (0, 1, 2, 3)]),
)
def test_any_finite_demand_gets_finite_commands_within_limits(
    allocator: Allocator, wrench: list[float], failed: tuple[int, ...]
) -> None:
    """(The examples share this test's fresh allocator: the invariants asserted hold
    whatever its solver history.)"""
    answer = allocator.allocate(np.array(wrench), failed=set(failed))
    assert_within_limits(allocator, answer)
    assert answer.failed == failed


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(st.floats(min_value=-200.0, max_value=200.0), min_size=6, max_size=6),
    st.lists(
        st.one_of(st.floats(min_value=-200.0, max_value=200.0),
                  st.floats(min_value=-1e300, max_value=1e300)),
        min_size=6, max_size=6,
    ),
    st.sampled_from([(), (1,), (0, 2)]),
    st.booleans(),
)
def test_chained_demands_get_finite_commands_within_limits(
    rate_allocators, first: list[float], second: list[float], failed: tuple[int, ...],
    rated: bool,
) -> None:
    """The same with the previous answer given (continuity term, and rate limits)."""
    allocator = rate_allocators((SERVO_RATE, THRUST_RATE) if rated else (None, None))
    previous = allocator.allocate(np.array(first), failed=set(failed))
    answer = allocator.allocate(np.array(second), previous, failed=set(failed))
    assert_within_limits(allocator, answer)
    assert answer.failed == failed


def test_torque_is_met_before_the_force(model: mujoco.MjModel, allocator: Allocator) -> None:
    """Attainable torque with an impossible force: zero torque residual, and the force error
    is the least possible given that torque (the conic oracle over the same polytopes). Only
    demands the oracles call clearly (`expected_step`: out of reach, torque within reach, by
    ORACLE_BAND) are checked, the QP step among them."""
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(60):
        tau = rng.normal(size=3) * 0.8
        u = rng.normal(size=3) * 40 + [0, 0, 60]
        wrench = np.concatenate([u, tau])
        answer = allocator.allocate(wrench)
        if expected_step(allocator, wrench) != ("qp", "torque_first"):
            continue
        assert not answer.feasible and answer.qp_step == "torque_first"
        assert np.abs(answer.residual[3:]).max() <= allocator.tolerance
        best = min_force_error_with_torque(allocator, wrench)
        force_error = np.linalg.norm(answer.residual[:3])
        assert force_error >= best - 1e-6
        assert force_error <= best * (1 + 1e-4) + 1e-4  # regularisation eps = 1e-6
        checked += 1
    assert checked >= 30


def test_straight_up_beyond_the_thrust_limit(model: mujoco.MjModel, allocator: Allocator) -> None:
    answer = allocator.allocate([0, 0, 200, 0, 0, 0])
    assert not answer.feasible and answer.margin < 0
    assert np.abs(answer.residual[3:]).max() <= allocator.tolerance
    # All four at the polytope's top facet: rho T_max each, untilted.
    np.testing.assert_allclose(answer.thrust, allocator.ball_ratio * 20.0, rtol=1e-9)
    np.testing.assert_allclose(answer.servo, 0, atol=1e-9)
    # The top facets bind by a clear margin (200 N asked, 4 rho T_max = 78 N possible: the
    # multipliers are far from 0), so their labels are asserted.
    assert all(f"thrust_max[{i}]" in answer.active for i in range(4))
    assert answer.residual[2] == pytest.approx(4 * allocator.ball_ratio * 20.0 - 200)


def test_unattainable_torque_is_traded_against_force_with_heavy_weight(
    allocator: Allocator,
) -> None:
    wrench = np.array([0, 0, 20, 0, 0, 50.0])  # 50 N m of yaw
    answer = allocator.allocate(wrench)
    # The torque is out of reach by a clear margin (the oracle's slack is far below 0), so the
    # QP step is asserted.
    assert max_min_slack(allocator, wrench, polytope=True, components=TORQUE) < -1.0
    assert answer.qp_step == "weighted" and not answer.feasible
    assert_within_limits(allocator, answer)
    # The yaw torque is pushed to its limit: the torque error is within 1e-3 of the best
    # attainable one (found by scaling: the largest attainable yaw torque at this thrust).
    low, high = 0.0, 50.0
    for _ in range(40):
        mid = (low + high) / 2
        trial = allocator.allocate([0, 0, answer.achieved[2], 0, 0, mid], failed=set())
        low, high = (mid, high) if np.abs(trial.residual[3:]).max() <= 1e-6 else (low, mid)
    assert answer.achieved[5] >= low * (1 - 1e-3)


@pytest.mark.parametrize("k", range(6))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_demand_raises_naming_the_component(allocator: Allocator, k: int,
                                                       bad: float) -> None:
    wrench = [0.0, 0.0, 28.0, 0.0, 0.0, 0.0]
    wrench[k] = bad
    with pytest.raises(ValueError, match=rf"component {k} \({WRENCH_COMPONENTS[k]}\)"):
        allocator.allocate(wrench)


def test_wrong_shape_raises(allocator: Allocator) -> None:
    with pytest.raises(ValueError, match="shape"):
        allocator.allocate([1.0, 2.0, 3.0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"tilt_margin": -0.1}, "-0.1"),
        ({"tilt_margin": math.nan}, "nan"),
        ({"tilt_margin": 1.6}, "1.6"),
        ({"thrust_min": -1.0}, "-1.0"),
        ({"thrust_min": 25.0}, "25.0"),
        ({"failed": [4]}, "4"),
        ({"failed": [-1]}, "-1"),
        ({"failed": ["1"]}, "'1'"),
        ({"ball_facets": 10}, "10"),
        ({"tolerance": 0.0}, "0.0"),
    ],
)
def test_bad_constructor_arguments_raise_naming_the_value(model: mujoco.MjModel, kwargs: dict,
                                                          match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Allocator(model, **kwargs)


def test_unknown_rotor_in_a_call_raises(allocator: Allocator) -> None:
    with pytest.raises(ValueError, match="7"):
        allocator.allocate([0, 0, 28, 0, 0, 0], failed={7})


# --------------------------------------------------------------------------------------------
# Failed rotors, angle hold, layers


def test_rank_with_failed_rotors(allocator: Allocator) -> None:
    """One rotor out: still rank 6 (a full 6-D wrench set); two opposite rotors out: rank 5."""
    assert allocator.attainable_rank() == 6
    for i in range(4):
        assert allocator.attainable_rank([i]) == 6
    assert allocator.attainable_rank([0, 1]) == 6  # neighbours
    assert allocator.attainable_rank([0, 2]) == 5  # opposite
    assert allocator.attainable_rank([0, 1, 2]) == 3


def test_hover_with_one_rotor_failed(model: mujoco.MjModel, allocator: Allocator) -> None:
    previous = allocator.allocate(hover_wrench(model))
    for i in range(4):
        answer = allocator.allocate(hover_wrench(model), previous, failed={i})
        assert answer.feasible and answer.margin > 0
        assert answer.thrust[i] == 0 and f"failed[{i}]" in answer.active
        assert answer.servo[i] == previous.servo[i] and answer.push[i] == previous.push[i]
        assert_within_limits(allocator, answer)


def test_failed_rotor_keeps_its_previous_angles(model: mujoco.MjModel,
                                                allocator: Allocator) -> None:
    previous = allocator.allocate([5, -3, 35, 0.4, -0.2, 0.3])
    assert np.abs(previous.servo).min() > 1e-3  # tilted: holding is visible
    rng = np.random.default_rng(4)
    for wrench in random_wrenches(model, rng, 50, force_sd=5.0, torque_sd=1.0):
        answer = allocator.allocate(wrench, previous, failed={3})
        assert answer.thrust[3] == 0
        assert answer.servo[3] == previous.servo[3] and answer.push[3] == previous.push[3]


def test_zero_thrust_holds_the_previous_angles(allocator: Allocator) -> None:
    previous = allocator.allocate([4, 6, 30, 0.3, 0.1, -0.5])
    answer = allocator.allocate(np.zeros(6), previous)
    assert answer.feasible
    np.testing.assert_array_equal(answer.thrust, 0)
    np.testing.assert_array_equal(answer.servo, previous.servo)
    np.testing.assert_array_equal(answer.push, previous.push)
    # Without a previous answer, zero angles are held.
    np.testing.assert_array_equal(allocator.allocate(np.zeros(6)).servo, 0)


def test_thrust_along_the_arm_holds_the_servo_angle(model: mujoco.MjModel) -> None:
    """With no tilt margin a thrust along the arm (push = +-pi/2) leaves the servo undefined."""
    allocator = Allocator(model, tilt_margin=0.0)
    previous = allocator.allocate([3, 2, 30, 0.2, -0.3, 0.4])
    problem = allocator._problem(frozenset())
    f = np.zeros(12)
    f[0] = 8.0  # rotor 0 along its arm
    f[3:] = allocator.allocate([0, 0, 25, 0, 0, 0]).f.ravel()[3:]
    answer = allocator._finish(np.zeros(6), f.tolist(), problem, previous.servo, previous.push,
                               "pinv", "")
    assert answer.servo[0] == previous.servo[0]
    assert answer.push[0] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(answer.f[0], [8, 0, 0], atol=1e-12)


def test_qp_answer_equals_the_pseudo_inverse_where_both_apply(model: mujoco.MjModel,
                                                              allocator: Allocator) -> None:
    """QP (a) returns the minimum-norm answer: the allocation is continuous across layers.
    Where the pseudo-inverse is inside both its exact limits and the QPs' polytopes by
    ORACLE_BAND (so that layer 1 answers and QP (a) is feasible on any CPU), the layers'
    labels are asserted and their thrust vectors agree."""
    rng = np.random.default_rng(6)
    problem = allocator._problem(frozenset())
    checked = 0
    for wrench in random_wrenches(model, rng, 40, force_sd=5.0, torque_sd=1.0):
        fast = allocator.allocate(wrench)
        slow = allocator._qp(wrench, wrench.tolist(), problem, allocator._zeros,
                             allocator._zeros)
        np.testing.assert_allclose(slow.f, fast.f, atol=1e-8)
        np.testing.assert_allclose(slow.servo, fast.servo, atol=1e-8)
        if min(pinv_slack(allocator, wrench), pinv_slack(allocator, wrench, polytope=True)) \
                > ORACLE_BAND:
            assert fast.stage == "pinv" and slow.qp_step == "exact"
            checked += 1
    assert checked >= 35


def test_answers_do_not_depend_on_the_solver_history(model: mujoco.MjModel) -> None:
    """DAQP warm-starts from its last active set; the QPs are strictly convex, so the answer
    of a demand is the same whatever came before: the same thrust vectors (1e-6 N: DAQP's
    answers from two active-set histories) and wrench, and, for the demands the oracles call
    clearly (`expected_step`), the stage, QP step and verdict they call."""
    rng = np.random.default_rng(9)
    wrenches = random_wrenches(model, rng, 60)
    first = [Allocator(model).allocate(w) for w in wrenches]  # fresh solver for each
    shared = Allocator(model)
    called = {"pinv": 0, "exact": 0, "torque_first": 0, "weighted": 0}
    for w, ref in zip(wrenches[::-1], first[::-1], strict=True):
        answer = shared.allocate(w)
        np.testing.assert_allclose(answer.f, ref.f, atol=1e-6)
        np.testing.assert_allclose(answer.achieved, ref.achieved, atol=1e-5)
        step = expected_step(shared, w)
        if step is None:
            continue
        for a in (answer, ref):
            assert (a.stage, a.qp_step) == step
            assert a.feasible == (step[1] in ("", "exact"))
        called[step[1] or "pinv"] += 1
    assert sum(called.values()) >= 55 and min(called.values()) >= 3, called


def test_thrust_min_is_respected(model: mujoco.MjModel) -> None:
    allocator = Allocator(model, thrust_min=1.0)
    rng = np.random.default_rng(10)
    for wrench in random_wrenches(model, rng, 100):
        answer = allocator.allocate(wrench)
        assert_within_limits(allocator, answer)
        assert np.all(answer.f[:, 2] >= 1.0 - 1e-9)


def test_geometry_and_model_give_the_same_allocator(model: mujoco.MjModel) -> None:
    """A layer-1 answer and a saturated QP answer: the same commands (`assert_same_answer`)."""
    from_model, from_geometry = Allocator(model), Allocator(rotor_geometry(model))
    for wrench in ([2, 1, 30, 0.1, 0.2, 0.3], [0, 0, 200, 0, 0, 0], [9, -4, 40, 1.5, 0, 0.4]):
        assert_same_answer(from_model.allocate(wrench), from_geometry.allocate(wrench),
                           from_model)


def test_ball_polytope_is_inside_the_ball() -> None:
    for facets in (19, 37, 61, 87):
        normals, rho = ball_polytope(facets)
        assert normals.shape == (facets, 3)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1)
        # Random points of the polytope (rejection sampling in the half-ball) stay inside the
        # unit ball, and the half-ball of radius rho is inside the polytope.
        rng = np.random.default_rng(facets)
        points = rng.uniform(-1, 1, size=(20000, 3))
        points[:, 2] = np.abs(points[:, 2])
        inside = (points @ normals.T).max(axis=1) <= rho
        assert np.all(np.linalg.norm(points[inside], axis=1) <= 1 + 1e-12)
        assert np.all(inside[np.linalg.norm(points, axis=1) <= rho])
    assert ball_polytope(61)[1] > 0.975


def test_polytope_vertices_are_qhulls() -> None:
    """The vertex enumeration of the QP sets against qhull's (scipy's HalfspaceIntersection):
    the thrust-ball polytopes and each rotor's QP set (tilt faces, the polytope, T_min) have
    the same vertices to round-off of their scale."""
    from scipy.spatial import HalfspaceIntersection

    from tiltquad.allocation.polytope import halfspace_vertices, rotor_vertices

    def distance(a: np.ndarray, b: np.ndarray) -> float:  # Hausdorff, max norm
        d = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2)
        return float(max(d.min(axis=1).max(), d.min(axis=0).max()))

    for facets in (19, 37, 61, 87):
        normals, rho = ball_polytope(facets)
        hs = np.vstack([np.hstack([normals, -np.ones((facets, 1))]), [0.0, 0.0, -1.0, 0.0]])
        ours = halfspace_vertices(hs)
        qhull = HalfspaceIntersection(hs, np.array([0.0, 0.0, 0.3])).intersections
        assert distance(ours, qhull) <= 1e-12
        # Each vertex once: no two closer than the polytope's shortest edge can be.
        gaps = np.abs(ours[:, None, :] - ours[None, :, :]).max(axis=2) + np.eye(len(ours))
        assert gaps.min() > 1e-6
        assert rho == pytest.approx(1.0 / np.linalg.norm(qhull, axis=1).max(), rel=1e-12)
    # Rotor QP sets: tilt half-spaces g . f <= 0 (random, each holding the vertical), the
    # polytope at T_max = 20 N and f_z >= T_min.
    normals, rho = ball_polytope(61)
    rng = np.random.default_rng(7)
    for _ in range(6):
        faces = rng.normal(size=(4, 3))
        faces[:, 2] = -np.abs(faces[:, 2]) - 0.2
        faces /= np.linalg.norm(faces, axis=1, keepdims=True)
        ours = rotor_vertices(faces, normals, rho, 20.0, 0.4)
        hs = np.array([[*g, 0.0] for g in faces] + [[*g, -rho * 20.0] for g in normals]
                      + [[0.0, 0.0, -1.0, 0.4]])
        qhull = HalfspaceIntersection(hs, np.array([0.0, 0.0, 0.5 * (0.4 + rho * 20.0)]))
        assert distance(ours, qhull.intersections) <= 1e-9 * 20.0


# --------------------------------------------------------------------------------------------
# Trajectories and the CLI helpers


def test_paper_reference_wrench_is_eq3_inverted(model: mujoco.MjModel) -> None:
    """PaperPlant's eq. (3) driven by the wrench accelerates exactly as the reference."""
    params = vehicle_params(model)
    uncertainty = Uncertainty()
    plant = PaperPlant(params, uncertainty)
    times = np.linspace(0.0, 20.0, 41)
    wrenches = paper_reference_wrenches(model, times, uncertainty=uncertainty)
    assert wrenches.shape == (41, 6)
    for t, w in zip(times, wrenches, strict=True):
        att, pos = PAPER_REFERENCE.attitude(t), PAPER_REFERENCE.position(t)
        x = np.concatenate([pos.pos, pos.vel, att.pos, att.vel])
        dx = plant.derivative(t, x, Wrench(w[:3], w[3:]))
        np.testing.assert_allclose(dx[3:6], pos.acc, atol=1e-9)
        np.testing.assert_allclose(dx[9:12], att.acc, atol=1e-9)
    # Without damping and at rest the force is the weight in the body frame.
    still = paper_reference_wrenches(model, [0.0], uncertainty=Uncertainty.none())[0]
    eta = PAPER_REFERENCE.attitude(0.0).pos
    expected = frames.rot_e2b(eta) @ (
        params.mass * PAPER_REFERENCE.position(0.0).acc - params.mass * params.gravity
    )
    np.testing.assert_allclose(still[:3], expected, rtol=1e-12)


def test_check_trajectory_on_the_paper_reference(model: mujoco.MjModel,
                                                 allocator: Allocator) -> None:
    times = np.linspace(0.0, 20.0, 401)
    report = check_trajectory(allocator, times, paper_reference_wrenches(model, times))
    text = format_report(report)
    print("\n" + text)
    assert report.times.shape == (401,) and report.thrust.shape == (401, 4)
    assert 0.0 <= report.fraction_feasible <= 1.0
    assert report.worst_margin == report.margin.min()
    assert report.worst_time in times
    assert 0 < report.peak_thrust <= report.thrust_max
    assert report.peak_tilt <= math.pi / 2
    assert (report.fraction_feasible == 1.0) == (report.infeasible == ())
    for start, end in report.saturated + report.infeasible:
        assert start <= end
    for line in ("feasible", "worst margin", "saturation", "peak thrust", "peak tilt"):
        assert line in text


def test_check_trajectory_reports_saturation_ranges(allocator: Allocator) -> None:
    times = np.linspace(0, 1, 11)
    wrenches = np.tile([0, 0, 30.0, 0, 0, 0], (11, 1))
    wrenches[3:6, 2] = 200.0  # beyond the thrust limit from 0.3 s to 0.5 s
    report = check_trajectory(allocator, times, wrenches)
    assert report.infeasible == (pytest.approx((0.3, 0.5)),)
    assert report.saturated == (pytest.approx((0.3, 0.5)),)
    assert report.fraction_feasible == pytest.approx(8 / 11)
    assert 0.3 - 1e-12 <= report.worst_time <= 0.5 + 1e-12
    with pytest.raises(ValueError, match="instant 2"):
        wrenches[2, 4] = math.nan
        check_trajectory(allocator, times, wrenches)


def test_to_json(allocator: Allocator) -> None:
    out = to_json(allocator.allocate([1, 2, 30, 0.1, 0.0, -0.1]))
    assert set(out) == {"feasible", "margin", "residual", "thrust", "rotor_speed", "servo",
                        "push", "active", "stage", "qp_step", "failed_rotors", "unmet"}
    assert len(out["residual"]) == 6 and all(len(out[k]) == 4 for k in ("thrust", "servo"))
    assert json.loads(json.dumps(out)) == out


# --------------------------------------------------------------------------------------------
# Continuity along saturated flight and the rate-aware layer 3

SERVO_RATE = 10.0  # rad/s, a hobby servo (docs/allocation.md)
THRUST_RATE = 20.0 / 0.03  # N/s: T_max over the 30 ms rotor lag
STEP_LIMIT = 0.2  # rad per 1 ms step without rate limits
IDLE_FRACTION = 0.05  # of T_max: a rotor this close to zero thrust has no defined direction
SETTLE_STEPS = 5  # steps after a change of QP step (lexicographic level) or stage


class _Recorder:
    """Wraps an allocator in a flight: records every demand and answer. It offers the flight
    no compiled layer 1 (`tiltquad.allocation.Allocator.fast_path`), so every demand comes
    here (the allocator's own layer 1 gives the same answers)."""

    def __init__(self, allocator: Allocator) -> None:
        self.allocator = allocator
        self.lift_floor = allocator.lift_floor
        self.wrenches: list[np.ndarray] = []
        self.answers: list[Allocation] = []

    def allocate(self, wrench, previous=None, failed=None, *, up=None) -> Allocation:
        answer = self.allocator.allocate(wrench, previous, failed, up=up)
        self.wrenches.append(np.array(wrench, dtype=float))
        self.answers.append(answer)
        return answer


def _fly(allocator: Allocator, duration: float) -> tuple[object, _Recorder]:
    from tiltquad.control import make_controller
    from tiltquad.plants import MujocoPlant
    from tiltquad.sim import simulate

    # The ideal variant (ideal servos: the angles follow the commands at once), whose flights
    # without the continuity term chatter the most; the allocator's numbers are the same.
    plant = MujocoPlant(variant="ideal")
    recorder = _Recorder(allocator)
    log = simulate(plant, make_controller("aftnc", plant.params), duration, allocator=recorder,
                   plant_name="mujoco")
    return log, recorder


def _chain(allocator: Allocator, wrenches: np.ndarray) -> list[Allocation]:
    previous, out = None, []
    for wrench in wrenches:
        previous = allocator.allocate(wrench, previous)
        out.append(previous)
    return out


def _branch_change(answers: list[Allocation], thrust_max: np.ndarray):
    """A predicate ``(k0, k1, i) -> bool``: whether rotor i is at a genuine branch change
    somewhere between answers k0 and k1. Branch changes: the rotor is nearly idle in one of
    the answers k0..k1 (thrust below IDLE_FRACTION T_max: its direction is undefined at zero
    thrust, and it may resume in another), or the answers changed their QP step or stage at
    an answer from k0 + 1 - SETTLE_STEPS to k1 (a different lexicographic level: torque out
    of reach -> torque met -> demand met, e.g. when saturation ends)."""
    thrust = np.array([a.thrust for a in answers])
    level = [(a.stage, a.qp_step) for a in answers]
    changed = np.array([k for k in range(1, len(level)) if level[k] != level[k - 1]], dtype=int)

    def at_branch(k0: int, k1: int, i: int) -> bool:
        idle = thrust[k0:k1 + 1, i].min() < IDLE_FRACTION * thrust_max[i]
        settling = bool(np.any((changed >= k0 + 1 - SETTLE_STEPS) & (changed <= k1)))
        return idle or settling

    return at_branch


def _angles(answers: list[Allocation]) -> np.ndarray:
    """Servo and push angles of ``answers``, shape (N, 8), rad."""
    return np.hstack([np.array([a.servo for a in answers]), np.array([a.push for a in answers])])


def _jumps(answers: list[Allocation], thrust_max: np.ndarray) -> tuple[int, list[tuple]]:
    """Steps k -> k+1 where a rotor's servo or push angle moves more than STEP_LIMIT: how
    many (per rotor), and those not at a genuine branch change (`_branch_change`) as
    (k, rotor, level at k, level at k+1), level = (stage, qp_step)."""
    at_branch = _branch_change(answers, thrust_max)
    n = len(answers[0].servo)
    step = np.abs(np.diff(_angles(answers), axis=0))
    big = np.maximum(step[:, :n], step[:, n:]) > STEP_LIMIT  # (N - 1, n): servo or push
    level = [(a.stage, a.qp_step) for a in answers]
    unjustified = [(int(k), int(i), level[k], level[k + 1])
                   for k, i in zip(*np.nonzero(big), strict=True)
                   if not at_branch(k, k + 1, int(i))]
    return int(big.sum()), unjustified


def _reversals(answers: list[Allocation], thrust_max: np.ndarray,
               size: float) -> list[tuple[int, int]]:
    """Chattering: the steps k -> k+1 -> k+2 where an angle moves more than ``size`` (rad) and
    then more than ``size`` straight back, not at a genuine branch change: (k, angle) with
    angles 0..n-1 the servos and n..2n-1 the pushes."""
    at_branch = _branch_change(answers, thrust_max)
    n = len(answers[0].servo)
    d = np.diff(_angles(answers), axis=0)
    back = (d[:-1] * d[1:] < 0) & (np.minimum(np.abs(d[:-1]), np.abs(d[1:])) > size)
    return [(int(k), int(j)) for k, j in zip(*np.nonzero(back), strict=True)
            if not at_branch(k, k + 2, int(j) % n)]


def _variation(answers: list[Allocation]) -> float:
    """Total variation of all hinge angles along ``answers``, rad."""
    return float(np.abs(np.diff(_angles(answers), axis=0)).sum())


@pytest.fixture(scope="module")
def saturated_flight(model: mujoco.MjModel) -> np.ndarray:
    """The demands (2501, 6) of the first 2.5 s of the paper's closed-loop MuJoCo flight of
    AFTNC, flown with the allocator without its continuity term (whose chattering angles make
    the attitude loop oscillate): mostly saturated, fast-varying demands, recorded in
    tests/data/saturated_demands.npz (an input sequence: the allocator is replayed on it open
    loop, so a closed-loop flight's chaos cannot change the test). The array is read-only,
    shared by the tests as data, not solver state."""
    wrenches = np.load(DATA_DIR / "saturated_demands.npz")["wrenches"]
    wrenches.setflags(write=False)
    answers = _chain(Allocator(model, continuity=0.0), wrenches[:500])
    assert np.mean([not a.feasible for a in answers]) > 0.4  # still saturated demands
    return wrenches


def test_saturated_demands_give_continuous_angles(model: mujoco.MjModel,
                                                  saturated_flight: np.ndarray) -> None:
    """Along 2500 saturated demands (1 ms apart) the continuity term removes the chattering:
    outside a branch change no angle steps more than 0.1 rad and straight back (without it:
    more than 10), and all but a few of the hundreds of angle steps over 0.2 rad are gone; the
    angles' total variation is at most 60 % of what it was. Attitude torque is still met as before
    (torque residual within 0.01 N m of it); the force error grows by at most 5 % (rms).

    The demands come from a chaotic flight (continuity 0), which another seed, or another
    CPU's rounding, changes in detail; the bounds hold with margin for the flights of
    controller seeds 0-5 (`python scripts/continuity_seeds.py`: reversals > 0.1 rad 14-33
    without, 0 with; variation ratio 0.39-0.45; steps > 0.2 rad outside a branch change
    228-355 without, 0-3 with, all in monotone sweeps after a fast demand, the largest
    0.28 rad; steps > 0.2 rad in all: 19-24 with)."""
    old = _chain(Allocator(model, continuity=0.0), saturated_flight)
    new = _chain(Allocator(model), saturated_flight)
    thrust_max = rotor_geometry(model).thrust_max
    old_big, old_bad = _jumps(old, thrust_max)
    new_big, new_bad = _jumps(new, thrust_max)
    old_back, new_back = (_reversals(a, thrust_max, 0.1) for a in (old, new))
    ratio = _variation(new) / _variation(old)
    print(f"\nangle steps > {STEP_LIMIT} rad in {len(new)} steps: without continuity {old_big} "
          f"({len(old_bad)} not at a branch change), with {new_big} ({len(new_bad)}); "
          f"reversals > 0.1 rad {len(old_back)} -> {len(new_back)}; total variation ratio "
          f"{ratio:.2f}")
    assert len(old_back) > 10 and len(old_bad) > 100  # the chattering this fixes
    assert new_back == [], new_back  # (k, angle): angles 0-3 servo, 4-7 push
    assert ratio <= 0.6
    assert len(new_bad) <= 5, new_bad
    assert new_big <= 30
    for answer in new[::50]:
        assert_within_limits(Allocator(model), answer)
    r_old = np.array([a.residual for a in old])
    r_new = np.array([a.residual for a in new])
    # Torque: met exactly by every torque_first answer, traded as before by weighted ones.
    assert np.sqrt(np.mean(r_new[:, 3:] ** 2)) <= np.sqrt(np.mean(r_old[:, 3:] ** 2)) + 1e-2
    assert np.abs(r_new[:, 3:]).max() <= np.abs(r_old[:, 3:]).max() + 1e-2
    assert np.sqrt(np.mean(r_new[:, :3] ** 2)) <= 1.05 * np.sqrt(np.mean(r_old[:, :3] ** 2))
    # Same verdicts, but for demands within ORACLE_BAND of a verdict boundary.
    differ = [k for k, (a, b) in enumerate(zip(new, old, strict=True)) if a.feasible != b.feasible]
    assert len(differ) <= 5, differ
    for k in differ:
        assert verdict_is_close(Allocator(model), saturated_flight[k]), k


def test_closed_loop_flight_has_continuous_angles(model: mujoco.MjModel) -> None:
    """The paper's MuJoCo flight, 2.5 s (saturated until ~1.6 s) with the default allocator:
    the commanded angles never jump by more than 0.2 rad but at branch changes."""
    log, recorder = _fly(Allocator(model), 2.5)
    assert log.status == "completed"
    big, bad = _jumps(recorder.answers, rotor_geometry(model).thrust_max)
    print(f"\nclosed loop: {big} angle steps > {STEP_LIMIT} rad, {len(bad)} not at a branch "
          "change")
    assert bad == []
    assert big <= 30


@pytest.mark.parametrize("failed", [(), (1,)], ids=["intact", "rotor1-failed"])
def test_rate_limits_bound_every_step(model: mujoco.MjModel, saturated_flight: np.ndarray,
                                      failed: tuple[int, ...]) -> None:
    """With servo_rate and thrust_rate every command moves at most rate x dt from the previous
    one (exactly, for healthy rotors), stays within its limits, and the rate stage reports
    its active rate limits."""
    allocator = Allocator(model, servo_rate=SERVO_RATE, thrust_rate=THRUST_RATE)
    dt = allocator.dt
    previous = allocator.allocate(saturated_flight[0], failed=set(failed))
    stages = set()
    healthy = [i for i in range(4) if i not in failed]
    counts = {"servo_rate": 0, "push_rate": 0, "thrust_rate": 0}
    for wrench in saturated_flight[1:1500]:
        answer = allocator.allocate(wrench, previous, failed=set(failed))
        assert_within_limits(allocator, answer)
        assert np.all(np.abs(answer.servo - previous.servo)[healthy] <= SERVO_RATE * dt)
        assert np.all(np.abs(answer.push - previous.push)[healthy] <= SERVO_RATE * dt)
        assert np.all(np.abs(answer.thrust - previous.thrust)[healthy] <= THRUST_RATE * dt)
        stages.add(answer.stage)
        for label in answer.active:
            name = label.split("[")[0]
            if name in counts:
                counts[name] += 1
        previous = answer
    assert "rate" in stages
    # Each kind of rate limit reported, in many calls (> 700 of 1500 each here: one call's
    # label is a matter of round-off where a limit is reached with a zero multiplier).
    print(f"\nfailed={failed}: rate limits reported {counts}")
    assert min(counts.values()) >= 20, counts


def test_rate_limits_in_the_closed_loop(model: mujoco.MjModel) -> None:
    """The paper flight with servo_rate = 10 rad/s: commands bounded by 0.01 rad per step,
    and the vehicle still leaves saturation and tracks."""
    log, recorder = _fly(Allocator(model, servo_rate=SERVO_RATE, thrust_rate=THRUST_RATE), 2.5)
    assert log.status == "completed"
    servo = np.array([a.servo for a in recorder.answers])
    push = np.array([a.push for a in recorder.answers])
    assert np.abs(np.diff(servo, axis=0)).max() <= SERVO_RATE * 1e-3
    assert np.abs(np.diff(push, axis=0)).max() <= SERVO_RATE * 1e-3
    assert all(a.feasible for a in recorder.answers[-300:])


def test_rate_step_keeps_answers_within_reach(model: mujoco.MjModel) -> None:
    """Slow demands (the paper's reference at 1 kHz) never reach the rate limits: the answers
    are those without them (the rate layer only acts when needed)."""
    times = np.arange(0.0, 2.0, 1e-3)
    wrenches = paper_reference_wrenches(model, times)
    free = _chain(Allocator(model), wrenches)
    rated_allocator = Allocator(model, servo_rate=SERVO_RATE, thrust_rate=THRUST_RATE)
    rated = _chain(rated_allocator, wrenches)
    # Clear of every decision: the pseudo-inverse inside its limits by > 1e-3 T_max and every
    # step well within the rate limits and the fast path's 0.05 rad; so layer 1 answers.
    assert min(a.margin for a in free) > 1e-3
    assert np.abs(np.diff(_angles(free), axis=0)).max() < 0.5 * SERVO_RATE * 1e-3
    assert np.abs(np.diff([a.thrust for a in free], axis=0)).max() < 0.5 * THRUST_RATE * 1e-3
    assert all(a.stage == "pinv" for a in rated)
    assert all(a.feasible for a in rated)
    for field in ("f", "achieved", "thrust"):
        np.testing.assert_allclose(np.array([getattr(a, field) for a in rated]),
                                   np.array([getattr(a, field) for a in free]), rtol=0,
                                   atol=SAME_F, err_msg=field)
    # Every rotor above IDLE_FRACTION T_max throughout: every angle is compared too.
    assert min(a.thrust.min() for a in free) > IDLE_FRACTION * 20.0
    np.testing.assert_allclose(_angles(rated), _angles(free), rtol=0, atol=SAME_ANGLE)


def test_a_far_demand_is_approached_at_the_rate_limits(model: mujoco.MjModel) -> None:
    """From hover to a demand that needs 0.6 rad of tilt: the servos move 0.01 rad per step
    (10 rad/s) and the demand is met after the slew, the residual shrinking on the way."""
    allocator = Allocator(model, servo_rate=SERVO_RATE, thrust_rate=THRUST_RATE)
    target = np.array([12.0, -8.0, 26.0, 0.3, -0.2, 0.4])
    final = allocator.allocate(target)
    # Feasible by a clear margin: an infeasible answer on the way can only be the rate stage's.
    assert final.feasible and final.margin > 0.1
    previous = allocator.allocate(hover_wrench(model))
    steps, limited, errors = 0, 0, []
    full_step = (1 - 1e-6) * SERVO_RATE * allocator.dt
    while True:
        answer = allocator.allocate(target, previous)
        moved = max(np.abs(answer.servo - previous.servo).max(),
                    np.abs(answer.push - previous.push).max())
        assert moved <= SERVO_RATE * allocator.dt
        steps += 1
        if answer.feasible:
            break
        assert answer.stage == "rate"
        limited += moved >= full_step  # some hinge slews at its rate limit
        errors.append(np.abs(answer.residual).max())
        assert steps < 200
        previous = answer
    slew = max(np.abs(final.servo).max(), np.abs(final.push).max())
    # Other answers than `final` (the minimum-norm one) meet the demand nearer to hover, so the
    # slew to `final` (58 steps) bounds the steps only roughly: 52 measured. 0.8 is that
    # observation with a margin, not a guarantee.
    assert steps >= 0.8 * slew / (SERVO_RATE * allocator.dt)
    assert limited >= 0.9 * (steps - 1)
    assert errors[-1] < 0.2 * errors[0]


def test_continuity_never_changes_a_verdict(model: mujoco.MjModel, allocator: Allocator) -> None:
    """Chained calls (each given the previous answer, as in flight) along a random walk across
    the boundary of the attainable set: the same verdicts as independent calls (which the
    conic oracle checks above), commands within limits. The chain and the independent calls
    have their own allocators; a verdict may differ only for a demand within ORACLE_BAND of a
    verdict boundary (the oracles decide)."""
    rng = np.random.default_rng(12)
    chained = Allocator(model)
    w = hover_wrench(model)
    previous = None
    verdicts = []
    close = 0
    for k in range(1500):
        w = w + np.concatenate([rng.normal(size=3) * 2.0, rng.normal(size=3) * 0.2])
        w = hover_wrench(model) + 0.99 * (w - hover_wrench(model))  # stay near hover
        previous = chained.allocate(w, previous)
        if k % 10 == 0:
            assert_within_limits(chained, previous)
        alone = allocator.allocate(w)
        if previous.feasible != alone.feasible:
            assert verdict_is_close(allocator, w), w
            close += 1
        if previous.feasible:
            np.testing.assert_allclose(previous.achieved, w, atol=1e-6)
        verdicts.append(previous.feasible)
    # The walk must cross the boundary often, both ways (seed 12: 1295 feasible, 205
    # infeasible, 46 crossings), or the verdict checks above test one side only.
    verdicts = np.array(verdicts)
    crossings = int(np.count_nonzero(verdicts[1:] != verdicts[:-1]))
    assert verdicts.sum() >= 50 and (~verdicts).sum() >= 50 and crossings >= 10, (
        verdicts.sum(), (~verdicts).sum(), crossings)
    assert close <= 3


def test_continuity_keeps_the_verdict_beyond_the_polytope(model: mujoco.MjModel) -> None:
    """Straight up at 79.5 N: inside the exact thrust balls (pseudo-inverse, feasible) but
    beyond the QPs' polytopes. After a far previous answer the continuity check sends the
    call to the QPs, which cannot meet it: the pseudo-inverse's answer stands."""
    allocator = Allocator(model)
    wrench = [0.0, 0.0, 79.5, 0.0, 0.0, 0.0]
    assert allocator.allocate(wrench).feasible
    previous = allocator.allocate([10, 10, 30, 0.5, -0.5, 0.2])
    assert np.abs(previous.servo).max() > 0.4
    answer = allocator.allocate(wrench, previous)
    assert answer.feasible and answer.stage == "pinv"
    np.testing.assert_allclose(answer.thrust, 79.5 / 4)


def test_nearly_idle_rotor_keeps_its_angles_when_saturated(model: mujoco.MjModel) -> None:
    """A saturated answer (given the previous one) whose rotor has a tiny thrust vector in
    another corner of its tilt cone: the rotor keeps the previous angles (no ~pi flip of the
    servo when f_y changes sign near f_z ~ 0), with the thrust of f along them."""
    allocator = Allocator(model)
    problem = allocator._problem(frozenset())
    previous = allocator.allocate([3, 2, 30, 0.2, -0.3, 0.4])
    f = previous.f.ravel().copy()
    a, b = previous.servo[0], previous.push[0]
    tiny = 5e-3  # N, below the soft hold (1e-3 T_max)
    f[:3] = tiny * np.array([0.7, 0.7, 0.06])  # the opposite servo corner
    held = allocator._finish(np.zeros(6), f.tolist(), problem, previous.servo, previous.push,
                             "qp", "torque_first", [], soft_hold=True)
    assert held.servo[0] == a and held.push[0] == b
    d = np.array([np.sin(b), -np.sin(a) * np.cos(b), np.cos(a) * np.cos(b)])
    assert held.thrust[0] == pytest.approx(max(0.0, d @ f[:3]), abs=1e-15)
    free = allocator._finish(np.zeros(6), f.tolist(), problem, previous.servo, previous.push,
                             "qp", "torque_first", [])
    assert free.servo[0] < -1.4  # without the hold: the corner at -85 deg


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(st.floats(min_value=-80.0, max_value=80.0), min_size=6, max_size=6),
    st.lists(st.floats(min_value=-80.0, max_value=80.0), min_size=6, max_size=6),
    st.sampled_from([(), (2,), (0, 3)]),
    st.sampled_from([(SERVO_RATE, THRUST_RATE), (SERVO_RATE, None), (None, 50.0)]),
)
def test_rate_limited_commands_are_always_within_reach(
    model: mujoco.MjModel, rate_allocators, first: list[float], second: list[float],
    failed: tuple[int, ...], rates: tuple[float | None, float | None],
) -> None:
    allocator = rate_allocators(rates)
    previous = allocator.allocate(np.array(first) + hover_wrench(model), failed=set(failed))
    answer = allocator.allocate(np.array(second) + hover_wrench(model), previous,
                                failed=set(failed))
    assert_within_limits(allocator, answer)
    healthy = [i for i in range(4) if i not in failed]
    servo_rate, thrust_rate = rates
    if servo_rate is not None:
        assert np.all(np.abs(answer.servo - previous.servo)[healthy] <= servo_rate * 1e-3)
        assert np.all(np.abs(answer.push - previous.push)[healthy] <= servo_rate * 1e-3)
    if thrust_rate is not None:
        assert np.all(np.abs(answer.thrust - previous.thrust)[healthy] <= thrust_rate * 1e-3)


@pytest.fixture()
def rate_allocators(model: mujoco.MjModel):
    """``get((servo_rate, thrust_rate))``: this test's allocator with those rate limits,
    created fresh for the test on first use. The examples of one hypothesis test share it
    (its warm start carries over between them): they assert per-answer invariants (finite,
    within limits and within rate x dt of the previous answer), which hold whatever the
    solver history."""
    made: dict[tuple, Allocator] = {}

    def get(rates: tuple) -> Allocator:
        if rates not in made:
            made[rates] = Allocator(model, servo_rate=rates[0], thrust_rate=rates[1])
        return made[rates]

    return get


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"continuity": -1.0}, "-1.0"),
        ({"continuity": math.inf}, "inf"),
        ({"servo_rate": 0.0}, "servo_rate"),
        ({"servo_rate": -10.0}, "-10.0"),
        ({"thrust_rate": math.nan}, "thrust_rate"),
        ({"dt": 0.0}, "dt"),
    ],
)
def test_bad_rate_arguments_raise_naming_the_value(model: mujoco.MjModel, kwargs: dict,
                                                   match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Allocator(model, **kwargs)


# --------------------------------------------------------------------------------------------
# The lift floor: with ``up``, a saturated answer keeps min(up . u, lift_floor, the
# largest lift) along up before the torque is met


WEIGHT = 2.878 * 9.81  # N, the model's m g (checked in test_lift_floor_fixture_weight)


@pytest.fixture()
def floored(model: mujoco.MjModel) -> Allocator:
    """A fresh allocator with a lift floor of 1.15 m g (no solver history), in the intact
    vehicle's order also with failed rotors (lift floor, torque, force: no failure
    priorities, which `test_failure_priorities_against_the_conic_oracle` covers)."""
    return Allocator(model, lift_floor=1.15 * WEIGHT, failure_priority=False)


# N: the lift floor binds (or is slack) by a clear margin beyond 1e-3 T_max (T_max = 20 N).
FLOOR_CLEAR = 1e-3 * 20.0


def test_lift_floor_fixture_weight(model: mujoco.MjModel) -> None:
    params = vehicle_params(model)
    assert WEIGHT == pytest.approx(params.mass * np.linalg.norm(params.gravity), rel=1e-12)


def random_up(rng: np.random.Generator, max_tilt: float = 1.3) -> np.ndarray:
    """The world's up axis in the body frame, R_E2B(eta) e_z, for random roll and pitch."""
    phi, theta = rng.uniform(-max_tilt, max_tilt, size=2)
    return frames.rot_e2b(np.array([phi, theta, rng.uniform(-3, 3)]))[:, 2]


def lift_floor_oracle(allocator: Allocator, wrench: np.ndarray, failed: tuple[int, ...],
                      up: np.ndarray) -> tuple[float, float, float]:
    """The lexicographic problem of the lift floor, solved by Clarabel over the allocator's own
    QP set (polytope, tilt half-spaces, f_z >= T_min; failed rotors f_i = 0):
    L = min(up . u, lift_floor, max up . A_u f); then t* = min ||A_tau f - tau|| s.t.
    up . A_u f >= L; then F* = min ||A_u f - u|| s.t. that and ||A_tau f - tau|| <= t*.
    Returns (L, t*, F*, the lift up . A_u f of min ||A_u f - u|| s.t. A_tau f = the torque
    reached, without the row up . A_u f >= L: below L the row binds with a positive
    multiplier in the allocator's last QP)."""
    a = allocator.wrench_matrix
    n = allocator.n_rotors
    nvar = 3 * n + 1  # f, s (an epigraph variable)
    g = up @ a[:3]
    base_rows, base_rhs, base_cones = [], [], []
    for i in range(n):
        cols = slice(3 * i, 3 * i + 3)
        if i in failed:
            rows = np.zeros((3, nvar))
            rows[:, cols] = np.eye(3)
            base_rows.append(rows)
            base_rhs.append(np.zeros(3))
            base_cones.append(clarabel.ZeroConeT(3))
            continue
        block, block_rhs = _qp_set_rows(allocator, i, cols, nvar)
        base_rows.append(block)
        base_rhs.append(block_rhs)
        base_cones.append(clarabel.NonnegativeConeT(len(block_rhs)))

    def solve(cost: np.ndarray, rows: list, rhs: list, cones: list) -> np.ndarray:
        opts = clarabel.DefaultSettings()
        opts.verbose = False
        opts.tol_gap_abs = opts.tol_gap_rel = opts.tol_feas = 1e-10
        solver = clarabel.DefaultSolver(
            sp.csc_matrix((nvar, nvar)), cost, sp.csc_matrix(np.vstack(base_rows + rows)),
            np.concatenate(base_rhs + rhs), base_cones + cones, opts)
        solution = solver.solve()
        assert str(solution.status) in ("Solved", "AlmostSolved"), solution.status
        return np.array(solution.x)

    def norm_cone(m: np.ndarray, r: np.ndarray, bound: float | None) -> tuple:
        """||m f - r|| <= s (bound None) or <= bound."""
        rows = np.zeros((len(r) + 1, nvar))
        if bound is None:
            rows[0, -1] = -1
        rows[1:, : 3 * n] = -m
        return rows, np.r_[0.0 if bound is None else bound, -r], clarabel.SecondOrderConeT(
            len(r) + 1)

    top = float(g @ solve(np.r_[-g, 0.0], [], [], [])[: 3 * n])
    floor = min(float(up @ wrench[:3]), allocator.lift_floor, top)
    lift_row = (np.r_[-g, 0.0][None, :], np.array([-floor]), clarabel.NonnegativeConeT(1))
    cost = np.zeros(nvar)
    cost[-1] = 1
    r1, b1, c1 = norm_cone(a[3:], wrench[3:], None)
    x = solve(cost, [lift_row[0], r1], [lift_row[1], b1], [lift_row[2], c1])
    reached = a[3:] @ x[: 3 * n]  # unique: the projection of tau on a convex set
    torque_error = float(np.linalg.norm(reached - wrench[3:]))
    r2, b2, c2 = norm_cone(a[3:], wrench[3:], torque_error * (1 + 1e-9) + 1e-9)
    r3, b3, c3 = norm_cone(a[:3], wrench[:3], None)
    x = solve(cost, [lift_row[0], r2, r3], [lift_row[1], b2, b3], [lift_row[2], c2, c3])
    force_error = float(np.linalg.norm(a[:3] @ x[: 3 * n] - wrench[:3]))
    # The allocator's last QP without the lift row: the least force error with the torque it
    # reached, A_tau f = that torque (A_u f, so the lift, is unique: a projection).
    fixed = np.hstack([a[3:], np.zeros((3, 1))])
    x = solve(cost, [fixed, r3], [reached, b3], [clarabel.ZeroConeT(3), c3])
    return floor, torque_error, force_error, float(g @ x[: 3 * n])


@pytest.mark.parametrize(
    "failed, lift_scale, torque_sd",
    [((), (1.0, 3.0), 6.0), ((0,), (0.9, 1.6), 0.6), ((3,), (0.9, 1.6), 0.6)],
    ids=["intact", "rotor1-failed", "rotor4-failed"])
def test_lift_floor_against_the_conic_oracle(model: mujoco.MjModel, floored: Allocator,
                                             failed: tuple[int, ...],
                                             lift_scale: tuple[float, float],
                                             torque_sd: float) -> None:
    """Saturated demands at random attitudes: the answer lifts at least L along up, its
    torque error is the least possible above that floor, and its force error the least
    possible given that torque (Clarabel, the same lexicographic problem). "lift_floor" is
    listed where the floor binds by a clear margin (the allocator's last QP, the least force
    error at the torque reached, would lift FLOOR_CLEAR below L without the floor's row: the
    row's multiplier is positive), and never where the answer lifts FLOOR_CLEAR above L; with
    the row at its bound and a zero multiplier the label is a matter of round-off and is not
    asserted. The QP step "weighted" is asserted where the torque is out of reach above the
    floor by ORACLE_BAND."""
    rng = np.random.default_rng(61 + len(failed) * 7 + sum(failed))
    steps = {"torque_first": 0, "weighted": 0, "floor_binds": 0, "floor_slack": 0}
    for _ in range(60):
        up = random_up(rng)
        wrench = np.concatenate([up * WEIGHT * rng.uniform(*lift_scale)
                                 + rng.normal(size=3) * 15, rng.normal(size=3) * torque_sd])
        answer = floored.allocate(wrench, failed=set(failed), up=up)
        assert_within_limits(floored, answer)
        if answer.feasible:
            continue
        floor, torque_error, force_error, free_lift = lift_floor_oracle(floored, wrench,
                                                                        failed, up)
        lift = float(up @ answer.achieved[:3])
        assert lift >= floor - 1e-6
        err_tau = float(np.linalg.norm(answer.residual[3:]))
        assert torque_error - 1e-6 <= err_tau <= torque_error * (1 + 1e-6) + 1e-6
        err_force = float(np.linalg.norm(answer.residual[:3]))
        assert force_error - 1e-6 <= err_force <= force_error * (1 + 1e-4) + 1e-4
        if torque_error > ORACLE_BAND:  # the torque is out of reach above the floor
            assert answer.qp_step == "weighted"
        steps[answer.qp_step] += 1
        if lift > floor + FLOOR_CLEAR:
            assert "lift_floor" not in answer.active, (lift, floor)
            steps["floor_slack"] += 1
        elif free_lift < floor - FLOOR_CLEAR:
            assert "lift_floor" in answer.active, (free_lift, floor, answer.active)
            assert lift <= floor + 1e-6  # held at the floor
            steps["floor_binds"] += 1
    print(f"\nfailed={failed}: {steps}")
    # Both levels of the torque, and the floor binding and slack, took part.
    assert steps["torque_first"] >= 5 and steps["weighted"] >= 5, steps
    assert steps["floor_binds"] >= 10 and steps["floor_slack"] >= 5, steps


def test_up_without_a_lift_floor_changes_nothing(model: mujoco.MjModel) -> None:
    """The default allocator (no lift floor) gives the same answers with or without ``up``,
    alone and chained, intact and with a rotor failed. Each of the four call streams has its
    own fresh allocator (an allocator warm-starts from its own last call), and the answers
    are compared by what they command (`assert_same_answer`); a verdict may differ only for a
    demand within ORACLE_BAND of a verdict boundary, and then that chain's comparison ends
    (its previous answers differ from there on)."""
    rng = np.random.default_rng(62)
    compared = 0
    for failed in ((), (1,)):
        plain, with_up, chain, chain_up = (Allocator(model) for _ in range(4))
        previous = previous_up = None
        chained = True
        for wrench in random_wrenches(model, rng, 150):
            up = random_up(rng)
            a = plain.allocate(wrench, failed=set(failed))
            b = with_up.allocate(wrench, failed=set(failed), up=up)
            pairs = [(a, b, False)]
            if chained:
                previous = chain.allocate(wrench, previous, set(failed))
                previous_up = chain_up.allocate(wrench, previous_up, set(failed), up=up)
                pairs.append((previous, previous_up, True))
            for x, y, in_chain in pairs:
                if x.feasible != y.feasible:
                    assert verdict_is_close(plain, wrench, failed), (wrench, x, y)
                    chained = chained and not in_chain
                    continue
                assert_same_answer(x, y, plain)
                compared += 1
    assert compared >= 550  # of 600


def test_lift_floor_changes_no_verdict_and_no_feasible_answer(model: mujoco.MjModel) -> None:
    """Feasible demands get the same answer with the floor (it acts on saturated answers
    only), and every verdict is the same; chained calls too (the floor changes saturated
    answers, so the chains differ after them, but not their verdicts). Independent calls and
    each chain have their own fresh allocators; a verdict may differ only for a demand within
    ORACLE_BAND of a verdict boundary (the oracles decide)."""
    rng = np.random.default_rng(63)
    for failed in ((), (2,)):
        plain, floored = Allocator(model), Allocator(model, lift_floor=1.15 * WEIGHT)
        plain_chain = Allocator(model)
        floor_chain = Allocator(model, lift_floor=1.15 * WEIGHT)
        chain_plain = chain_floor = None
        saturated = close = 0
        for wrench in random_wrenches(model, rng, 200, force_sd=12.0, torque_sd=2.0):
            up = random_up(rng)
            a = plain.allocate(wrench, failed=set(failed))
            b = floored.allocate(wrench, failed=set(failed), up=up)
            chain_plain = plain_chain.allocate(wrench, chain_plain, set(failed))
            chain_floor = floor_chain.allocate(wrench, chain_floor, set(failed), up=up)
            assert_within_limits(floored, chain_floor)
            if a.feasible != b.feasible or chain_plain.feasible != chain_floor.feasible:
                assert verdict_is_close(plain, wrench, failed), (wrench, a, b)
                close += 1
                continue
            if a.feasible:
                assert_same_answer(a, b, plain)
            saturated += not a.feasible
        assert saturated >= 10 and close <= 2


def test_lift_floor_on_chained_saturated_calls(model: mujoco.MjModel,
                                               floored: Allocator) -> None:
    """Along a slowly turning saturated demand with rotor 1 failed (as in flight: previous
    answer given, continuity term): the floor and the least torque error hold in every call,
    up to the soft hold of nearly idle rotors (1e-3 T_max each)."""
    rng = np.random.default_rng(64)
    previous = None
    soft = 4 * 1e-3 * 20.0  # N (and N m / 0.3 m lever: generous)
    checked = 0
    for k in range(120):
        eta = np.array([-0.9 + 0.01 * k, -0.8 + 0.005 * k, 0.3])
        up = frames.rot_e2b(eta)[:, 2]
        wrench = np.concatenate([up * 1.3 * WEIGHT + rng.normal(size=3) * 2,
                                 [0.3, -0.3, 0.2] + rng.normal(size=3) * 0.05])
        previous = floored.allocate(wrench, previous, {0}, up=up)
        assert_within_limits(floored, previous)
        if previous.feasible:
            continue
        floor, torque_error, _, _ = lift_floor_oracle(floored, wrench, (0,), up)
        assert float(up @ previous.achieved[:3]) >= floor - soft
        assert np.linalg.norm(previous.residual[3:]) <= torque_error + soft
        checked += 1
    assert checked >= 60


def roll_pitch_oracle(allocator: Allocator, wrench: np.ndarray, failed: tuple[int, ...],
                      up: np.ndarray) -> tuple[float, float]:
    """The failure priorities' first two levels, solved by Clarabel over the allocator's QP
    set (failed rotors f_i = 0): L = min(up . u, lift_floor, max up . A_u f), then
    r* = min ||A_xy f - tau_xy|| s.t. up . A_u f >= L. Returns (L, r*)."""
    a = allocator.wrench_matrix
    n = allocator.n_rotors
    nvar = 3 * n + 1  # f, s (an epigraph variable)
    g = up @ a[:3]
    rows, rhs, cones = [], [], []
    for i in range(n):
        cols = slice(3 * i, 3 * i + 3)
        if i in failed:
            block = np.zeros((3, nvar))
            block[:, cols] = np.eye(3)
            rows.append(block)
            rhs.append(np.zeros(3))
            cones.append(clarabel.ZeroConeT(3))
        else:
            block, block_rhs = _qp_set_rows(allocator, i, cols, nvar)
            rows.append(block)
            rhs.append(block_rhs)
            cones.append(clarabel.NonnegativeConeT(len(block_rhs)))

    def solve(cost, extra_rows, extra_rhs, extra_cones):
        opts = clarabel.DefaultSettings()
        opts.verbose = False
        opts.tol_gap_abs = opts.tol_gap_rel = opts.tol_feas = 1e-10
        solver = clarabel.DefaultSolver(
            sp.csc_matrix((nvar, nvar)), cost, sp.csc_matrix(np.vstack(rows + extra_rows)),
            np.concatenate(rhs + extra_rhs), cones + extra_cones, opts)
        solution = solver.solve()
        assert str(solution.status) in ("Solved", "AlmostSolved"), solution.status
        return np.array(solution.x)

    top = float(g @ solve(np.r_[-g, 0.0], [], [], [])[: 3 * n])
    floor = min(float(up @ wrench[:3]), allocator.lift_floor, top)
    lift_row = np.r_[-g, 0.0][None, :]
    cone = np.zeros((3, nvar))
    cone[0, -1] = -1
    cone[1:, : 3 * n] = -a[3:5]
    cost = np.zeros(nvar)
    cost[-1] = 1
    x = solve(cost, [lift_row, cone], [np.array([-floor]), np.r_[0.0, -wrench[3:5]]],
              [clarabel.NonnegativeConeT(1), clarabel.SecondOrderConeT(3)])
    return floor, float(np.linalg.norm(a[3:5] @ x[: 3 * n] - wrench[3:5]))


# N m: QP (c') weights the roll/pitch error W = 1e6 times the rest, which leaves it within
# about 4e-3 N m of the least (tiltquad.allocation.priority); 1e-2 N m is 0.5 % of the
# roll/pitch torque one rotor gives at its arm (20 N x 0.3 m / 3).
WEIGHTED_SLACK = 1e-2


@pytest.mark.parametrize("failed", [(0,), (2,)], ids=["rotor1-failed", "rotor3-failed"])
def test_failure_priorities_against_the_conic_oracle(model: mujoco.MjModel,
                                                     failed: tuple[int, ...],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """With a rotor failed, saturated demands at random attitudes: the answer lifts at least
    L along up and meets the roll/pitch torque where it is attainable above that floor (to
    1e-6 N m), else misses it by at most the least possible (Clarabel) plus WEIGHTED_SLACK;
    ``unmet`` names the first part of the demand not met: roll_pitch where the oracle says it
    is out of reach by a clear margin, force or yaw (whichever the residual shows first)
    where it is attainable."""
    from tiltquad.allocation import priority

    # The strict priorities (b') / (c'); the trade (d') is tests/test_faults.py's.
    monkeypatch.setattr(priority, "TRADE_WEIGHT", priority.ROLL_PITCH_WEIGHT)
    rng = np.random.default_rng(71 + sum(failed))
    allocator = Allocator(model, lift_floor=1.15 * WEIGHT)
    counts = {"roll_pitch": 0, "force": 0, "yaw": 0, "lift": 0}
    for _ in range(60):
        up = random_up(rng)
        wrench = np.concatenate([up * WEIGHT * rng.uniform(0.9, 1.6) + rng.normal(size=3) * 15,
                                 rng.normal(size=3) * 0.6])
        answer = allocator.allocate(wrench, failed=set(failed), up=up)
        assert_within_limits(allocator, answer)
        if answer.feasible:
            assert answer.unmet == ""
            continue
        floor, rp_error = roll_pitch_oracle(allocator, wrench, failed, up)
        assert float(up @ answer.achieved[:3]) >= floor - 1e-6
        err = float(np.linalg.norm(answer.residual[3:5]))
        assert rp_error - 1e-6 <= err <= rp_error + WEIGHTED_SLACK, (err, rp_error)
        if rp_error <= 1e-9:
            assert err <= 1e-6
        counts[answer.unmet] += 1
        if rp_error > 10 * WEIGHTED_SLACK:
            assert answer.unmet in ("roll_pitch", "lift"), answer.unmet
        elif rp_error <= 1e-9:
            tol = allocator.tolerance
            expected = "force" if np.abs(answer.residual[:3]).max() > tol else "yaw"
            assert answer.unmet == expected
    print(f"\nfailed={failed}: {counts}")
    # Both kinds of saturation took part.
    assert counts["roll_pitch"] >= 5 and counts["force"] + counts["yaw"] >= 5, counts


@pytest.mark.parametrize("up, match", [([0, 0], "3 numbers"), ("abc", "3 numbers"),
                                       ([0, 0, 0], "nonzero"), ([0, math.nan, 1], "finite"),
                                       ([0, 0, math.inf], "finite")])
def test_bad_up_raises(floored: Allocator, allocator: Allocator, up: object,
                       match: str) -> None:
    for alloc in (floored, allocator):  # checked whether or not there is a floor
        with pytest.raises(ValueError, match=match):
            alloc.allocate([0, 0, 28, 0, 0, 0], up=up)


@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan, "30", True])
def test_bad_lift_floor_raises_naming_the_value(model: mujoco.MjModel, value: object) -> None:
    with pytest.raises(ValueError, match="lift_floor"):
        Allocator(model, lift_floor=value)


class _UpRecorder:
    """An allocator wrapper recording the ``up`` that simulate passes, and the plant's own
    body up axis (R^T e_z from its quaternion) at that moment."""

    def __init__(self, allocator: Allocator, plant: object) -> None:
        self.allocator, self.plant = allocator, plant
        self.lift_floor = allocator.lift_floor
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []
        self.answers: list[Allocation] = []

    def allocate(self, wrench, previous=None, failed=None, *, up=None) -> Allocation:
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, self.plant.quat)
        self.pairs.append((np.array(up), rot.reshape(3, 3).T @ [0.0, 0.0, 1.0]))
        answer = self.allocator.allocate(wrench, previous, failed, up=up)
        self.answers.append(answer)
        return answer


def test_simulate_passes_the_up_axis_and_the_floor_shows_in_the_log(
        model: mujoco.MjModel) -> None:
    """With a lift floor, simulate gives every call the world's up axis in the body frame
    (R_E2B(eta) e_z = R^T e_z of the MuJoCo quaternion); with rotor 1 failing at 0.3 s in the
    paper flight the floor is active in saturated answers and named in the log's events."""
    from tiltquad.control import make_controller
    from tiltquad.faults import FaultSchedule, RotorFailure
    from tiltquad.plants import MujocoPlant
    from tiltquad.sim import simulate

    plant = MujocoPlant()
    # The intact vehicle's order (the failure priorities want the governor in flight).
    recorder = _UpRecorder(Allocator(plant.model, lift_floor=1.15 * WEIGHT,
                                     failure_priority=False), plant)
    log = simulate(plant, make_controller("aftnc", plant.params, dt=plant.dt), 1.0,
                   allocator=recorder, plant_name="mujoco",
                   faults=FaultSchedule.of(RotorFailure(1, 0.3)))
    assert log.status == "completed"
    ups = np.array([p[0] for p in recorder.pairs])
    np.testing.assert_allclose(ups, np.array([p[1] for p in recorder.pairs]), atol=1e-9)
    # The first call (independent: no previous answer) is saturated with the floor binding by
    # a clear margin (the allocator's last QP without the row would lift FLOOR_CLEAR below
    # L: 0.13 N here), so its label, and the saturation event it opens, name the floor.
    first = recorder.answers[0]
    floor, _, _, free_lift = lift_floor_oracle(recorder.allocator, np.array(first.demanded),
                                               (), ups[0] / np.linalg.norm(ups[0]))
    assert not first.feasible and free_lift < floor - FLOOR_CLEAR, (free_lift, floor)
    assert "lift_floor" in first.active
    assert any("lift_floor" in text for _, _, text in log.events)
    # After the failure the floor binds again, in many saturated answers (15 here).
    assert sum("lift_floor" in a.active for a in recorder.answers[300:]) >= 5
