"""The flight loop with open seams (`tiltquad.sim`): any controller, any reference, noise and
faults, one compiled step whether it runs many steps a call or one."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltquad.allocation import Allocator
from tiltquad.control import make_controller
from tiltquad.faults import FaultSchedule, Gust, RotorFailure, SensorNoise
from tiltquad.frames import r1, rot_e2b
from tiltquad.model import load_model, vehicle_params
from tiltquad.plants import MujocoPlant, PaperPlant
from tiltquad.references import (
    Combined,
    Constant,
    Cosine,
    Figure8,
    ReferenceSample,
    RefSample,
    YawSpin,
)
from tiltquad.sim import hook_calls, simulate
from tiltquad.state import Wrench

PARAMS = vehicle_params(load_model())


class PD:
    """A user's controller: two decoupled PD loops (the vehicle is fully actuated)."""

    def __init__(self, params, dt=1e-3, kp=(6.0, 40.0), kd=(5.0, 10.0)):
        self.dt, self.params, self.kp, self.kd = dt, params, kp, kd
        self.resets = 0

    def reset(self):
        self.resets += 1

    def update(self, state, ref):
        m, inertia, g = self.params.mass, self.params.inertia, self.params.gravity
        pos, att = ref.position, ref.attitude
        acc = self.kp[0] * (pos.pos - state.xi) + self.kd[0] * (pos.vel - state.xi_dot) + pos.acc
        alpha = (self.kp[1] * (att.pos - state.eta) + self.kd[1] * (att.vel - state.eta_dot)
                 + att.acc)
        return Wrench(rot_e2b(state.eta) @ (m * (acc - g)),
                      inertia * (r1(state.eta) @ alpha))


class LoggingPD(PD):
    """PD with both optional parts of the protocol: signals and the applied wrench."""

    signal_widths = {"accel": 3, "gain": 1}

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.applied_calls = []
        self._accel = np.zeros(3)

    def update(self, state, ref):
        w = super().update(state, ref)
        self._accel = w.force / self.params.mass
        return w

    def signals(self):
        return {"accel": self._accel, "gain": self.kp[0]}

    def applied(self, wrench):
        self.applied_calls.append(np.concatenate([wrench.force, wrench.torque]))


class UserFigure8:
    """The built-in figure-eight written by a user, with numpy functions of t."""

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        w = 2.0 * math.pi / 10.0
        zero = np.zeros_like(t)
        pos = np.stack([1.0 * np.sin(w * t), 0.5 * np.sin(2 * w * t), zero], axis=-1)
        vel = np.stack([w * np.cos(w * t), 2 * 0.5 * w * np.cos(2 * w * t), zero], axis=-1)
        acc = np.stack([-w * w * np.sin(w * t), -4 * 0.5 * w * w * np.sin(2 * w * t), zero],
                       axis=-1)
        level = np.zeros(t.shape + (3,))
        return ReferenceSample(RefSample(level, level, level), RefSample(pos, vel, acc))


def _mujoco_flight(controller_of, duration, **kw):
    plant = MujocoPlant()
    ctrl = controller_of(plant.params)
    log = simulate(plant, ctrl, duration, allocator=Allocator(plant.model), **kw)
    return log, ctrl


def _close(a, b, scale=1.0, tol=1e-9):
    """Two flights' columns agree to ``tol`` of their scale (not bit for bit: the same
    arithmetic may round differently on another CPU or compile)."""
    for name in ("eta", "xi", "eta_dot", "xi_dot", "force", "torque"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * (scale + np.abs(x).max()),
                                   err_msg=name)


def test_a_python_controller_flies_the_mujoco_plant_through_the_allocator():
    log, ctrl = _mujoco_flight(PD, 4.0, reference=Figure8())
    assert ctrl.resets == 1 and log.status == "completed"
    assert log.rotor_speed is not None and np.isfinite(log.rotor_speed).all()
    rms = log.tracking_rms(2.0, 4.0)
    assert max(rms[1]) < 0.01 and max(rms[0]) < 0.01  # a stiff PD on a fully actuated vehicle
    assert log.signals == {} and log.alpha1 is None  # it logs no signals of the built-ins


def test_the_optional_parts_of_the_protocol_are_used():
    # Asking for 3 g of climb saturates the rotors: the controller is told what is applied.
    climb = Combined(Constant((0.0, 0.0, 0.0)), Cosine(amplitude=(0, 0, 3.0), omega=(0, 0, 6.0)))
    log, ctrl = _mujoco_flight(LoggingPD, 1.0, reference=climb)
    assert set(log.signals) == {"accel", "gain"}
    assert log.signals["accel"].shape == (log.t.size, 3)
    np.testing.assert_allclose(log.signals["accel"], log.force / PARAMS.mass, rtol=1e-12)
    np.testing.assert_array_equal(log.signals["gain"], 6.0)
    saturated = int((~log.alloc_feasible).sum())
    assert saturated > 0 and len(ctrl.applied_calls) == saturated
    # What it is told is what the allocator's answer produces (the logged residual).
    k = np.flatnonzero(~log.alloc_feasible)
    demand = np.hstack([log.force, log.torque])[k]
    np.testing.assert_allclose(np.array(ctrl.applied_calls), demand + log.alloc_residual[k],
                               atol=1e-9)


