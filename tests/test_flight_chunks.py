"""The compiled flight chunks (`tiltquad._flight`): a flight with them is the flight without
them, to the bit, on every path a chunk hands back to Python."""

import mujoco
import numpy as np
import pytest

from tiltquad import _flight
from tiltquad import _plant_kernels as kern
from tiltquad.allocation import Allocator
from tiltquad.control import SixDofController, make_controller
from tiltquad.faults import FaultSchedule, Gust, RotorFailure
from tiltquad.model import load_model, vehicle_params
from tiltquad.mujoco_plant import MujocoPlant
from tiltquad.plants import PaperPlant
from tiltquad.sim import simulate
from tiltquad.state import Wrench
from tiltquad.trajectories import PAPER_REFERENCE, Constant, Cosine, Reference


@pytest.fixture
def chunk_calls(monkeypatch):
    """Every fly_chunk call of the test: (k0, kend, reason, k stopped at)."""
    calls = []
    inner = _flight.fly_chunk

    def spy(k0, kend, *args):
        value = inner(k0, kend, *args)
        info = args[-1]
        calls.append((k0, kend, int(info[0]), int(info[1])))
        return value

    monkeypatch.setattr(_flight, "fly_chunk", spy)
    return calls


def _flights(name="aftnc", duration=2.0, *, scene=False, reference=PAPER_REFERENCE,
             faults=None, log_window=None, **plant_args):
    """The same flight with chunks and without; returns both logs and the progress calls."""
    out = []
    for compiled in (True, False):
        plant = MujocoPlant(scene=scene, **plant_args)
        steps = []
        log = simulate(plant, make_controller(name, plant.params), duration,
                       allocator=Allocator(plant.model), plant_name="mujoco", reference=reference,
                       faults=faults, log_window=log_window, progress=steps.append,
                       compiled=compiled)
        out.append((log, steps))
    return out


def _assert_same(a, b):
    for key, value in vars(a).items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, getattr(b, key), err_msg=key)
    assert (a.status, a.message, a.events, a.stats) == (b.status, b.message, b.events, b.stats)


def test_the_compiled_mj_step_is_mujocos():
    plant = MujocoPlant()
    plant.reset()
    assert _flight.mj_step_address() is not None
    assert _flight.check_step(plant.model, plant.data)


@pytest.mark.parametrize("name", ["aftnc", "anc"])
def test_chunks_fly_the_python_flight(name, chunk_calls):
    (a, pa), (b, pb) = _flights(name, duration=2.5)
    _assert_same(a, b)
    assert a.status == "completed" and pa == pb == [1000, 2000]
    done = sum(stop - k0 for k0, _, _, stop in chunk_calls)
    if name == "anc":  # never saturated: the chunks flew every step but the last
        assert a.stats["saturated_steps"] == 0 and done == a.t.size - 1
        return
    # AFTNC's saturated start went to the QPs in Python, and so did every demand the
    # pseudo-inverse could not take (a chunk stopping at RECORDED); the chunks flew every
    # other step but the P excitation samples (every 100th) and the last.
    recorded = sum(reason == _flight.RECORDED for _, _, reason, _ in chunk_calls)
    assert 0 < a.stats["saturated_steps"] < 2000 and recorded > 0
    python_steps = a.t.size - done
    assert python_steps <= a.stats["saturated_steps"] + recorded + a.t.size // 100 + 1


@pytest.mark.parametrize("name", ["aftnc", "anc"])
def test_chunks_fly_the_python_flight_on_the_paper_plant(name, chunk_calls):
    params = vehicle_params(load_model())
    logs = [simulate(PaperPlant(params), make_controller(name, params), 1.5, log_window=0.4,
                     compiled=compiled) for compiled in (True, False)]
    _assert_same(*logs)
    assert logs[0].status == "completed"
    done = sum(stop - k0 for k0, _, _, stop in chunk_calls)
    # Every step but the last, the ring wraps (every 400) and, for AFTNC, the P samples.
    assert done == 1500 - 3 - (15 - 3 if name == "aftnc" else 0)


