"""Layer 1 as compiled callers see it (`Allocator.fast_path`, `tiltquad.allocation.pinv`):
the `FastPath` holds the allocator's own numbers, the kernel's commands reproduce the demand
and are `allocate`'s, rotor sets without full rank have no fast path, and a failed rotor is
zero in it."""

from __future__ import annotations

import itertools
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from numba import njit

from tiltquad.allocation import Allocator, FastPath
from tiltquad.allocation import pinv as P
from tiltquad.model import thrust_vectors_from_angles, vehicle_params

ANGLE_FIELDS = ("thrust", "rotor_speed", "servo", "push")


def hover(model: mujoco.MjModel) -> np.ndarray:
    params = vehicle_params(model)
    return np.concatenate([-params.mass * params.gravity, np.zeros(3)])


def run_kernel(fp: FastPath, w: np.ndarray, hold_servo: np.ndarray | None = None,
               hold_push: np.ndarray | None = None, previous: np.ndarray | None = None
               ) -> tuple[int, float, np.ndarray, np.ndarray]:
    """One kernel call from Python: (code, value, big, cmd)."""
    n = fp.n_f // 3
    zeros = np.zeros(n)
    big, cmd = np.empty(fp.matrix.shape[0]), np.empty(4 * n)
    code, value = P.alloc_pinv(
        w, fp, zeros if hold_servo is None else hold_servo,
        zeros if hold_push is None else hold_push, zeros if previous is None else previous,
        previous is not None, big, cmd)
    return code, value, big, cmd


def wrench_of_commands(allocator: Allocator, cmd: np.ndarray) -> np.ndarray:
    """A f of the commands [thrust; speed; servo; push], f from the gimbals' kinematics."""
    n = allocator.n_rotors
    f = thrust_vectors_from_angles(allocator.geometry, cmd[2 * n:3 * n], cmd[3 * n:], cmd[:n])
    return allocator.wrench_matrix @ f.ravel()


def tilt_slacks(allocator: Allocator, i: int, f: np.ndarray) -> list[float]:
    """Rotor i's signed distances (N) to its servo hi, lo and push hi, lo half-spaces."""
    (a_lo, a_hi), (b_lo, b_hi) = allocator.servo_limits[i], allocator.push_limits[i]
    x, y, z = f
    return [y * np.cos(a_hi) + z * np.sin(a_hi), -y * np.cos(a_lo) - z * np.sin(a_lo),
            -x * np.cos(b_hi) + z * np.sin(b_hi), x * np.cos(b_lo) - z * np.sin(b_lo)]


def test_fast_path_holds_the_allocators_numbers(model: mujoco.MjModel,
                                                 allocator: Allocator) -> None:
    fp = allocator.fast_path()
    n = allocator.n_rotors
    assert isinstance(fp, FastPath) and allocator.fast_path(()) is fp  # cached, shared
    assert fp.n_f == 3 * n
    assert fp.hold_thrust == allocator.hold_thrust and fp.thrust_min == allocator.thrust_min
    assert fp.inv_kf == pytest.approx(1.0 / allocator.kf, rel=1e-15)
    assert fp.demand_cap == pytest.approx(1e3 * allocator.thrust_max.sum(), rel=1e-15)
    assert fp.step_check and fp.accept_angle == pytest.approx(0.05) and fp.accept_thrust == np.inf
    assert not (fp.matrix.flags.writeable or fp.rotors.flags.writeable)
    expected_rotors = np.column_stack([3 * np.arange(n), allocator.thrust_max,
                                       allocator.servo_limits, allocator.push_limits])
    np.testing.assert_allclose(fp.rotors, expected_rotors, rtol=1e-15)

    # [f; A f; A f - w; tilt slacks / T_max] = M w against a dense pseudo-inverse.
    a = allocator.wrench_matrix
    a_pinv = np.linalg.pinv(a)
    rng = np.random.default_rng(11)
    for w in hover(model) + rng.normal(size=(20, 6)) * [5, 5, 5, 1, 1, 1]:
        scale = np.abs(w).max()
        big = fp.matrix @ w
        f = a_pinv @ w
        np.testing.assert_allclose(big[:3 * n], f, atol=1e-12 * scale)
        np.testing.assert_allclose(big[3 * n:3 * n + 6], w, atol=1e-12 * scale)
        np.testing.assert_allclose(big[3 * n + 6:3 * n + 12], 0.0, atol=1e-12 * scale)
        slacks = [s / allocator.thrust_max[i] for i in range(n)
                  for s in tilt_slacks(allocator, i, f[3 * i:3 * i + 3])]
        np.testing.assert_allclose(big[3 * n + 12:], slacks, atol=1e-12 * scale)

    # The step check follows the continuity and rate settings.
    plain = Allocator(model, continuity=0.0).fast_path()
    assert not plain.step_check and plain.accept_angle == np.inf
    rated = Allocator(model, continuity=0.0, servo_rate=10.0, thrust_rate=600.0, dt=2e-3)
    fr = rated.fast_path()
    assert fr.step_check
    assert fr.accept_angle == pytest.approx(10.0 * 2e-3, rel=1e-8)
    assert fr.accept_thrust == pytest.approx(600.0 * 2e-3, rel=1e-8)


