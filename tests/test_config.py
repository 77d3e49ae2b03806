"""A run as a config (tiltquad.config): the JSON document, its checks, what `build` makes of
each field, and `tiltquad fly` built from one (--metrics and the .rrd carry it, --config
replays it)."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from tiltquad import rerun_log
from tiltquad.cli import FAULT_LIFT_FLOOR, main
from tiltquad.config import ConfigError, RunConfig, build, run, scaled_uncertainty
from tiltquad.faults import Gust, RotorFailure, SensorNoise, StuckJoint
from tiltquad.uncertainty import Uncertainty

#: Metrics that time the computer, not the flight.
TIMING = ("wall_s", "realtime_factor")

FULL = RunConfig(
    plant="mujoco", variant="ideal", integrator="implicitfast", controller="anc",
    reference="figure8", duration=3.5,
    dt=0.002, seed=7, xi0=(0.1, -0.2, 0.3), eta0=(0.05, 0.0, -0.1), inertia_scale=0.5,
    rot_damping_scale=2.0, trans_damping_scale=0.0, sensor_noise=(0.001, 0.002, 0.003, 0.004),
    gusts=("3,0,0@1-2",), faults=("fail-rotor 2@1.5", "stuck-servo push3@2"),
    gains={"rot.k1": 0.6, "tra.beta": 0.97, "rot.nodes": 64}, lift_floor=1.2,
    log_window=1.0, windows=((1.0, 3.0),))


def test_json_round_trip_keeps_every_field_and_the_id():
    text = FULL.to_json()
    back = RunConfig.from_json(text)
    assert back == FULL and back.id == FULL.id and back.to_json() == text
    data = json.loads(text)
    assert data["format"] == 1
    assert data["gains"] == {"rot.k1": [0.6, 0.6, 0.6], "rot.nodes": 64, "tra.beta": 0.97}
    assert data["faults"] == ["fail-rotor 2@1.5", "stuck-servo push3@2"]
    # The defaults are tiltquad fly's; a missing key takes its default.
    assert RunConfig.from_json("{}") == RunConfig()
    assert RunConfig().variant == "realistic" and RunConfig(plant="paper").variant is None
    # The id depends on the flight only: 2 and 2.0 are the same duration.
    assert RunConfig(duration=2).id == RunConfig(duration=2.0).id != RunConfig(duration=3).id


@pytest.mark.parametrize("data, key", [
    ({"durationn": 2}, "durationn"),
    ({"format": 2}, "format"),
    ({"plant": "gazebo"}, "plant"),
    ({"duration": -1}, "duration"),
    ({"duration": "2"}, "duration"),
    ({"seed": 1.5}, "seed"),
    ({"xi0": [0, 0]}, "xi0"),
    ({"eta0": [0, 0, float("nan")]}, "eta0"),
    ({"inertia_scale": -0.1}, "inertia_scale"),
    ({"sensor_noise": [0.1]}, "sensor_noise"),
    ({"sensor_noise": [-0.1, 0.0]}, "sensor_noise"),
    ({"gusts": ["3,0@1-2"]}, "gusts[0]"),
    ({"faults": ["fail-rotor 2at10"]}, "faults[0]"),
    ({"faults": ["explode 2@10"]}, "faults[0]"),
    ({"gains": {"rot.k9": 1.0}}, "gains.rot.k9"),
    ({"gains": {"tra.beta": 1.5}}, "gains"),
    ({"plant": "paper", "variant": "ideal"}, "variant"),
    ({"integrator": "rk5"}, "integrator"),
    ({"plant": "paper", "integrator": "euler"}, "integrator"),
    ({"plant": "paper", "lift_floor": 1.1}, "lift_floor"),
    ({"windows": [[3, 2]]}, "windows[0]"),
])
def test_bad_keys_and_values_are_one_line_naming_the_key(data, key):
    with pytest.raises(ConfigError) as info:
        RunConfig.from_json(json.dumps(data))
    assert info.value.key == key
    assert str(info.value).startswith(f"{key}: ") and "\n" not in str(info.value)


def test_uncertainty_scales_multiply_tables_1_and_2():
    paper = Uncertainty()
    assert scaled_uncertainty(1.0, 1.0, 1.0) is None  # the plants' default: Tables 1-2
    none = scaled_uncertainty(0.0, 0.0, 0.0)
    t = np.linspace(0.0, 10.0, 101)
    nominal = np.array([0.02, 0.03, 0.04])
    np.testing.assert_allclose(none.inertia(t, nominal), np.tile(nominal, (101, 1)), atol=0)
    np.testing.assert_allclose(none.rot_damping(t), 0.0, atol=0)
    np.testing.assert_allclose(none.trans_damping(t), 0.0, atol=0)
    u = scaled_uncertainty(0.5, 2.0, 3.0)
    np.testing.assert_allclose(u.inertia_variation(t), 0.5 * paper.inertia_variation(t),
                               rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(u.rot_damping(t), 2.0 * paper.rot_damping(t), rtol=1e-15)
    np.testing.assert_allclose(u.trans_damping(t), 3.0 * paper.trans_damping(t), rtol=1e-15)


def test_build_gives_each_field_to_its_object():
    flight = build(FULL)
    plant, config = flight.plant, FULL
    assert plant.dt == 0.002 and flight.controller.dt == 0.002
    assert plant.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert build(RunConfig(duration=2.0)).plant.model.opt.integrator == (
        mujoco.mjtIntegrator.mjINT_RK4)
    state = plant.reset()
    np.testing.assert_allclose(state.xi, config.xi0, atol=1e-12)
    np.testing.assert_allclose(state.eta, config.eta0, atol=1e-12)
    assert plant.uncertainty == scaled_uncertainty(0.5, 2.0, 0.0)
    assert flight.controller.rotational.gains.k1 == (0.6, 0.6, 0.6)
    assert flight.controller.rotational.gains.nodes == 64
    assert flight.controller.translational.gains.beta == 0.97
    assert flight.faults.faults == (RotorFailure(2, 1.5), StuckJoint("push3", 2.0),
                                    Gust((3.0, 0.0, 0.0), 1.0, 2.0),
                                    SensorNoise(0.001, 0.002, 0.003, 0.004))
    weight = plant.params.mass * float(np.linalg.norm(plant.params.gravity))
    assert flight.allocator.lift_floor == pytest.approx(1.2 * weight, rel=1e-12)
    # Without a lift floor given, a rotor failure turns on the default one.
    default = build(RunConfig(duration=2.0, faults=("fail-rotor 1@1",)))
    assert default.allocator.lift_floor == pytest.approx(FAULT_LIFT_FLOOR * weight, rel=1e-12)
    assert build(RunConfig(duration=2.0)).allocator.lift_floor is None


@pytest.mark.parametrize("config, text", [
    (RunConfig(duration=2.0, faults=("fail-rotor 5@1",)),
     "faults 'fail-rotor 5@1': rotor failure: rotor 5 out of range 1..4"),
    (RunConfig(duration=2.0, gusts=("1,0,0@3-4",)), "gusts '1,0,0@3-4': gust"),
    (RunConfig(plant="paper", gusts=("1,0,0@1-2",)), "needs the MuJoCo plant"),
    (RunConfig(dt=0.0015), "dt 0.0015 s must be a positive integer multiple"),
    (RunConfig(model="/no/such/model.xml"), "model: no MJCF model file at /no/such/model.xml"),
    (RunConfig(plant="paper", reference="/no/such/poses.csv"), "reference: "),
])
def test_build_refuses_what_needs_the_plant_naming_the_field(config, text):
    with pytest.raises(ValueError) as info:
        build(config)
    assert text in str(info.value) and "\n" not in str(info.value)


def test_fly_writes_its_config_and_replays_it_to_the_same_metrics(tmp_path, capsys):
    first, replay, rrd = tmp_path / "m.json", tmp_path / "r.json", tmp_path / "f.rrd"
    argv = ["fly", "--plant", "paper", "--controller", "aftnc", "--duration", "0.3", "--seed",
            "4", "--xi0", "0.1,0,-0.1", "--eta0", "0,0.05,0", "--uncertainty-scale", "0.5",
            "--gain", "rot.nodes=64", "--sensor-noise", "0.001,0.002", "--metrics", str(first),
            "--rrd", str(rrd)]
    assert main(argv) == 0
    m = json.loads(first.read_text())
    config = RunConfig.from_dict(m["config"])
    assert config == RunConfig(plant="paper", controller="aftnc", duration=0.3, seed=4,
                               xi0=(0.1, 0.0, -0.1), eta0=(0.0, 0.05, 0.0), inertia_scale=0.5,
                               rot_damping_scale=0.5, trans_damping_scale=0.5,
                               gains={"rot.nodes": 64}, sensor_noise=(0.001, 0.002))
    # The .rrd carries the same config.
    flight = rerun_log.summarise_rrd(rrd)["flight"]
    assert RunConfig.from_json(flight["config"]) == config
    path = tmp_path / "run.json"
    path.write_text(config.to_json())
    capsys.readouterr()
    # The same computation on the same machine: the same numbers; from the config file or
    # from the metrics file.
    for source in (path, first):
        assert main(["fly", "--config", str(source), "--metrics", str(replay)]) == 0
        again = json.loads(replay.read_text())
        assert {k: v for k, v in again.items() if k not in TIMING} == {
            k: v for k, v in m.items() if k not in TIMING}
    # And `run` flies the same flight.
    _, metrics = run(config)
    assert metrics["rms_xi_0_2"] is None and metrics["status"] == "completed"
    assert metrics["f2_err_rms_last5"] == m["f2_err_rms_last5"]


@pytest.mark.parametrize("extra, text", [
    (["--duration", "5"], "--duration cannot be given with it"),
    (["--seed=3", "--gust", "1,0,0@0-1"], "--gust, --seed cannot be given with it"),
])
def test_config_with_flight_options_is_refused(extra, text, tmp_path, capsys):
    path = tmp_path / "run.json"
    path.write_text(RunConfig(plant="paper", duration=0.1).to_json())
    assert main(["fly", "--config", str(path), *extra]) == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1


def test_config_file_errors_name_the_file_and_the_key(tmp_path, capsys):
    path = tmp_path / "run.json"
    path.write_text('{"plant": "paper", "durations": 2}')
    assert main(["fly", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"--config '{path}': durations: unknown key" in err and err.count("\n") == 1
    assert main(["fly", "--config", str(tmp_path / "none.json")]) == 2
    assert "--config: cannot read" in capsys.readouterr().err


def test_window_metrics_follow_the_window_rule():
    config = RunConfig(plant="paper", controller="anc", duration=1.0,
                       windows=((0.5, 1.0), (0.5, 2.0)))
    log, m = run(config)
    sel = (log.t >= 0.5 - 1e-9) & (log.t <= 1.0 + 1e-9)
    want = np.sqrt(np.mean((log.xi - log.xi_d)[sel] ** 2, axis=0))
    np.testing.assert_allclose(m["rms_xi_0.5_1"], want, rtol=1e-12)
    assert m["rms_xi_0.5_2"] is None and m["rms_eta_0.5_2"] is None
    assert not math.isnan(m["rms_eta_0.5_1"][0])
