"""Property-based tests (hypothesis, bounded examples): the allocator gives finite in-limit
commands for any finite wrench (also with the lift floor, for any up axis); quaternion <-> Euler
round trips away from the singularity; no non-finite command reaches MuJoCo's ``data.ctrl``; the
fault syntax round-trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltquad import frames
from tiltquad.allocation import Allocator
from tiltquad.faults import (
    Gust,
    RotorFailure,
    StuckJoint,
    parse_gust,
    parse_rotor_failure,
    parse_stuck_joint,
)
from tiltquad.model import load_model
from tiltquad.plants import ActuatorCommand, MujocoPlant
from tiltquad.sim import SINGULARITY_MARGIN

FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
#: Round-off allowance on the limits (N, rad, rad/s).
LIMIT_TOL = 1e-9


# Fresh allocators and plant per test (function scope): no solver state is carried from one
# test to another. The examples of one test share them; every assertion here is a per-answer
# invariant (finite, within limits; nothing reaches data.ctrl), which holds whatever the
# solver history.


@pytest.fixture()
def allocator() -> Allocator:
    return Allocator(load_model())


forces = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
torques = st.floats(min_value=-1e2, max_value=1e2, allow_nan=False)
wrenches = st.tuples(forces, forces, forces, torques, torques, torques)
failures = st.sampled_from([None, (), (0,), (1,), (2,), (3,), (0, 2)])


def assert_in_limits(allocator: Allocator, answer) -> None:
    half_pi = math.pi / 2
    for name in ("servo", "push", "thrust", "rotor_speed", "residual", "achieved"):
        assert np.all(np.isfinite(getattr(answer, name))), name
    assert np.all(np.abs(answer.servo) <= half_pi + LIMIT_TOL)
    assert np.all(np.abs(answer.push) <= half_pi + LIMIT_TOL)
    assert np.all(answer.thrust >= 0.0)
    assert np.all(answer.thrust <= allocator.thrust_max + LIMIT_TOL)
    omega_max = allocator.geometry.omega_max
    assert np.all(answer.rotor_speed >= 0.0)
    assert np.all(answer.rotor_speed <= omega_max * (1 + 1e-12) + LIMIT_TOL)
    assert np.isfinite(answer.margin)


@FAST
@given(wrench=wrenches, failed=failures)
def test_any_finite_wrench_gives_finite_commands_within_limits(allocator, wrench, failed):
    answer = allocator.allocate(np.array(wrench), failed=failed)
    assert_in_limits(allocator, answer)
    if failed:
        assert np.all(answer.thrust[list(failed)] == 0.0)


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sequence=st.lists(wrenches, min_size=2, max_size=6), failed=failures)
def test_chained_allocations_stay_within_limits(allocator, sequence, failed):
    previous = None
    for wrench in sequence:  # the previous answer's angles are held where undefined
        previous = allocator.allocate(np.array(wrench), previous, failed)
        assert_in_limits(allocator, previous)


@pytest.fixture()
def floored() -> Allocator:
    return Allocator(load_model(), lift_floor=32.5)  # about 1.15 m g


# Any nonzero direction (up is normalised), including upside down and tiny or huge norms.
ups = st.tuples(*[st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)] * 3).filter(
    lambda v: 1e-6 < math.hypot(*v))


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sequence=st.lists(st.tuples(wrenches, ups), min_size=1, max_size=4), failed=failures)
def test_lift_floor_gives_finite_commands_within_limits(floored, sequence, failed):
    previous = None
    for wrench, up in sequence:
        previous = floored.allocate(np.array(wrench), previous, failed, up=up)
        assert_in_limits(floored, previous)
        if failed:
            assert np.all(previous.thrust[list(failed)] == 0.0)


angle = st.floats(min_value=-math.pi + 1e-6, max_value=math.pi - 1e-6)
pitch = st.floats(min_value=-(math.pi / 2 - SINGULARITY_MARGIN),
                  max_value=math.pi / 2 - SINGULARITY_MARGIN)


@settings(max_examples=300, deadline=None)
@given(phi=angle, theta=pitch, psi=angle)
def test_euler_quaternion_euler_round_trip(phi, theta, psi):
    eta = np.array([phi, theta, psi])
    q = frames.euler_to_quat(eta)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12) and q[0] >= 0
    np.testing.assert_allclose(frames.quat_to_euler(q), eta, atol=1e-9)
    # The quaternion need not be normalised.
    np.testing.assert_allclose(frames.quat_to_euler(3.7 * q), eta, atol=1e-9)
    # Same rotation as the rotation matrix of eq. (1): R_E2B^T = Rz Ry Rx.
    np.testing.assert_allclose(frames.quat_to_rot(q), frames.rot_e2b(eta).T, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(q=st.tuples(*[st.floats(min_value=-1.0, max_value=1.0)] * 4))
def test_quaternion_euler_quaternion_round_trip(q):
    q = np.array(q)
    norm = np.linalg.norm(q)
    if norm < 1e-3:
        return
    q = q / norm
    eta = frames.quat_to_euler(q)
    if abs(eta[1]) > math.pi / 2 - SINGULARITY_MARGIN:
        return  # the singularity: roll and yaw are not separable there
    back = frames.euler_to_quat(eta)
    # q and -q are one rotation (the sign convention w >= 0 is ambiguous at w = 0).
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9
    np.testing.assert_allclose(frames.quat_to_rot(back), frames.quat_to_rot(q), atol=1e-9)


@pytest.fixture()
def plant() -> MujocoPlant:
    return MujocoPlant()


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(values=st.lists(st.floats(min_value=-2.0, max_value=2.0), min_size=12, max_size=12),
       bad=st.integers(min_value=0, max_value=11),
       poison=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_no_non_finite_value_reaches_data_ctrl(plant, values, bad, poison):
    values = np.abs(np.array(values))
    values[bad] = poison
    servo, push, speed = values[:4], values[4:8], 600.0 * values[8:]
    before = plant.data.ctrl.copy()
    with pytest.raises(ValueError, match="finite"):
        ActuatorCommand(servo, push, speed)
    command = plant.hover_command()  # a valid command, then poisoned past its own check
    object.__setattr__(command, ("servo", "push", "rotor_speed")[bad // 4],
                       (servo, push, speed)[bad // 4])
    with pytest.raises(ValueError, match="finite"):
        plant.step(command)
    np.testing.assert_array_equal(plant.data.ctrl, before)


times = st.floats(min_value=0.0, max_value=1e4, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(rotor=st.integers(min_value=1, max_value=4), t=times,
       joint=st.sampled_from([f"{k}{i}" for k in ("servo", "push") for i in range(1, 5)]),
       force=st.tuples(*[st.floats(min_value=-1e3, max_value=1e3)] * 3),
       span=st.tuples(times, st.floats(min_value=1e-3, max_value=1e3)))
def test_fault_syntax_round_trips(rotor, t, joint, force, span):
    assert parse_rotor_failure(f"{rotor}@{t!r}") == RotorFailure(rotor, t)
    assert parse_stuck_joint(f"{joint}@{t!r}") == StuckJoint(joint, t)
    t0, dur = span
    gust = Gust(force, t0, t0 + dur)
    text = f"{force[0]!r},{force[1]!r},{force[2]!r}@{gust.t0!r}-{gust.t1!r}"
    assert parse_gust(text) == gust