def test_a_user_reference_flies_as_the_builtin():
    a, _ = _mujoco_flight(lambda p: make_controller("anc", p), 1.5, reference=Figure8())
    b, _ = _mujoco_flight(lambda p: make_controller("anc", p), 1.5, reference=UserFigure8())
    _close(a, b)


def test_a_float_only_reference_is_sampled_one_time_at_a_time():
    class Scalar:
        def __call__(self, t):
            c, s = math.cos(t), math.sin(t)  # TypeError on an array: sampled per time
            z = np.zeros(3)
            return ReferenceSample(RefSample(np.array([0.1 * s, 0.0, 0.2 * c]),
                                             np.array([0.1 * c, 0.0, -0.2 * s]),
                                             np.array([-0.1 * s, 0.0, -0.2 * c])),
                                   RefSample(z, z, z))

    vector = Combined(Cosine(amplitude=(0.1, 0, 0.2), phase=(-math.pi / 2, 0, 0)),
                      Constant((0.0, 0.0, 0.0)))
    logs = [simulate(PaperPlant(PARAMS), make_controller("anc", PARAMS), 0.6, reference=r)
            for r in (Scalar(), vector)]
    np.testing.assert_allclose(logs[0].eta_d, logs[1].eta_d, atol=1e-15)
    _close(*logs)


def test_a_noisy_flight_is_its_step_by_step_twin():
    faults = FaultSchedule((SensorNoise(eta=0.002, xi=0.005), Gust((2.0, 0.0, 0.0), 0.3, 0.5),
                            RotorFailure(2, 0.8)))
    logs = [_mujoco_flight(lambda p: make_controller("aftnc", p), 1.0, faults=faults,
                           log_window=0.4, compiled=compiled)[0] for compiled in (True, False)]
    a, b = logs
    _close(a, b)
    assert a.t.size == 400 and np.allclose(a.t, b.t)
    assert [e[:2] for e in a.events] == [e[:2] for e in b.events]
    assert a.stats["rows_flown"] == b.stats["rows_flown"] == 1001
    # The noise is what the controller saw, not what the log holds: the true state.
    clean = _mujoco_flight(lambda p: make_controller("aftnc", p), 0.2)[0]
    noisy = _mujoco_flight(lambda p: make_controller("aftnc", p), 0.2,
                           faults=FaultSchedule((SensorNoise(eta=0.002, xi=0.005),)))[0]
    assert not np.allclose(clean.force, noisy.force)
    np.testing.assert_allclose(clean.xi[0], noisy.xi[0], atol=0)  # the same start


def test_the_same_seed_gives_the_same_noise_and_another_seed_another():
    noise = FaultSchedule((SensorNoise(eta=0.01, xi=0.01),))
    a, b, c = (simulate(PaperPlant(PARAMS), make_controller("anc", PARAMS), 0.3, faults=noise,
                        seed=s) for s in (3, 3, 4))
    _close(a, b, tol=1e-12)
    assert np.abs(a.force - c.force).max() > 1e-3


def test_a_yaw_reference_past_pi_is_tracked():
    # 1 rad/s for 5 s: the yaw reference passes pi at 3.14 s and ends at 5 rad; the error
    # of the spin-up has settled (to about 1e-3 rad) by 2.5 s.
    plant = MujocoPlant()
    log = simulate(plant, make_controller("aftnc", plant.params), 5.0,
                   reference=YawSpin(rate=1.0), allocator=Allocator(plant.model))
    assert log.status == "completed"
    psi = log.eta[:, 2]
    assert psi[-1] > 4.9 and np.abs(np.diff(psi)).max() < 0.01  # continuous, no 2 pi jump
    rms = log.tracking_rms(2.5, 5.0)[0]
    assert rms[2] < 0.01, rms


def test_the_hook_sees_the_plant_every_k_steps():
    seen = []

    def hook(plant, k):
        seen.append((k, plant.t, plant.state.xi.copy()))

    plant = MujocoPlant()
    log = simulate(plant, make_controller("anc", plant.params), 0.25,
                   allocator=Allocator(plant.model), hook=hook, hook_every=50)
    assert [k for k, _, _ in seen] == [0, 50, 100, 150, 200, 250]
    for k, t, xi in seen:
        assert t == pytest.approx(k * 1e-3)
        np.testing.assert_allclose(xi, log.xi[k], atol=1e-15)