def test_chunks_keep_faults_and_the_ring_buffer(chunk_calls):
    faults = FaultSchedule((Gust(t0=1.8, t1=2.1, force=(3.0, 0.0, -2.0)),
                            RotorFailure(t=2.6, rotor=2)))
    (a, pa), (b, pb) = _flights("anc", duration=3.0, faults=faults, log_window=0.7)
    _assert_same(a, b)
    assert pa == pb and a.t.size == 700
    # No chunk runs across a fault step or a ring wrap, nor after the rotor failed.
    steps = {int(round(t / 1e-3)) for t in (1.8, 2.1, 2.6)} | {700, 1400, 2100, 2800}
    for k0, kend, _, stop in chunk_calls:
        assert kend <= 2600 and not any(k0 <= s < stop for s in steps)


def test_chunks_hand_over_near_the_floor(chunk_calls):
    """Descending onto the floor: the chunk stops where contact detection must come on
    (IN_PLANT), Python flies the contact steps and reports the floor."""
    down = Reference(Cosine(amplitude=(0, 0, 0)),
                     Constant((0.0, 0.0, -1.7)))
    (a, _), (b, _) = _flights("anc", duration=4.0, scene=True, reference=down)
    _assert_same(a, b)
    assert a.status == "floor"
    assert any(reason == _flight.IN_PLANT for _, _, reason, _ in chunk_calls)


def test_chunks_report_a_singularity_as_python_does(chunk_calls):
    steep = Reference(Cosine(amplitude=(0, 0, 0), offset=(0.0, 2.5, 0.0)),
                      Constant((0.0, 0.0, 0.0)))
    (a, _), (b, _) = _flights("anc", duration=3.0, reference=steep)
    _assert_same(a, b)
    assert a.status == "singularity"
    assert chunk_calls[-1][2] == _flight.RECORDED


def test_chunks_report_a_physics_failure_as_python_does(chunk_calls):
    """A physics step that fails inside a chunk (PLANT_FAILED) ends the flight 'diverged'
    with the plant's own message, as a step in Python does. The failure is made by hand:
    in strict mode the plant fails on any warning beyond its count at reset, and the
    progress call at step 1000 lowers that count."""
    out = []
    for compiled in (True, False):
        plant = MujocoPlant(strict=True)

        def tamper(k, plant=plant):
            plant._work[kern.WARNINGS] -= 1

        log = simulate(plant, make_controller("anc", plant.params), 2.0,
                       allocator=Allocator(plant.model), plant_name="mujoco",
                       progress=tamper, compiled=compiled)
        out.append(log)
    _assert_same(*out)
    assert out[0].status == "diverged" and "MuJoCo" in out[0].message
    assert out[0].t[-1] == 1.0
    assert chunk_calls[-1][2:] == (_flight.PLANT_FAILED, 1000)


def test_flights_the_chunks_cannot_fly_run_in_python(chunk_calls, monkeypatch):
    """A reference of another kind, a controller whose update() is overridden, a MuJoCo
    callback: no chunk, the same flight as in Python."""

    class Hover:
        def __call__(self, t):
            return Constant((0.0, 0.0, 0.0))(t)

    (a, _), (b, _) = _flights("anc", duration=0.3, reference=Reference(Hover(), Hover()))
    _assert_same(a, b)
    assert chunk_calls == []

    class Nudged(SixDofController):
        def update(self, state, reference):
            out = super().update(state, reference)
            return out._replace(wrench=Wrench(out.wrench.force, out.wrench.torque + 0.01))

    plant = MujocoPlant()
    base = make_controller("anc", plant.params)
    nudged = Nudged("anc", base.rotational, base.translational)
    log = simulate(plant, nudged, 0.3, allocator=Allocator(plant.model), plant_name="mujoco")
    assert chunk_calls == [] and log.status == "completed"

    calls = []
    plant = MujocoPlant()
    mujoco.set_mjcb_control(lambda m, d: calls.append(1))
    try:
        simulate(plant, make_controller("anc", plant.params), 0.1,
                 allocator=Allocator(plant.model), plant_name="mujoco")
    finally:
        mujoco.set_mjcb_control(None)
    assert chunk_calls == [] and len(calls) >= 4 * 100  # RK4: four stages a step
