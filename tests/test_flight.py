"""Closed-loop flights in MuJoCo through the allocator: exit statuses, determinism, the .rrd
contract of `tiltquad fly`."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltquad.allocation import Allocator
from tiltquad.cli import main
from tiltquad.control import make_controller
from tiltquad.metrics import flight_metrics
from tiltquad.plants import MujocoPlant
from tiltquad.rerun_log import read_series, summarise_rrd
from tiltquad.sim import simulate

RERUN = Path(sys.executable).with_name("rerun")


def _fly(name="aftnc", duration=0.6, seed=0):
    plant = MujocoPlant()
    log = simulate(plant, make_controller(name, plant.params, seed=seed), duration,
                   allocator=Allocator(plant.model), seed=seed, plant_name="mujoco")
    log.extra["geometry"] = plant.geometry
    return log


def test_same_seed_same_flight():
    a, b = _fly(), _fly()
    ma, mb = flight_metrics(a), flight_metrics(b)
    ma.pop("wall_s"), mb.pop("wall_s"), ma.pop("realtime_factor"), mb.pop("realtime_factor")
    assert ma == mb
    for name in ("eta", "xi", "force", "torque", "servo", "push", "rotor_speed", "thrust",
                 "wrench_achieved", "alloc_margin", "f13_hat", "l1_norm"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.events == b.events


def test_the_paper_start_saturates_and_is_logged():
    log = _fly(duration=0.6)
    assert log.status == "completed"
    # The paper's start is 1.5 rad and 1.3 m away: the first demands exceed the thrust.
    assert not log.alloc_feasible[0] and log.alloc_margin[0] < 0
    assert log.events[0][1] == "WARN" and "saturated" in log.events[0][2]
    assert log.events[-1][2] == "exit: completed"
    # Every command stayed finite and inside the limits while saturated (the commands the
    # plant got: the tilt angles within the hinge ranges, the rotor speeds within the thrust
    # limit).
    geometry = log.extra["geometry"]
    for name in ("servo_command", "push_command", "rotor_speed"):
        assert np.isfinite(getattr(log, name)).all(), name
    assert np.abs(log.servo_command).max() <= np.pi / 2
    assert np.abs(log.push_command).max() <= np.pi / 2
    thrust = geometry.kf * log.rotor_speed**2
    assert thrust.min() >= 0 and thrust.max() <= geometry.thrust_max.max() * (1 + 1e-12)
    # The measured gimbal angles can pass a stop by the stop's compliance only (4 ms).
    assert np.abs(log.servo).max() <= np.pi / 2 + 0.15


def test_fly_mujoco_writes_a_valid_rrd_and_metrics(tmp_path, capsys):
    rrd, mpath = tmp_path / "f.rrd", tmp_path / "m.json"
    code = main(["fly", "--plant", "mujoco", "--controller", "aftnc", "--duration", "0.4",
                 "--rrd", str(rrd), "--metrics", str(mpath)])
    assert code == 0
    m = json.loads(mpath.read_text())
    assert m["plant"] == "mujoco" and "saturated_fraction" in m and "allocation_margin_min" in m
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True,
                            text=True)
    assert verify.returncode == 0, verify.stderr
    times, values = read_series(rrd, "/plots/attitude/phi")
    assert times.size == 401 and values.shape[0] == 401  # one row per control step
    np.testing.assert_array_equal(times, np.round(np.arange(401) * 1e-3 * 1e9).astype(np.int64))
    summary = summarise_rrd(rrd)
    assert summary  # read back from the file, headless
    capsys.readouterr()
    assert main(["inspect", str(rrd)]) == 0
    assert str(rrd) in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["fly", "--rrd", "/no/such/dir/f.rrd"], "--rrd '/no/such/dir/f.rrd'"),
    (["inspect", "/no/such/file.rrd"], "/no/such/file.rrd"),
])
def test_flight_cli_errors(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err