def test_a_fractional_hook_period_spreads_the_calls_evenly():
    seen = []
    log = simulate(PaperPlant(PARAMS), make_controller("anc", PARAMS), 0.02,
                   hook=lambda plant, k: seen.append((k, plant.t)), hook_every=2.5)
    # round(2.5 i), halves up: 0, 3, 5, 8, 10, ...; as many as hook_calls says.
    assert [k for k, _ in seen] == [0, 3, 5, 8, 10, 13, 15, 18, 20]
    assert len(seen) == hook_calls(log.t.size - 1, 2.5)
    assert all(t == pytest.approx(k * 1e-3) for k, t in seen)


@pytest.mark.parametrize("bad", [0.5, 0, float("nan"), float("inf"), True, "2"])
def test_a_bad_hook_period_is_refused_before_anything_runs(bad):
    plant = PaperPlant(PARAMS)
    with pytest.raises(ValueError, match="hook_every must be a number of steps >= 1"):
        simulate(plant, make_controller("anc", PARAMS), 0.1, hook=lambda p, k: None,
                 hook_every=bad)
    assert plant.t == 0.0


@pytest.mark.parametrize("bad, error", [
    (object(), TypeError),
    (type("NoDt", (), {"reset": lambda s: None, "update": lambda s, a, b: None})(), TypeError),
], ids=["object", "no-dt"])
def test_a_controller_outside_the_protocol_is_refused_before_anything_runs(bad, error):
    plant = PaperPlant(PARAMS)
    with pytest.raises(error, match="Controller protocol|dt"):
        simulate(plant, bad, 1.0)
    assert plant.t == 0.0


def test_a_controller_that_raises_stops_the_flight_with_its_error():
    class Broken(PD):
        def update(self, state, ref):
            if state.t > 0.05:
                raise RuntimeError("sensor fusion failed")
            return super().update(state, ref)

    with pytest.raises(RuntimeError, match="sensor fusion failed"):
        simulate(PaperPlant(PARAMS), Broken(PARAMS), 0.2)


def test_a_wrong_wrench_shape_is_a_clear_error():
    class Short(PD):
        def update(self, state, ref):
            return np.zeros(5)

    with pytest.raises(ValueError, match="6 numbers"):
        simulate(PaperPlant(PARAMS), Short(PARAMS), 0.1)


def test_a_reference_with_wrong_shapes_is_refused():
    class Bad:
        def __call__(self, t):
            z = np.zeros((2,))
            return ReferenceSample(RefSample(z, z, z), RefSample(z, z, z))

    with pytest.raises(ValueError, match="shape"):
        simulate(PaperPlant(PARAMS), make_controller("anc", PARAMS), 0.1, reference=Bad())


def test_the_example_controller_runs_as_a_script(tmp_path):
    """examples/pd_controller.py as a user runs it: it flies, writes a valid .rrd and prints
    its metrics, which are those of a converged PD loop on the figure-eight."""
    example = Path(__file__).resolve().parents[1] / "examples" / "pd_controller.py"
    rrd = tmp_path / "pd.rrd"
    run = subprocess.run([sys.executable, str(example), "--duration", "5", "--rrd", str(rrd)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("completed: 5 s in "), run.stdout
    line = next(ln for ln in run.stdout.splitlines() if ln.startswith("rms_xi_2_5"))
    rms = [float(v) for v in line.split(":", 1)[1].strip().strip("[]").split(",")]
    assert len(rms) == 3 and max(rms) < 0.02  # m: 2 % of the 1 m figure-eight, settled
    rerun = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True,
                            text=True)
    assert verify.returncode == 0, verify.stderr


def test_the_hover_and_track_reference_is_its_closed_form():
    from tiltquad.references import reference_from_name

    t = np.array([0.0, 1.7, 12.3])
    sample = reference_from_name("hover-track")(t)
    xi = np.stack([0.5 * (np.cos(0.5 * t) - 1), 0.5 * np.sin(0.5 * t),
                   0.2 * (np.cos(0.25 * t) - 1)], axis=-1)
    eta = np.stack([0.1 * (np.cos(0.3 * t) - 1), 0.1 * np.sin(0.3 * t), 0.3 * np.sin(0.1 * t)],
                   axis=-1)
    np.testing.assert_allclose(sample.position.pos, xi, atol=1e-15)
    np.testing.assert_allclose(sample.attitude.pos, eta, atol=1e-15)
    # It starts at the initial pose: no start transient.
    np.testing.assert_allclose(sample.position.pos[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(sample.attitude.pos[0], 0.0, atol=1e-15)