def test_kernel_commands_meet_random_feasible_demands(model: mujoco.MjModel,
                                                      allocator: Allocator) -> None:
    """Commands of an accepted call reproduce the demand, are `allocate`'s, and
    `answer_from_fast_path` gives `allocate`'s answer."""
    fp = allocator.fast_path()
    rng = np.random.default_rng(12)
    accepted = 0
    for w in hover(model) + rng.normal(size=(200, 6)) * [5, 5, 5, 1, 1, 1]:
        code, margin, big, cmd = run_kernel(fp, w)
        reference = allocator.allocate(w)
        if code != P.ACCEPTED:
            assert code == P.LIMIT_BROKEN and margin > 0 and reference.stage == "qp"
            continue
        accepted += 1
        tol = 1e-9 * np.abs(w).max()
        np.testing.assert_allclose(wrench_of_commands(allocator, cmd), w, rtol=0, atol=tol)
        assert reference.stage == "pinv"
        n = allocator.n_rotors
        for k, name in enumerate(ANGLE_FIELDS):
            np.testing.assert_allclose(cmd[k * n:(k + 1) * n], getattr(reference, name),
                                       rtol=1e-9, atol=1e-12)
        assert margin == pytest.approx(reference.margin, abs=1e-9)
        answer = allocator.answer_from_fast_path(None, margin, w.copy(), big, cmd)
        assert answer.feasible and answer.stage == "pinv" and answer.active == ()
        np.testing.assert_allclose(answer.f, reference.f, rtol=0, atol=tol)
        np.testing.assert_allclose(answer.residual, 0.0, atol=tol)
        assert not (answer.thrust.flags.writeable or answer.f.flags.writeable)
    assert accepted >= 150  # most of these demands are inside the limits


def test_a_compiled_caller_passes_the_fast_path(model: mujoco.MjModel,
                                                allocator: Allocator) -> None:
    @njit
    def caller(w, fp, zeros, big, cmd):
        return P.alloc_pinv(w, fp, zeros, zeros, zeros, False, big, cmd)

    fp = allocator.fast_path()
    w = hover(model) + np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.1])
    big, cmd = np.empty(fp.matrix.shape[0]), np.empty(16)
    code, margin = caller(w, fp, np.zeros(4), big, cmd)
    assert code == P.ACCEPTED
    np.testing.assert_allclose(wrench_of_commands(allocator, cmd), w, atol=1e-9 * 30)
    assert margin == pytest.approx(allocator.allocate(w).margin, abs=1e-9)


def test_the_other_codes(model: mujoco.MjModel, allocator: Allocator) -> None:
    fp = allocator.fast_path()
    w0 = hover(model)
    # Beyond the demand cap (or NaN): the QPs, with the demand scaled.
    for bad in (fp.demand_cap * 1.01, np.nan):
        w = w0.copy()
        w[4] = bad
        assert run_kernel(fp, w)[0] == P.DEMAND_CAPPED
    w = w0.copy()
    w[2] = 0.9 * fp.demand_cap
    assert allocator.allocate(w).stage == "qp"
    # A broken limit: 200 N up; its value is the thrust excess / T_max.
    code, value, _, _ = run_kernel(fp, np.array([0, 0, 200.0, 0, 0, 0]))
    assert code == P.LIMIT_BROKEN
    assert value == pytest.approx((200.0 / 4 - allocator.thrust_max[0]) / allocator.thrust_max[0],
                                  rel=1e-9)
    # Far from the previous answer: the QPs decide (the step check).
    previous = allocator.allocate(w0 + [3, 0, 0, 0, 0, 0])
    w = w0 + [-3, 0, 0, 0, 0.3, 0]
    code, _, _, _ = run_kernel(fp, w, previous.servo, previous.push, previous.thrust)
    assert code == P.STEP_TOO_FAR
    assert allocator.allocate(w, previous).stage == "qp"
    assert run_kernel(fp, w)[0] == P.ACCEPTED  # without a previous answer


