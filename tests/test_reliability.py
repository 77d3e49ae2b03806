"""Reliability: bad input is refused before any work with one line and exit code 2;
failed runs keep existing outputs and say why; divergence stops the run with what was logged;
faults are injected, seeded and logged; long flights keep a bounded log."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from tiltquad import cli
from tiltquad.allocation import Allocator
from tiltquad.control import make_controller
from tiltquad.control.gains import RotationalGains
from tiltquad.faults import (
    FaultSchedule,
    Gust,
    RotorFailure,
    SensorNoise,
    StuckJoint,
    parse_gust,
    parse_rotor_failure,
    parse_sensor_noise,
    parse_stuck_joint,
)
from tiltquad.model import load_model, vehicle_params
from tiltquad.plants import MujocoPlant, NonFiniteCommandError, PaperPlant
from tiltquad.references import Combined, Constant
from tiltquad.rerun_log import read_series
from tiltquad.sim import RUNAWAY_ERROR, simulate
from tiltquad.sim import flight as flight_module
from tiltquad.sim import log as log_module
from tiltquad.sim import loop as loop_module

RERUN = Path(sys.executable).with_name("rerun")


@pytest.fixture(scope="module")
def params():
    return vehicle_params(load_model())


def run_cli(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def rrd_verify(path: Path) -> None:
    result = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr


# --------------------------------------------------------------------------------------------
# One test per validation rule: one line, exit code 2, nothing flown


@pytest.fixture
def no_flight(monkeypatch):
    """Fail the test if a flight starts: validation comes before any work."""
    def refuse(*args, **kwargs):
        raise AssertionError("a flight started before the arguments were validated")

    monkeypatch.setattr(cli, "simulate", refuse)


def _unwritable_folder(tmp_path: Path) -> Path:
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
        return folder
    return Path("/sys")  # root writes anywhere but here


BROKEN_XML = "<mujoco><worldbody><body name='x'"
NOT_TILTQUAD = "<mujoco><worldbody><body name='x'><freejoint/><geom size='.1'/></body>" \
               "</worldbody></mujoco>"

RULES = [
    # (id, argv, what the one-line message must say)
    ("gain-positive", ["fly", "--gain", "rot.k1=0.6,0,0.6"],
     "--gain: RotationalGains.k1 must be 3 positive finite numbers"),
    ("gain-positive-scalar", ["fly", "--gain", "tra.gamma=-0.1"],
     "--gain: TranslationalGains.gamma must be positive and finite, got -0.1"),
    ("beta-in-0-1", ["fly", "--gain", "tra.beta=1"],
     "--gain: TranslationalGains.beta must be in (0, 1), got 1.0"),
    ("beta-nan", ["compare", "--gain", "rot.beta=nan"],
     "--gain: RotationalGains.beta must be in (0, 1), got nan"),
    ("nodes-at-least-2", ["fly", "--gain", "rot.nodes=1"],
     "--gain: RotationalGains.nodes must be an integer >= 2, got 1"),
    ("nodes-integer", ["fly", "--gain", "tra.nodes=2.5"],
     "TranslationalGains.nodes must be an integer >= 2, got 2.5"),
    ("gain-unknown", ["fly", "--gain", "rot.k7=1"],
     "NAME one of k1..k6, beta, c, gamma, ell, delta, nodes, got 'rot.k7=1'"),
    ("duration-positive", ["fly", "--duration", "0"], "--duration must be > 0 s, got 0"),
    ("duration-number", ["compare", "--duration", "inf"], "--duration must be > 0 s, got inf"),
    ("log-window-positive", ["fly", "--log-window", "-2"], "--log-window must be > 0 s"),
    ("dt-positive", ["fly", "--dt", "0"], "--dt must be > 0 s, got 0"),
    ("dt-multiple", ["fly", "--dt", "0.0015"],
     "--dt 0.0015 s must be a positive integer multiple of the model's physics step 0.001 s"),
    ("dt-below-step", ["fly", "--dt", "0.0005"],
     "--dt 0.0005 s must be a positive integer multiple of the model's physics step 0.001 s"),
    ("unknown-controller", ["fly", "--controller", "pid"],
     "argument --controller: invalid choice: 'pid' (choose from 'aftnc', 'anc')"),
    ("unknown-plant", ["compare", "--plant", "gazebo"],
     "argument --plant: invalid choice: 'gazebo' (choose from 'mujoco', 'paper')"),
    ("mjcf-missing", ["fly", "--model", "/no/such/model.xml"],
     "--model: no MJCF model file at /no/such/model.xml"),
    ("mjcf-broken", ["fly", "--model", "{tmp}/broken.xml"],
     "--model: cannot compile MuJoCo model {tmp}/broken.xml"),
    ("mjcf-not-tiltquad", ["fly", "--plant", "paper", "--model", "{tmp}/other.xml"],
     "--model: {tmp}/other.xml has no body named 'tiltquad'"),
    ("output-folder-missing", ["fly", "--rrd", "{tmp}/no/such/f.rrd"],
     "--rrd '{tmp}/no/such/f.rrd': folder '{tmp}/no/such' does not exist"),
    ("output-folder-unwritable", ["fly", "--metrics", "{ro}/m.json"],
     "--metrics '{ro}/m.json': folder '{ro}' is not writable"),
    ("output-is-folder", ["fly", "--metrics", "{tmp}"], "--metrics '{tmp}' is a folder"),
    ("output-folder-is-file", ["compare", "--out", "{tmp}/broken.xml/out"],
     "--out '{tmp}/broken.xml/out': '{tmp}/broken.xml' is not a folder"),
    ("outputs-same-file", ["fly", "--rrd", "{tmp}/x", "--metrics", "{tmp}/x"],
     "--metrics and --rrd name the same file"),
    ("lift-floor-negative", ["fly", "--lift-floor", "-0.5"],
     "argument --lift-floor: --lift-floor must be >= 0 (0: off), got -0.5"),
    ("lift-floor-paper-plant", ["fly", "--plant", "paper", "--lift-floor", "1.1"],
     "--lift-floor needs the MuJoCo plant (the paper plant has no allocator)"),
    ("video-fps-zero", ["fly", "--video", "{tmp}/f.mp4", "--fps", "0"],
     "argument --fps: --fps must be > 0, got 0"),
    ("video-fps-too-high", ["fly", "--video", "{tmp}/f.mp4", "--fps", "2000"],
     "video fps 2000.0 is too high: at most 240"),
    ("video-size-odd", ["fly", "--video", "{tmp}/f.mp4", "--size", "640x481"],
     "video size must have even width and height (H.264), got '640x481'"),
    ("video-size-syntax", ["fly", "--video", "{tmp}/f.mp4", "--size", "big"], "'big'"),
    ("video-camera-unknown", ["fly", "--video", "{tmp}/f.mp4", "--camera", "front"],
     "video camera 'front' is not in the model: its cameras are track"),
    ("video-option-without-video", ["fly", "--fps", "60"],
     "--fps needs --video F.mp4 (it sets the video's fps)"),
    ("video-paper-plant", ["fly", "--plant", "paper", "--video", "{tmp}/f.mp4"],
     "--video needs the MuJoCo plant"),
    ("integrator-unknown", ["fly", "--integrator", "rk5"],
     "argument --integrator: invalid choice: 'rk5' (choose from 'rk4', 'implicitfast', "),
    ("integrator-paper-plant", ["compare", "--plant", "paper", "--integrator", "euler"],
     "--integrator needs the MuJoCo plant (the paper plant integrates eq. 3 with its own RK4"),
    ("fail-rotor-syntax", ["fly", "--fail-rotor", "2at10"],
     "argument --fail-rotor: expected I@T or I@T:silent (rotor 1..4 @ time in s), e.g. 2@10, "
     "got '2at10'"),
    ("fail-rotor-kind", ["fly", "--fail-rotor", "2@1:loud"],
     "argument --fail-rotor: expected I@T or I@T:silent (rotor 1..4 @ time in s), e.g. 2@10, "
     "got '2@1:loud' (unknown kind 'loud')"),
    ("fail-rotor-silent-range", ["fly", "--fail-rotor", "6@1:silent"],
     "--fail-rotor: rotor failure: rotor 6 out of range 1..4"),
    ("degrade-rotor-fraction-one", ["fly", "--degrade-rotor", "3@1:1"],
     "argument --degrade-rotor: thrust fraction must be in [0, 1), got '1' in '3@1:1'"),
    ("degrade-rotor-fraction-negative", ["fly", "--degrade-rotor", "3@1:-0.5"],
     "argument --degrade-rotor: thrust fraction must be in [0, 1), got '-0.5' in '3@1:-0.5'"),
    ("degrade-rotor-no-fraction", ["fly", "--degrade-rotor", "3@1"],
     "argument --degrade-rotor: expected I@T:K (rotor 1..4 @ time in s : thrust fraction in "
     "[0, 1)), e.g. 3@10:0.5, got '3@1'"),
    ("degrade-rotor-rotor", ["fly", "--degrade-rotor", "0@1:0.5"],
     "argument --degrade-rotor: rotor must be an integer >= 1 (1-based), got '0' in '0@1:0.5'"),
    ("degrade-rotor-range", ["fly", "--degrade-rotor", "5@1:0.5"],
     "--degrade-rotor: rotor degradation: rotor 5 out of range 1..4"),
    ("degrade-rotor-after-end", ["fly", "--duration", "2", "--degrade-rotor", "1@3:0.5"],
     "--degrade-rotor: rotor 1 degraded to 50 % of its thrust (not announced) at t = 3 s: "
     "after the end of the 2 s flight"),
    ("degrade-rotor-paper-plant", ["fly", "--plant", "paper", "--degrade-rotor", "1@1:0.5"],
     "--degrade-rotor: rotor 1 degraded to 50 % of its thrust (not announced): needs the "
     "MuJoCo plant"),
    ("governor-choice", ["fly", "--governor", "maybe"],
     "argument --governor: invalid choice: 'maybe' (choose from 'on', 'off')"),
    ("governor-paper-plant", ["fly", "--plant", "paper", "--governor", "on"],
     "--governor needs the MuJoCo plant (it acts on the allocator)"),
    ("detector-paper-plant", ["compare", "--plant", "paper", "--detector", "on"],
     "--detector needs the MuJoCo plant (it acts on the allocator)"),
    ("allocate-failed-range", ["allocate", "--force", "0", "0", "30", "--failed", "1,5"],
     "--failed must be rotor numbers 1..4 separated by commas (1-based, like --fail-rotor), "
     "got '1,5'"),
    ("allocate-failed-zero", ["allocate", "--force", "0", "0", "30", "--failed", "0"],
     "--failed must be rotor numbers 1..4 separated by commas (1-based, like --fail-rotor), "
     "got '0'"),
    ("allocate-failed-with-trajectory", ["allocate", "--check-trajectory", "paper",
                                         "--failed", "1"],
     "--check-trajectory checks the paper's reference wrenches; it takes no --failed"),
    ("faults-at-after-end", ["faults", "--duration", "5", "--at", "6", "--out", "{tmp}/f"],
     "--at 6 must be before the end of the flight (--duration 5)"),
    ("faults-out-folder-is-file", ["faults", "--out", "{tmp}/broken.xml/out"],
     "--out '{tmp}/broken.xml/out': '{tmp}/broken.xml' is not a folder"),
    ("fail-rotor-range", ["fly", "--fail-rotor", "5@1"],
     "--fail-rotor: rotor failure: rotor 5 out of range 1..4"),
    ("fail-rotor-after-end", ["fly", "--duration", "2", "--fail-rotor", "1@3"],
     "--fail-rotor: rotor 1 failed (no thrust) at t = 3 s: after the end of the 2 s flight"),
    ("fail-rotor-paper-plant", ["fly", "--plant", "paper", "--fail-rotor", "1@1"],
     "--fail-rotor: rotor 1 failed (no thrust): needs the MuJoCo plant"),
    ("stuck-servo-name", ["fly", "--stuck-servo", "elbow2@1"],
     "argument --stuck-servo: joint must be servoN or pushN (N = 1..4), got 'elbow2'"),
    ("stuck-servo-range", ["fly", "--stuck-servo", "push5@1"],
     "--stuck-servo: stuck joint push5: rotor 5 out of range 1..4"),
    ("noise-negative", ["fly", "--sensor-noise", "-0.1,0"],
     "argument --sensor-noise: SIGMA_ANG must be >= 0, got -0.1"),
    ("noise-count", ["fly", "--sensor-noise", "0.1"],
     "expected SIGMA_ANG,SIGMA_POS[,SIGMA_ANG_RATE,SIGMA_VEL]"),
    ("gust-syntax", ["fly", "--gust", "-3,0@1-2"],
     "argument --gust: expected FX,FY,FZ@T0-T1 (world-frame N @ s-s)"),
    ("gust-interval", ["fly", "--gust", "1,0,0@2-1"],
     "argument --gust: Gust.t1 must be after Gust.t0, got t0 = 2 s, t1 = 1 s"),
    ("gust-finite", ["fly", "--gust", "nan,0,0@1-2"], "gust force: 'nan' is not finite"),
    ("duration-below-one-step", ["fly", "--plant", "paper", "--duration", "1e-9"],
     "--duration: duration 1e-09 s is shorter than one control period (0.001 s)"),
    ("duration-log-too-big", ["fly", "--duration", "1e12"],
     "--duration: a log of 1000000000000001 rows (1e+12 s at 0.001 s a step) needs about"),
    ("check-trajectory-with-wrench", ["allocate", "--check-trajectory", "paper", "--force",
                                      "0", "0", "10"],
     "--check-trajectory checks the paper's reference wrenches; it takes no --force"),
    ("torque-without-force", ["allocate", "--torque", "0", "0", "1"],
     "allocate needs --force FX FY FZ (and --torque) or --check-trajectory"),
]


@pytest.mark.parametrize("argv, message", [r[1:] for r in RULES], ids=[r[0] for r in RULES])
def test_bad_input_is_one_line_exit_2_before_any_work(argv, message, tmp_path, capsys,
                                                      no_flight):
    (tmp_path / "broken.xml").write_text(BROKEN_XML)
    (tmp_path / "other.xml").write_text(NOT_TILTQUAD)
    ro = _unwritable_folder(tmp_path)
    fill = lambda s: s.format(tmp=tmp_path, ro=ro)  # noqa: E731
    code, out, err = run_cli([fill(a) for a in argv], capsys)
    assert code == 2
    assert err.startswith("tiltquad: error: ") and err.count("\n") == 1, err
    assert fill(message) in err
    assert "Traceback" not in err and out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["broken.xml", "other.xml"] + (["ro"] if ro.parent == tmp_path else []))


@pytest.mark.parametrize("flag, expected", [([], "RK4"), (["--integrator", "implicitfast"],
                                                           "IMPLICITFAST")])
def test_integrator_reaches_the_plant(flag, expected, monkeypatch, capsys):
    seen = {}

    def spy(plant, controller, duration, **kwargs):
        seen["integrator"] = plant.model.opt.integrator
        raise KeyboardInterrupt  # stop here: only the setup is under test

    monkeypatch.setattr(cli, "simulate", spy)
    code, _, err = run_cli(["fly", "--controller", "anc"] + flag, capsys)
    assert code == 130 and "interrupted" in err
    assert seen["integrator"] == getattr(mujoco.mjtIntegrator, f"mjINT_{expected}")


def test_valid_overrides_reach_the_controller(monkeypatch, capsys):
    seen = {}

    def spy(plant, controller, duration, **kwargs):
        seen.update(controller=controller, dt=plant.dt, faults=kwargs["faults"])
        raise KeyboardInterrupt  # stop here: only the setup is under test

    monkeypatch.setattr(cli, "simulate", spy)
    code, _, err = run_cli(["fly", "--plant", "paper", "--dt", "0.002", "--gain",
                            "rot.k1=0.5", "--gain", "tra.beta=0.97", "--gain", "rot.nodes=64",
                            "--sensor-noise", "0.01,0.02"], capsys)
    assert code == 130 and "interrupted" in err
    rot = seen["controller"].rotational.gains
    assert rot.k1 == (0.5, 0.5, 0.5) and rot.nodes == 64 and rot.k2 == (1.6, 1.6, 1.6)
    assert seen["controller"].translational.gains.beta == 0.97
    assert seen["dt"] == 0.002 and seen["controller"].dt == 0.002
    assert seen["faults"].noise == SensorNoise(eta=0.01, xi=0.02)


@pytest.mark.parametrize("argv, floor", [
    ([], None), (["--fail-rotor", "2@1"], cli.FAULT_LIFT_FLOOR),
    (["--fail-rotor", "2@1", "--lift-floor", "0"], None), (["--lift-floor", "1.3"], 1.3),
])
def test_lift_floor_reaches_the_allocator(argv, floor, monkeypatch, capsys):
    # A rotor failure turns the lift floor on (FAULT_LIFT_FLOOR m g) unless told otherwise.
    seen = {}

    def spy(plant, controller, duration, **kwargs):
        seen.update(allocator=kwargs["allocator"], plant=plant)
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "simulate", spy)
    code, _, _ = run_cli(["fly", *argv], capsys)
    assert code == 130
    params = seen["plant"].params
    want = None if floor is None else floor * params.mass * float(np.linalg.norm(params.gravity))
    assert seen["allocator"].lift_floor == (None if want is None else pytest.approx(want))


# --------------------------------------------------------------------------------------------
# A failing run keeps existing outputs intact and says so


def _existing_outputs(tmp_path: Path) -> tuple[Path, Path, bytes, bytes]:
    rrd, metrics = tmp_path / "flight.rrd", tmp_path / "m.json"
    rrd.write_bytes(b"an earlier flight log\x00\x01")
    metrics.write_text('{"status": "completed", "earlier": true}\n')
    return rrd, metrics, rrd.read_bytes(), metrics.read_bytes()


def test_diverged_flight_keeps_existing_outputs_and_writes_its_log_beside(tmp_path, capsys):
    rrd, metrics, rrd_before, metrics_before = _existing_outputs(tmp_path)
    # A 1e30 N gust at t = 0.1 s: MuJoCo's accelerations blow up (BADQACC).
    code, out, err = run_cli(["fly", "--duration", "0.3", "--gust", "0,0,1e30@0.1-0.2",
                              "--rrd", str(rrd), "--metrics", str(metrics)], capsys)
    assert code == 1
    assert "tiltquad: flight diverged at t = 0.100 s: MuJoCo physics became invalid" in err
    assert rrd.read_bytes() == rrd_before and metrics.read_bytes() == metrics_before
    kept_rrd, kept_metrics = tmp_path / "flight.diverged.rrd", tmp_path / "m.diverged.json"
    assert f"flight log written to {kept_rrd} ({rrd} kept as it was)" in out
    m = json.loads(kept_metrics.read_text())
    assert m["status"] == "diverged" and m["duration_s"] == pytest.approx(0.1)
    assert "BADQACC" in m["message"] and m["events"][-1][1] == "ERROR"
    rrd_verify(kept_rrd)
    times, _ = read_series(kept_rrd, "/plots/attitude/phi")
    assert times.size == 101  # every row flown, t = 0 .. 0.1 s
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["flight.rrd", "m.json", "flight.diverged.rrd", "m.diverged.json"])


def test_diverged_flight_writes_to_a_new_path(tmp_path, capsys):
    rrd = tmp_path / "new.rrd"
    code, _, _ = run_cli(["fly", "--duration", "0.3", "--gust", "0,0,1e30@0.1-0.2", "--rrd",
                          str(rrd)], capsys)
    assert code == 1 and rrd.exists()
    rrd_verify(rrd)


def test_unexpected_error_mid_flight_exit_3_nothing_replaced(tmp_path, capsys, monkeypatch):
    rrd, metrics, rrd_before, metrics_before = _existing_outputs(tmp_path)
    simulate = cli.simulate

    def flying(*args, **kwargs):  # a hook that fails mid-flight, as a broken sensor would
        def hook(plant, k):
            if k * plant.dt >= 0.05:
                raise OSError("sensor bus lost")

        kwargs.update(hook=hook, hook_every=10)
        return simulate(*args, **kwargs)

    monkeypatch.setattr(cli, "simulate", flying)
    code, _, err = run_cli(["fly", "--plant", "paper", "--duration", "0.2", "--rrd", str(rrd),
                            "--metrics", str(metrics)], capsys)
    assert code == 3
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "the run failed: OSError: sensor bus lost" in err
    assert rrd.read_bytes() == rrd_before and metrics.read_bytes() == metrics_before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.rrd", "m.json"]


def test_sigterm_exit_143_leaves_outputs(tmp_path):
    rrd, metrics, rrd_before, _ = _existing_outputs(tmp_path)
    code = (
        "import sys\n"
        "import tiltquad.cli as cli\n"
        "simulate = cli.simulate\n"
        "def flying(*args, **kwargs):\n"
        "    print('flying', file=sys.stderr, flush=True)\n"
        "    return simulate(*args, **kwargs)\n"
        "cli.simulate = flying\n"
        "sys.exit(cli.main(['fly', '--plant', 'paper', '--duration', '60', '--rrd', "
        f"{str(rrd)!r}]))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
    assert proc.stderr.readline().strip() == "flying"  # the flight has started
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143 and "terminated" in err
    assert rrd.read_bytes() == rrd_before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.rrd", "m.json"]


# --------------------------------------------------------------------------------------------
# Divergence: status, time, cause; the rows flown are kept; NaN never unreported


def _nan_after(plant, k):
    """A hook that turns the paper plant's state NaN from t = 0.1 s on (a stand-in for a
    numerical blow-up)."""
    if k * plant.dt >= 0.1 - 1e-12:
        plant.x[:] = np.nan


def test_nan_state_stops_the_run_and_the_log_keeps_the_rows_flown(params, tmp_path):
    from tiltquad.rerun_log import write_rrd

    log = simulate(PaperPlant(params), make_controller("anc", params), 1.0, hook=_nan_after)
    assert log.status == "diverged"
    assert log.message == "non-finite state or command at t = 0.100 s"
    assert log.t.size == 101 and log.duration_s == pytest.approx(0.1)
    assert np.isfinite(log.eta[:-1]).all() and np.isnan(log.eta[-1]).all()
    level_text = [(lv, text) for _, lv, text in log.events]
    nan_event = next(text for lv, text in level_text if "non-finite" in text and lv == "ERROR"
                     and text.startswith("the log holds"))
    assert "from t = 0.100 s in eta," in nan_event and "xi_dot" in nan_event
    assert log.events[-1] == (pytest.approx(0.1), "ERROR",
                              "exit: diverged (non-finite state or command at t = 0.100 s)")
    path = tmp_path / "nan.rrd"
    write_rrd(log, path)
    rrd_verify(path)


def test_runaway_error_stops_the_run(params):
    plant = PaperPlant(params, xi0=np.array([2 * RUNAWAY_ERROR, 0.0, 0.0]))
    log = simulate(plant, make_controller("anc", params), 1.0)
    assert log.status == "diverged" and log.t.size == 1
    assert log.message.startswith("tracking error 199 beyond 100.0 at t = 0.000 s")


def test_a_blow_up_past_the_singularity_is_a_runaway_not_a_singularity(params):
    """A gain of 1e6 throws the pitch far past pi/2 within one step: the tracking error is
    beyond RUNAWAY_ERROR, checked first, so the run 'diverged' (not 'singularity' with the
    false "within 0.05 rad of the singularity"); a pitch just past pi/2 is still a singularity,
    and its message says it was passed."""
    rot = RotationalGains(k1=(1e6, 1e6, 1e6))
    log = simulate(PaperPlant(params), make_controller("aftnc", params, rotational_gains=rot),
                   0.5)
    assert log.status == "diverged", log.message
    assert log.message.startswith("tracking error") and abs(log.eta[-1, 1]) > math.pi / 2
    status, message = flight_module._stop(loop_module.SINGULAR, 1.6, 0.25)
    assert status == "singularity"
    assert message == "pitch +1.600 rad past the Euler singularity at +-pi/2, t = 0.250 s"
    assert "within 0.05 rad of" in flight_module._stop(loop_module.SINGULAR, -1.53, 0.25)[1]


def test_simulate_checks_duration_seed_and_memory(params, monkeypatch):
    plant, ctrl = PaperPlant(params), make_controller("anc", params)
    with pytest.raises(ValueError, match=r"duration 0.0004 s is shorter than one control"):
        simulate(plant, ctrl, 4e-4)
    for seed in (-1, 1.5, True, "x"):
        with pytest.raises(ValueError, match=f"seed must be a non-negative integer, got "
                                             f"{re.escape(repr(seed))}"):
            simulate(plant, ctrl, 0.01, seed=seed)
    monkeypatch.setattr(log_module, "_physical_memory", lambda: 10**9)  # 1 GB
    rows = 10**9 // log_module.PEAK_BYTES_PER_ROW  # the most that fit
    assert log_module.log_rows((rows - 1) * 1e-3, 1e-3) == (rows - 1, rows)
    with pytest.raises(ValueError, match=r"needs about 1 GB, more than this machine's 1 GB: "
                                         r"keep only the last seconds of it with log_window"):
        log_module.log_rows(rows * 1e-3, 1e-3)
    assert log_module.log_rows(rows * 1e-3, 1e-3, log_window=10.0) == (rows, 10000)


def test_simulate_names_the_plant_it_flies(params):
    assert simulate(PaperPlant(params), make_controller("anc", params), 0.01).plant == "paper"
    plant = MujocoPlant()
    log = simulate(plant, make_controller("anc", plant.params), 0.01,
                   allocator=Allocator(plant.model))
    assert log.plant == "mujoco"
    assert simulate(PaperPlant(params), make_controller("anc", params), 0.01,
                    plant_name="rig").plant == "rig"


def test_a_reader_leaving_the_pipe_does_not_fail_the_run(tmp_path):
    """`tiltquad fly | head -1`, with a reader that is gone before the first line (`true`):
    the run still writes its metrics and exits 0, without a BrokenPipeError."""
    metrics = tmp_path / "m.json"
    proc = subprocess.run(
        f"{shlex.quote(sys.executable)} -m tiltquad.cli fly --plant paper --duration 0.2 "
        f"--metrics {shlex.quote(str(metrics))} | true; exit ${{PIPESTATUS[0]}}",
        shell=True, executable="/bin/bash", capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "BrokenPipe" not in proc.stderr and "error" not in proc.stderr, proc.stderr
    assert json.loads(metrics.read_text())["status"] == "completed"


def test_no_nan_reaches_data_ctrl():
    plant = MujocoPlant()
    ctrl_before = plant.data.ctrl.copy()
    command = plant.hover_command()
    for name in ("servo", "push", "rotor_speed"):
        bad = dataclasses.replace(command)
        value = np.array(getattr(command, name))
        value[1] = np.nan
        object.__setattr__(bad, name, value)  # bypass ActuatorCommand's own check
        with pytest.raises(NonFiniteCommandError, match="non-finite .* refused") as info:
            plant.step(bad)
        assert isinstance(info.value, ValueError)
        assert f"non-finite {name} command" in str(info.value)
        np.testing.assert_array_equal(plant.data.ctrl, ctrl_before)


def test_non_finite_allocation_is_reported_not_flown():
    class Broken(Allocator):
        """Every demand to the QPs (no compiled layer 1); NaN servo angles from t = 0.05 s."""

        def fast_path(self, failed=None):
            return None

        def allocate(self, wrench, previous=None, failed=None, *, up=None):
            answer = super().allocate(wrench, previous, failed, up=up)
            if plant.t >= 0.05:
                return dataclasses.replace(answer, servo=np.full(4, np.nan))
            return answer

    plant = MujocoPlant()
    log = simulate(plant, make_controller("anc", plant.params), 0.2,
                   allocator=Broken(plant.model), plant_name="mujoco")
    assert log.status == "diverged" and log.duration_s == pytest.approx(0.05)
    assert "non-finite command was refused at t = 0.050 s" in log.message
    assert np.isfinite(plant.data.ctrl).all()
    assert np.isfinite(log.servo_command[:-1]).all()  # nothing non-finite was commanded


# --------------------------------------------------------------------------------------------
# Fault injection


class _Recording(Allocator):
    """Records the rotor sets the flight gives it: for its compiled layer 1 (`fast_path`)
    and for the demands that go to the QPs (`allocate`)."""

    def fast_path(self, failed=None):
        if hasattr(self, "calls"):
            self.calls.append((self.t(), "fast_path", failed))
        return super().fast_path(failed)

    def allocate(self, wrench, previous=None, failed=None, *, up=None):
        self.calls.append((self.t(), "allocate", failed))
        return super().allocate(wrench, previous, failed, up=up)


def _mujoco_flight(faults, duration=0.4, controller="anc", seed=0):
    plant = MujocoPlant()
    allocator = _Recording(plant.model)
    allocator.calls, allocator.t = [], lambda: plant.t
    log = simulate(plant, make_controller(controller, plant.params, seed=seed), duration,
                   allocator=allocator, plant_name="mujoco", faults=faults, seed=seed)
    return log, plant, allocator


def test_rotor_failure_no_thrust_and_the_allocator_is_told():
    log, plant, allocator = _mujoco_flight(FaultSchedule.of(RotorFailure(2, 0.1)))
    assert log.status == "completed"
    after = log.t >= 0.1 - 1e-9
    assert np.all(log.thrust[after, 1] == 0.0) and np.all(log.thrust[~after, 1] > 0)
    assert np.all(log.rotor_speed[after, 1] == 0.0)
    before = [f for t, _, f in allocator.calls if t < 0.1 - 1e-9]
    after_ = [(how, f) for t, how, f in allocator.calls if t >= 0.1 - 1e-9]
    assert all(f is None for f in before)  # the allocator's default set
    assert after_[0] == ("fast_path", frozenset({1}))  # layer 1 switched at the failure
    assert all(f == frozenset({1}) for _, f in after_)
    assert (pytest.approx(0.1), "WARN", "fault: rotor 2 failed (no thrust); the allocator "
            "re-allocates over rotors 1, 3, 4") in log.events
    assert plant.failed_rotors == (1,) and plant.thrust_command[1] == 0.0
    plant.reset()
    assert plant.failed_rotors == () and plant.thrust_command[1] > 0


def test_stuck_servo_holds_its_angle():
    log, plant, _ = _mujoco_flight(FaultSchedule.of(StuckJoint("push3", 0.1)), duration=0.4)
    angle = plant.stuck_joints["push3"]
    k = int(round(0.1 / log.dt))
    assert angle == pytest.approx(log.push[k, 2], abs=1e-12)
    assert plant.data.ctrl[plant.geometry.push_actuator_id[2]] == angle
    # The joint stays at its held angle (position servo against the gimbal loads), while the
    # other push hinges keep moving (measured: held within 1.1e-3 rad, the others sweep
    # 0.12-0.36 rad).
    held = np.abs(log.push[k:, 2] - angle).max()
    moving = np.ptp(log.push[k:, [0, 1, 3]], axis=0).max()
    assert held < 0.05
    assert moving > 0.05 and moving > 10 * held, (moving, held)
    assert any(text.startswith("fault: joint push3 stuck at") for _, _, text in log.events)


def test_gust_is_added_to_xfrc_applied_over_its_interval(monkeypatch):
    from tiltquad.uncertainty import Uncertainty

    plant = MujocoPlant(uncertainty=Uncertainty.none())
    plant.set_external_force((1.0, -2.0, 3.0))
    plant.update_applied_forces()
    np.testing.assert_allclose(plant.data.xfrc_applied[plant.core_id], [1, -2, 3, 0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        plant.set_external_force((np.inf, 0, 0))
    plant.reset()
    assert plant.external_force == (0.0, 0.0, 0.0)

    calls = []
    real = MujocoPlant.set_external_force
    monkeypatch.setattr(MujocoPlant, "set_external_force",
                        lambda self, f: (calls.append((self.t, tuple(f))), real(self, f)))
    faults = FaultSchedule.of(Gust((2, 0, 0), 0.1, 0.3), Gust((0, 1, 0), 0.2, 0.25))
    log, _, _ = _mujoco_flight(faults, duration=0.4)
    assert [(round(t, 6), f) for t, f in calls] == [
        (0.1, (2.0, 0.0, 0.0)), (0.2, (2.0, 1.0, 0.0)), (0.25, (2.0, 0.0, 0.0)),
        (0.3, (0.0, 0.0, 0.0))]
    texts = [text for _, _, text in log.events]
    assert "fault: gust (2, 0, 0) N world frame until t = 0.3 s" in texts
    assert "gust (2, 0, 0) N ended" in texts


class _Seeing:
    """A controller wrapper that records the states it is given."""

    def __init__(self, inner):
        self.inner, self.seen = inner, []
        self.name, self.dt = inner.name, inner.dt
        self.rotational, self.translational = inner.rotational, inner.translational

    def reset(self):
        self.inner.reset()

    def update(self, state, reference):
        self.seen.append(state)
        return self.inner.update(state, reference)

    def applied(self, *args, **kwargs):
        return self.inner.applied(*args, **kwargs)


def test_sensor_noise_is_seeded_gaussian_and_only_the_controller_sees_it(params):
    noise = SensorNoise(eta=0.01, xi=0.02, eta_dot=0.03, xi_dot=0.04)
    hover = Combined(Constant(), Constant())

    def run(seed, faults=FaultSchedule.of(noise)):
        ctrl = _Seeing(make_controller("anc", params))
        log = simulate(PaperPlant(params), ctrl, 0.5, reference=hover, seed=seed, faults=faults)
        return log, ctrl.seen

    a, seen_a = run(1)
    b, seen_b = run(1)
    c, _ = run(2)
    np.testing.assert_array_equal(a.eta, b.eta)
    assert not np.array_equal(a.eta, c.eta)
    for name, truth, sigma in (("xi", a.xi, 0.02), ("xi_dot", a.xi_dot, 0.04),
                               ("eta", a.eta, 0.01), ("eta_dot", a.eta_dot, 0.03)):
        d = np.array([getattr(s, name) for s in seen_a]) - truth  # log: the true state
        assert abs(d.mean()) < 0.2 * sigma and d.std() == pytest.approx(sigma, rel=0.1), name
    np.testing.assert_allclose(a.eta_d, 0.0, atol=1e-12)  # the reference, not the noise
    assert a.events[0] == (0.0, "WARN", "fault: sensor noise sigma eta 0.01 rad, eta_dot 0.03 "
                           "rad/s, xi 0.02 m, xi_dot 0.04 m/s")
    # An explicit seed overrides the run's.
    d, _ = run(2, FaultSchedule.of(dataclasses.replace(noise, seed=1)))
    np.testing.assert_array_equal(a.eta, d.eta)


def test_fault_cli_end_to_end(tmp_path, capsys):
    path = tmp_path / "m.json"
    code, out, _ = run_cli(["fly", "--controller", "anc", "--duration", "0.3", "--seed", "3",
                            "--fail-rotor", "4@0.1", "--stuck-servo", "servo2@0.05",
                            "--sensor-noise", "0.001,0.001", "--gust", "-1,0,0@0.1-0.2",
                            "--metrics", str(path)], capsys)
    assert code == 0
    events = json.loads(path.read_text())["events"]
    texts = [e[2] for e in events]
    for expected in ("fault: sensor noise", "fault: joint servo2 stuck", "fault: rotor 4 failed",
                     "fault: gust (-1, 0, 0) N", "exit: completed"):
        assert any(t.startswith(expected) for t in texts), expected
        assert expected in out


def test_fault_api_validation(params):
    for make, message in (
        (lambda: RotorFailure(0, 1.0), "RotorFailure.rotor must be an integer >= 1"),
        (lambda: RotorFailure(1, -1.0), "RotorFailure.t must be a finite time >= 0 s"),
        (lambda: StuckJoint("servo", 1.0), "StuckJoint.joint must be servoN or pushN"),
        (lambda: SensorNoise(eta=math.nan), "SensorNoise.eta must be a finite standard"),
        (lambda: Gust((1, 2), 0, 1), "Gust.force must be 3 finite numbers"),
        (lambda: FaultSchedule.of(SensorNoise(), SensorNoise()), "at most one SensorNoise"),
        (lambda: FaultSchedule(("rotor 1",)), "FaultSchedule.faults[0] is not a fault"),
    ):
        with pytest.raises(ValueError, match=re.escape(message)):
            make()
    with pytest.raises(ValueError, match="needs the MuJoCo plant"):
        simulate(PaperPlant(params), make_controller("anc", params), 0.1,
                 faults=FaultSchedule.of(RotorFailure(1, 0.0)))
    assert parse_rotor_failure("2@10") == RotorFailure(2, 10.0)
    assert parse_stuck_joint("push3@5") == StuckJoint("push3", 5.0)
    assert parse_sensor_noise("0.1,0.2") == SensorNoise(0.1, 0.2, 0.1, 0.2)
    assert parse_gust("-3,0,1.5@4-6") == Gust((-3.0, 0.0, 1.5), 4.0, 6.0)


# --------------------------------------------------------------------------------------------
# Bounded logging (log_window)


@pytest.mark.parametrize("name", ["anc", "aftnc"])
def test_log_window_keeps_the_last_rows_and_whole_flight_stats(params, name):
    full = simulate(PaperPlant(params), make_controller(name, params), 0.8)
    ring = simulate(PaperPlant(params), make_controller(name, params), 0.8, log_window=0.25)
    assert ring.t.size == 250 and full.t.size == 801
    np.testing.assert_allclose(ring.t, full.t[-250:], rtol=0, atol=1e-12)
    for field in ("eta", "eta_d", "xi", "force", "torque", "f13_hat", "f13_true", "f2_true",
                  "w_c_norm", "l1_norm"):
        np.testing.assert_array_equal(getattr(ring, field), getattr(full, field)[-250:], field)
    keep = full.exc_t >= ring.t[0] - 1e-9
    np.testing.assert_array_equal(ring.exc_t, full.exc_t[keep] if name == "aftnc" else [])
    np.testing.assert_array_equal(ring.p1_rank, full.p1_rank[keep] if name == "aftnc" else [])
    assert ring.stats["rows_flown"] == 801 and ring.stats["rows_kept"] == 250
    rms = np.sqrt(np.mean((full.eta - full.eta_d) ** 2, axis=0))
    np.testing.assert_allclose(ring.stats["rms_eta_err"], rms, rtol=1e-12)
    np.testing.assert_allclose(full.stats["rms_eta_err"], rms, rtol=1e-12)
    assert ring.stats["max_abs_xi_err"] == full.stats["max_abs_xi_err"]
    assert ring.tracking_rms(0.0, 0.8) is None and ring.tracking_rms(0.6, 0.8) is not None


def test_log_window_of_a_diverged_flight(params):
    log = simulate(PaperPlant(params), make_controller("anc", params), 1.0, log_window=0.03,
                   hook=_nan_after)
    assert log.status == "diverged" and log.t.size == 30
    assert log.t[-1] == pytest.approx(0.1) and np.all(np.diff(log.t) > 0)
    assert np.isnan(log.eta[-1]).all() and np.isfinite(log.eta[:-1]).all()
    assert log.stats["rows_flown"] == 101


def test_log_window_mujoco_allocation_fields():
    plant = MujocoPlant()
    alloc = Allocator(plant.model)
    log = simulate(plant, make_controller("anc", plant.params), 0.3, allocator=alloc,
                   plant_name="mujoco", log_window=0.1)
    assert log.t.size == 100 and log.alloc_margin.shape == (100,)
    assert np.isfinite(log.alloc_margin).all() and log.wrench_achieved.shape == (100, 6)
    assert log.stats["saturated_steps"] >= int((~log.alloc_feasible).sum())


def test_log_window_metrics_hold_only_windows_the_log_holds(params):
    """A window the log does not hold from its start is None, not the RMS of its fragment;
    the last-5-s keys need the last 5 s (or the whole of a shorter flight)."""
    from tiltquad.metrics import flight_metrics

    full = flight_metrics(simulate(PaperPlant(params), make_controller("aftnc", params), 5.0))
    ring = flight_metrics(simulate(PaperPlant(params), make_controller("aftnc", params), 5.0,
                                   log_window=3.5))
    assert full["rms_eta_0_2"] is not None and full["rms_eta_2_5"] is not None
    assert ring["rms_eta_0_2"] is None and ring["rms_xi_0_2"] is None  # holds 1.501 .. 5 s
    assert ring["rms_eta_2_5"] == pytest.approx(full["rms_eta_2_5"], rel=1e-12)
    for key in ("f13_err_rms_last5", "f2_err_rms_last5", "l1_norm_mean_last5"):
        assert full[key] is not None and ring[key] is None, key


def test_log_window_saturation_metrics_cover_the_whole_flight():
    """saturated_fraction and allocation_margin_min come from every step flown, not only
    from the rows a log_window keeps (AFTNC saturates in its first 1.6 s)."""
    from tiltquad.metrics import flight_metrics

    out = []
    for window in (None, 0.2):
        plant = MujocoPlant()
        log = simulate(plant, make_controller("aftnc", plant.params), 0.6,
                       allocator=Allocator(plant.model), plant_name="mujoco", log_window=window)
        out.append((log, flight_metrics(log)))
    (full, m_full), (ring, m_ring) = out
    assert ring.t.size == 200 and full.t.size == 601
    assert m_full["saturated_fraction"] == pytest.approx(
        np.mean(~full.alloc_feasible.astype(bool)), abs=1e-12)
    assert 0.1 < m_full["saturated_fraction"] < 1
    assert m_ring["saturated_fraction"] == pytest.approx(m_full["saturated_fraction"], abs=1e-12)
    assert m_ring["allocation_margin_min"] == m_full["allocation_margin_min"]
    assert m_full["allocation_margin_min"] < np.nanmin(ring.alloc_margin)  # (at the start)
