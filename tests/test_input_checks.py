"""Input checks at the public entry points: bad input raises a one-line error naming the
parameter and the bad value before any work starts (TypeError for a wrong type, ValueError for
a bad value); valid input is accepted and used as given."""

from __future__ import annotations

import math
import re

import mujoco
import numpy as np
import pytest

import tiltquad.plants.mujoco as mujoco_plant_module
from tiltquad.allocation import Allocator, check_trajectory
from tiltquad.control import make_controller
from tiltquad.model import MODEL_DIR, load_model, rotor_geometry, vehicle_params
from tiltquad.plants import MujocoPlant, PaperPlant

PARAMS = vehicle_params(load_model())  # from the compiled model, the one source of truth

NON_FINITE = [math.nan, math.inf, -math.inf]
WRONG_SHAPE = [[0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [[0.0, 0.0, 0.0]], 0.5]
NOT_REAL = [[1j, 0.0, 0.0], np.array([1.0, 0.0, 0.0], dtype=complex), ["a", "b", "c"],
            [True, False, True], [object(), 0.0, 0.0]]


@pytest.fixture()
def no_loading(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """MujocoPlant's load_model replaced by one that records the call and fails: a check
    that passes this fixture ran before any model was loaded."""
    calls: list[str] = []

    def load(*args, **kwargs):
        calls.append("load_model")
        raise AssertionError("load_model called before the input check")

    monkeypatch.setattr(mujoco_plant_module, "load_model", load)
    return calls


def one_line(err: pytest.ExceptionInfo) -> str:
    message = str(err.value)
    assert "\n" not in message
    return message


# ------------------------------------------------------------------------------------------
# xi0, eta0 of both plants


@pytest.mark.parametrize("name", ["xi0", "eta0"])
@pytest.mark.parametrize("bad", NON_FINITE)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_paper_plant_rejects_non_finite_initial_pose(name: str, bad: float, axis: int) -> None:
    value = [0.0, 0.0, 0.0]
    value[axis] = bad
    with pytest.raises(ValueError, match=f"^{name} must be finite, got \\[") as err:
        PaperPlant(PARAMS, **{name: value})
    assert repr(bad) in one_line(err)
    with pytest.raises(ValueError, match=f"^{name} must be finite, got \\[") as err:
        PaperPlant(PARAMS, **{name: np.array(value)})  # an array shown on one line too
    assert repr(bad) in one_line(err)


@pytest.mark.parametrize("name", ["xi0", "eta0"])
@pytest.mark.parametrize("bad", WRONG_SHAPE)
def test_paper_plant_rejects_initial_pose_of_wrong_shape(name: str, bad: object) -> None:
    shape = np.shape(bad)
    with pytest.raises(ValueError, match=f"^{name} must have shape \\(3,\\), got shape "
                                         f"{re.escape(str(shape))}") as err:
        PaperPlant(PARAMS, **{name: bad})
    one_line(err)


@pytest.mark.parametrize("name", ["xi0", "eta0"])
@pytest.mark.parametrize(
    "bad", NOT_REAL, ids=lambda v: type(v[0]).__name__ if isinstance(v, list) else repr(v))
def test_paper_plant_rejects_initial_pose_that_is_not_real(name: str, bad: object) -> None:
    with pytest.raises(TypeError, match=f"^{name} must be 3 real numbers, got ") as err:
        PaperPlant(PARAMS, **{name: bad})
    one_line(err)


def test_paper_plant_none_inside_initial_pose_is_not_finite() -> None:
    with pytest.raises(ValueError, match=r"^xi0 must be finite, got \[None, 0.0, 0.0\]$"):
        PaperPlant(PARAMS, xi0=[None, 0.0, 0.0])


def test_paper_plant_valid_initial_pose_is_copied_and_unchanged() -> None:
    xi0, eta0 = np.array([0.5, -0.3, 0.2]), [0.2, -0.1, 0.7]
    plant = PaperPlant(PARAMS, xi0=xi0, eta0=eta0)
    xi0[:] = 9.0  # the caller's array is not the plant's
    state = plant.reset()
    assert state.xi.tolist() == [0.5, -0.3, 0.2]
    assert state.eta.tolist() == [0.2, -0.1, 0.7]
    assert PaperPlant(PARAMS).reset().xi.tolist() == [0.0, 0.0, 0.0]
    # Integer input is accepted and converted.
    assert PaperPlant(PARAMS, xi0=[1, 2, 3]).state.xi.tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("name", ["xi0", "eta0"])
@pytest.mark.parametrize("bad", NON_FINITE)
def test_mujoco_plant_rejects_non_finite_initial_pose_before_loading(
    name: str, bad: float, no_loading: list[str]
) -> None:
    with pytest.raises(ValueError, match=f"^{name} must be finite, got \\[") as err:
        MujocoPlant(**{name: [0.0, bad, 0.0]})
    assert repr(bad) in one_line(err)
    assert no_loading == []


@pytest.mark.parametrize("name", ["xi0", "eta0"])
def test_mujoco_plant_rejects_initial_pose_of_wrong_shape_or_type(
    name: str, no_loading: list[str]
) -> None:
    with pytest.raises(ValueError, match=f"^{name} must have shape \\(3,\\), got shape \\(2,\\)"):
        MujocoPlant(**{name: [0.0, 0.0]})
    # reshape(3) used to accept (1, 3) and (3, 1): the shape is (3,) now, as documented.
    with pytest.raises(ValueError, match=f"^{name} must have shape \\(3,\\), got shape \\(3, 1\\): "
                                         r"\[\[0.0\], \[0.0\], \[0.0\]\]$") as err:
        MujocoPlant(**{name: np.zeros((3, 1))})
    one_line(err)
    with pytest.raises(TypeError, match=f"^{name} must be 3 real numbers, got \\[1j, 0, 0\\]"):
        MujocoPlant(**{name: [1j, 0, 0]})
    assert no_loading == []


def test_mujoco_plant_rejects_bad_initial_pose_with_a_model_passed_in(
    model: mujoco.MjModel,
) -> None:
    inertia = model.body_inertia.copy()
    with pytest.raises(ValueError, match="^eta0 must be finite"):
        MujocoPlant(model, eta0=[0.0, math.inf, 0.0])
    np.testing.assert_array_equal(model.body_inertia, inertia)  # the model is untouched


def test_mujoco_plant_valid_initial_pose_unchanged(model: mujoco.MjModel) -> None:
    xi0 = np.array([0.5, -0.3, 0.2])
    plant = MujocoPlant(xi0=xi0, eta0=[0.2, -0.1, 0.7])
    xi0[:] = 9.0
    state = plant.reset()
    assert state.xi.tolist() == [0.5, -0.3, 0.2]
    np.testing.assert_allclose(state.eta, [0.2, -0.1, 0.7], atol=1e-14)


# ------------------------------------------------------------------------------------------
# A path where a compiled model is needed


@pytest.mark.parametrize("path", ["models/scene.xml", MODEL_DIR / "tiltquad.xml"])
def test_mujoco_plant_rejects_a_path_for_model(path: object, no_loading: list[str]) -> None:
    with pytest.raises(TypeError, match="^model must be a mujoco.MjModel or None, got "
                                        f"{type(path).__name__} ") as err:
        MujocoPlant(model=path)
    message = one_line(err)
    assert repr(path) in message
    assert "tiltquad.model.load_model(path)" in message
    assert no_loading == []


@pytest.mark.parametrize("path", ["models/tiltquad.xml", MODEL_DIR / "tiltquad.xml", None])
def test_allocator_rejects_a_path_for_the_model(path: object) -> None:
    with pytest.raises(TypeError, match="^model_or_geometry must be a mujoco.MjModel or a "
                                        f"RotorGeometry, got {type(path).__name__} ") as err:
        Allocator(path)
    message = one_line(err)
    assert repr(path) in message
    assert "tiltquad.model.load_model(path)" in message


def test_allocator_still_takes_a_model_or_a_geometry(model: mujoco.MjModel,
                                                     allocator: Allocator) -> None:
    # The same wrench map (entries of order 1 and the 0.2 m arm; recomputed: to round-off).
    from_geometry = Allocator(rotor_geometry(model))
    np.testing.assert_allclose(from_geometry.wrench_matrix, allocator.wrench_matrix, rtol=0,
                               atol=1e-12)


# ------------------------------------------------------------------------------------------
# make_controller


@pytest.mark.parametrize("params", [None, {"mass": 2.878}, 2.878])
def test_make_controller_rejects_params_that_are_not_vehicle_params(params: object) -> None:
    with pytest.raises(TypeError, match=f"^params must be a VehicleParams .*got {params!r}$"):
        make_controller("aftnc", params)


@pytest.mark.parametrize("seed", [-1, np.int64(-3)])
@pytest.mark.parametrize("name", ["aftnc", "anc"])
def test_make_controller_rejects_a_negative_seed(name: str, seed: int) -> None:
    message = f"^seed must be an integer >= 0, got {re.escape(repr(seed))}$"
    with pytest.raises(ValueError, match=message):
        make_controller(name, PARAMS, seed=seed)


@pytest.mark.parametrize("seed", [1.5, 2.0, True, "3", None])
def test_make_controller_rejects_a_seed_that_is_not_an_integer(seed: object) -> None:
    message = f"^seed must be an integer >= 0, got {re.escape(repr(seed))}$"
    with pytest.raises(TypeError, match=message):
        make_controller("aftnc", PARAMS, seed=seed)


def test_make_controller_unknown_name_still_value_error() -> None:
    with pytest.raises(ValueError, match="^unknown controller 'nn'; choose one of aftnc, anc$"):
        make_controller("nn", None)


def test_make_controller_numpy_seed_same_as_python_seed() -> None:
    a = make_controller("aftnc", PARAMS, seed=np.int64(3))
    b = make_controller("aftnc", PARAMS, seed=3)
    c = make_controller("aftnc", PARAMS, seed=0)
    for sub in ("rotational", "translational"):
        centres = [[n.centres for n in getattr(ctrl, sub).bank.networks]
                   if sub == "rotational" else [getattr(ctrl, sub).net.centres]
                   for ctrl in (a, b, c)]
        for x, y, z in zip(*centres):
            np.testing.assert_array_equal(x, y)
            assert not np.array_equal(x, z)


# ------------------------------------------------------------------------------------------
# Complex wrenches


WRENCH = [1.0, -0.5, 30.0, 0.1, -0.05, 0.02]


@pytest.mark.parametrize("make", [
    lambda w: np.array(w, dtype=complex),
    lambda w: np.array(w) + 1e-3j,
    lambda w: [complex(v) for v in w],
    lambda w: [np.complex128(v) for v in w],
    lambda w: [*w[:5], 1j],
], ids=["complex ndarray", "nonzero imaginary", "python complex", "numpy complex", "one"])
def test_allocate_rejects_a_complex_wrench(allocator: Allocator, make) -> None:
    wrench = make(WRENCH)
    with pytest.raises(TypeError, match=r"^wrench must be real \(N, N m\), got complex \[") as e:
        allocator.allocate(wrench)
    one_line(e)


def test_allocate_real_input_unchanged(allocator: Allocator) -> None:
    """A list, a tuple or numpy scalars: the same demand, bit for bit (a copy), and the same
    commands (recomputed: to round-off, 1e-12 rad and rad/s)."""
    a = allocator.allocate(np.array(WRENCH))
    for same in (WRENCH, tuple(WRENCH), [np.float64(v) for v in WRENCH]):
        b = allocator.allocate(same)
        assert b.demanded.dtype == np.float64
        np.testing.assert_array_equal(b.demanded, a.demanded)
        for name in ("servo", "push", "rotor_speed"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-12,
                                       atol=1e-12, err_msg=name)
    with pytest.raises(ValueError, match=r"^wrench component 2 \(.*\) is nan: not finite$"):
        allocator.allocate([0.0, 0.0, math.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"^wrench must have shape \(6,\)"):
        allocator.allocate([0.0] * 5)


def test_check_trajectory_rejects_complex_input(allocator: Allocator) -> None:
    times, wrenches = np.array([0.0, 1e-3]), np.array([WRENCH, WRENCH])
    with pytest.raises(TypeError, match=r"^wrenches must be real, got a complex128 array of "
                                        r"shape \(2, 6\)$"):
        check_trajectory(allocator, times, wrenches.astype(complex))
    with pytest.raises(TypeError, match=r"^times must be real, got a complex128 array"):
        check_trajectory(allocator, times + 0j, wrenches)
    assert check_trajectory(allocator, times, wrenches).feasible.all()


@pytest.mark.parametrize("field", ["servo", "push", "rotor_speed"])
@pytest.mark.parametrize("make", [np.array, list], ids=["ndarray", "list"])
def test_actuator_command_rejects_complex_values(field: str, make) -> None:
    """np.array(x, dtype=float) would drop the imaginary part: refused, naming the field."""
    from tiltquad.plants import ActuatorCommand

    values = {"servo": [0.1, 0, 0, 0], "push": [0.0] * 4, "rotor_speed": [500.0] * 4}
    values[field] = make([values[field][0] + 1j] + list(values[field][1:]))
    with pytest.raises(ValueError, match=rf"ActuatorCommand\.{field} must be real"):
        ActuatorCommand(**values)