def _same_answer(a, b) -> None:
    assert (a.stage, a.feasible, a.qp_step) == (b.stage, b.feasible, b.qp_step)
    for name in ANGLE_FIELDS + ("achieved", "residual"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-9)
    assert a.margin == pytest.approx(b.margin, rel=1e-9, abs=1e-12)


def test_allocate_takes_layer_1_made_by_its_caller(model: mujoco.MjModel) -> None:
    """The flight loop hands `allocate` the layer 1 it made (``layer1``): the answers are
    those `allocate` gives evaluating layer 1 itself, whatever the kernel's code (accepted,
    a broken limit, a step too far; two allocators: no shared solver history)."""
    w0 = hover(model)
    cases = [(w0 + [0.5, -0.3, 1.0, 0.01, 0.02, 0.0], None),  # accepted
             (np.array([0, 0, 200.0, 0, 0, 0]), None),  # a broken limit
             (w0 + [-3, 0, 0, 0, 0.3, 0], w0 + [3, 0, 0, 0, 0, 0])]  # a step too far
    codes = []
    for w, before in cases:
        own, told = Allocator(model), Allocator(model)
        previous = None if before is None else own.allocate(before)
        previous_told = None if before is None else told.allocate(before)
        fp = told.fast_path()
        hold = (None, None, None) if previous_told is None else (
            previous_told.servo, previous_told.push, previous_told.thrust)
        layer1 = run_kernel(fp, w, *hold)
        codes.append(layer1[0])
        _same_answer(told.allocate(w, previous_told, layer1=layer1), own.allocate(w, previous))
    assert codes == [P.ACCEPTED, P.LIMIT_BROKEN, P.STEP_TOO_FAR]
    # It is taken as given, not made again: a code of a broken limit sends an acceptable
    # demand to the QPs.
    w = cases[0][0]
    _, _, big, cmd = run_kernel(Allocator(model).fast_path(), w)
    answer = Allocator(model).allocate(w, layer1=(P.LIMIT_BROKEN, 0.0, big, cmd))
    assert answer.stage == "qp" and answer.feasible
    assert Allocator(model).allocate(w).stage == "pinv"


def test_thrust_along_the_arm_is_left_to_the_general_path(model: mujoco.MjModel) -> None:
    """With no tilt margin a pseudo-inverse answer can put a thrust along the arm (its servo
    angle undefined): the kernel hands it back and `allocate` holds the servo angle."""
    allocator = Allocator(model, tilt_margin=0.0, continuity=0.0)
    fp = allocator.fast_path()
    a = allocator.wrench_matrix
    # f = A^T y lies in the row space of A, so A^+ A f = f: rotor 0's (y, z) = (0, 1e-10 N),
    # off the arm by far less than hold_thrust (1e-9 N), and z >= T_min = 0 by far more than
    # round-off.
    rows = a.T[[1, 2]]
    particular = np.linalg.lstsq(rows, [0.0, 1e-10], rcond=None)[0]
    null = np.linalg.svd(rows)[2][2:]
    rng = np.random.default_rng(13)
    for _ in range(4000):
        f = a.T @ (rng.normal(size=4) @ null)
        f *= 6.0 / np.abs(f).max() * np.sign(f[0])
        if min(f[5], f[8], f[11]) > 0.5:  # the other rotors well inside their limits
            break
    else:
        pytest.fail("no such thrust vectors found")
    f += a.T @ particular
    w = a @ f
    previous = allocator.allocate([0.3, 0.2, 28.0, 0.0, 0.0, 0.0])
    code, _, _, _ = run_kernel(fp, w, previous.servo, previous.push)
    assert code == P.ANGLE_UNDEFINED
    answer = allocator.allocate(w, previous)
    assert answer.stage == "pinv" and answer.feasible
    assert answer.servo[0] == previous.servo[0]  # held
    assert answer.push[0] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(answer.f.ravel(), f, atol=1e-9)


def test_rotor_sets_without_full_rank_have_no_fast_path(allocator: Allocator) -> None:
    a = allocator.wrench_matrix
    n = allocator.n_rotors
    for count in range(n + 1):
        for failed in itertools.combinations(range(n), count):
            healthy = [i for i in range(n) if i not in failed]
            cols = [3 * i + k for i in healthy for k in range(3)]
            rank = np.linalg.matrix_rank(a[:, cols]) if cols else 0
            fp = allocator.fast_path(failed)
            assert (fp is not None) == (rank == 6), failed
    assert allocator.fast_path((0, 2)) is None  # two opposite rotors: rank 5
    with pytest.raises(ValueError, match="has no fast path"):
        allocator.answer_from_fast_path((0, 2), 0.0, np.zeros(6), np.zeros(40), np.zeros(16))
    with pytest.raises(ValueError, match="out of range"):
        allocator.fast_path((7,))


def test_a_failed_rotor_is_zero_in_its_fast_path(model: mujoco.MjModel) -> None:
    allocator = Allocator(model, continuity=0.0)
    fp = allocator.fast_path({2})
    assert fp is not None and allocator.fast_path() is not fp
    np.testing.assert_array_equal(fp.rotors[:, 0], [0, 3, 9])  # rotor 2 is left out
    np.testing.assert_array_equal(fp.matrix[6:9], 0.0)  # its f is 0 for any demand
    previous = allocator.allocate(hover(model) + [2, -1, 0, 0.1, 0, 0])
    rng = np.random.default_rng(14)
    accepted = 0
    for w in hover(model) + rng.normal(size=(100, 6)) * [3, 3, 3, 0.3, 0.3, 0.3]:
        code, margin, big, cmd = run_kernel(fp, w, previous.servo, previous.push)
        if code != P.ACCEPTED:
            continue
        accepted += 1
        assert cmd[2] == 0.0 and cmd[6] == 0.0  # thrust and speed
        assert cmd[10] == previous.servo[2] and cmd[14] == previous.push[2]  # held
        tol = 1e-9 * np.abs(w).max()
        np.testing.assert_allclose(wrench_of_commands(allocator, cmd), w, rtol=0, atol=tol)
        reference = allocator.allocate(w, previous, failed={2})
        answer = allocator.answer_from_fast_path({2}, margin, w.copy(), big, cmd)
        assert reference.stage == "pinv" and answer.failed == reference.failed == (2,)
        assert answer.active == reference.active == ("failed[2]",)
        for name in ANGLE_FIELDS + ("f",):
            np.testing.assert_allclose(getattr(answer, name), getattr(reference, name),
                                       rtol=1e-9, atol=1e-12)
    assert accepted >= 20


def test_answer_from_fast_path_checks_its_arrays(allocator: Allocator) -> None:
    fp = allocator.fast_path()
    rows = fp.matrix.shape[0]
    with pytest.raises(ValueError, match=r"big must be a float64 array of shape \(%d,\)" % rows):
        allocator.answer_from_fast_path(None, 0.1, np.zeros(6), np.zeros(rows - 1), np.zeros(16))
    with pytest.raises(ValueError, match="cmd must be a float64 array"):
        allocator.answer_from_fast_path(None, 0.1, np.zeros(6), np.zeros(rows), [0.0] * 16)


def test_the_kernel_loads_from_the_cache_in_a_new_process() -> None:
    """The kernel with a `FastPath` argument is cached: a second process loads it (numba
    recompiles kernels it cannot cache in every process, tens of seconds each)."""
    code = (
        "import numpy as np\n"
        "from tiltquad.allocation import Allocator\n"
        "from tiltquad.allocation import pinv\n"
        "from tiltquad.model import load_model\n"
        "fp = Allocator(load_model()).fast_path()\n"
        "z = np.zeros(4)\n"
        "pinv.alloc_pinv(np.array([0, 0, 28.0, 0, 0, 0]), fp, z, z, z, False,\n"
        "                np.empty(fp.matrix.shape[0]), np.empty(16))\n"
        "stats = pinv.alloc_pinv.stats\n"
        "print(len(stats.cache_hits), len(stats.cache_misses))\n"
    )
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True).stdout.split() for _ in range(2)]
    assert runs[1] == ["1", "0"], runs  # the second: one signature loaded, none compiled
