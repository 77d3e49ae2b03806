"""Rotor faults in flight: the reference governor's entry and exit, the fault detector on known
silent failures, the fault metrics, the fault options as run-config fields."""

import json
import math

import numpy as np
import pytest

from tiltquad.allocation import Allocator
from tiltquad.cli import main
from tiltquad.config import RunConfig, build, rotor_fault_defaults
from tiltquad.control import make_controller
from tiltquad.faults import FaultSchedule, RotorDegradation, RotorFailure
from tiltquad.metrics import flight_metrics
from tiltquad.plants import MujocoPlant
from tiltquad.references import PAPER_REFERENCE, Hover, sample_block
from tiltquad.resilience import DetectorSettings, GovernorSettings
from tiltquad.resilience.governor import EVENTS, MISSION, RELEASING
from tiltquad.sim import simulate

LIFT_FLOOR = 1.1  # m g, the command line's default with a rotor fault


def _fly(duration, *faults, reference=PAPER_REFERENCE, governor=None, detector=None):
    plant = MujocoPlant()
    weight = plant.params.mass * float(np.linalg.norm(plant.params.gravity))
    allocator = Allocator(plant.model, lift_floor=LIFT_FLOOR * weight)
    log = simulate(plant, make_controller("aftnc", plant.params, dt=plant.dt), duration,
                   reference=reference, allocator=allocator, plant_name="mujoco",
                   faults=FaultSchedule.of(*faults), governor=governor, detector=detector)
    return log, plant


def _event_times(log, text):
    return [t for t, _, msg in log.events if msg.startswith(text)]


def test_governor_engages_on_sustained_saturation_and_returns_to_the_mission():
    """The paper flight starts saturated (its first demands are out of reach): the governor
    engages after engage_after s of saturation in a row, levels roll and pitch (eta_d exactly
    0 once level), probes the mission only after release_after s of feasible answers, and
    flies the mission reference itself again (eta_d, xi_d the reference's samples)."""
    settings = GovernorSettings()
    log, plant = _fly(3.0, governor=settings)
    assert log.status == "completed"
    dt = plant.dt
    engaged = _event_times(log, EVENTS[1] + " (the demand out of reach)")
    level = _event_times(log, EVENTS[2])
    released = _event_times(log, EVENTS[RELEASING])
    mission = _event_times(log, EVENTS[MISSION])
    assert engaged and level and released and mission, log.events
    k_e = round(engaged[0] / dt)
    steps = round(settings.engage_after / dt)
    # Engaged on the verdicts of the steps before: all saturated.
    assert not log.alloc_feasible[k_e - steps:k_e].any()
    assert log.alloc_feasible[:k_e].sum() == 0  # no earlier run of feasible answers
    k_l, k_r, k_m = (round(x[0] / dt) for x in (level, released, mission))
    assert k_e < k_l < k_r < k_m
    assert (level[0] - engaged[0]) == pytest.approx(settings.blend_time, abs=2 * dt)
    np.testing.assert_array_equal(log.eta_d[k_l:k_r, :2], 0.0)  # from k_r on: blending back
    # The release follows release_after s of feasible answers (the last verdicts before it).
    assert log.alloc_feasible[k_r - round(settings.release_after / dt):k_r].all()
    # Back on the mission: the reference as sampled, to round-off.
    ref = sample_block(PAPER_REFERENCE, log.t[k_m + 1:])
    np.testing.assert_allclose(log.eta_d[k_m + 1:], ref[:, 0, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.xi_d[k_m + 1:], ref[:, 1, 0], rtol=0, atol=1e-12)
    # In between, the governed blend is in [0, 1] and the log shows it.
    blends = log.extra["governor"]
    assert blends.shape == (log.t.size, 3)
    assert (blends[:, :2] >= 0).all() and (blends[:, :2] <= 1).all()
    assert blends[k_l:k_r, 0].min() == 1.0 and blends[k_m + 1:, :2].max() == 0.0
    m = flight_metrics(log)
    assert "governor_active_fraction" not in m  # no fault: no fault metrics


def test_a_governor_that_never_engages_changes_nothing():
    """In a hover without a fault (no saturation) the governed reference is the mission's:
    the flight is the same as without a governor."""
    a, _ = _fly(0.8, reference=Hover())
    b, _ = _fly(0.8, reference=Hover(), governor=True)
    assert not any(msg.startswith("governor") for _, _, msg in b.events)
    for name in ("eta", "eta_d", "xi", "xi_d", "force", "torque", "thrust"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-12,
                                   err_msg=name)


def test_a_known_failure_tells_the_allocator_and_the_governor_at_once():
    log, plant = _fly(1.5, RotorFailure(2, 1.0), reference=Hover(), governor=True)
    assert log.status == "completed"
    told = [t for t, _, msg in log.events
            if msg.startswith("fault: rotor 2 failed") and "re-allocates over rotors 1, 3, 4"
            in msg]
    engaged = _event_times(log, EVENTS[1] + " (a rotor failure)")
    assert told == [1.0] and engaged == [pytest.approx(1.0, abs=plant.dt / 2)]
    assert not [t for t, _, msg in log.events if msg.startswith("governor") and t < 1.0]
    m = flight_metrics(log)
    assert m["detection_delay_s"] is None and m["detected_rotors"] == []
    assert m["rms_xi_post_fault"] is None  # the flight ends before t_f + 2 s
    assert m["min_altitude_above_floor"] > 0.3
    assert 0 < m["governor_active_fraction"] <= 0.5 / 1.5 + plant.dt


@pytest.mark.parametrize("rotor", [1, 3])
def test_the_detector_names_a_silent_failure_within_the_delay_bound(rotor):
    """A propeller lost in a hover, nobody told: the detector names that rotor within 0.2 s,
    the allocator re-allocates over the others and the governor engages then; nothing is
    detected before the failure."""
    t_f = 1.0
    log, plant = _fly(1.4, RotorFailure(rotor, t_f, silent=True), reference=Hover(),
                      governor=True, detector=True)
    detections = log.extra["detections"]
    assert [r for _, r in detections] == [rotor], log.events
    t_d = detections[0][0]
    assert t_f < t_d <= t_f + 0.2
    healthy = ", ".join(str(i) for i in range(1, 5) if i != rotor)
    assert any(t == t_d and msg.startswith(f"detector: rotor {rotor} lost its thrust")
               and msg.endswith(f"re-allocates over rotors {healthy}")
               for t, _, msg in log.events)
    assert _event_times(log, EVENTS[1] + " (a rotor failure)") == [pytest.approx(t_d)]
    m = flight_metrics(log)
    assert m["detection_delay_s"] == pytest.approx(t_d - t_f)
    assert m["detected_rotors"] == [rotor]
    # The loss estimate logged per step: near 1 (all the thrust lost) at the detection.
    k = round(t_d / plant.dt) - 1
    assert log.extra["detector"][k, 0] >= DetectorSettings().loss


def test_the_detector_does_not_alarm_on_the_saturated_start_or_a_partial_loss():
    """The paper flight's saturated start, and a rotor at 50 % (a partial loss, below the
    detector's loss threshold): nothing declared lost; at most the partial loss reported,
    naming rotor 4, no earlier than its persistence after the degradation."""
    log, _ = _fly(1.5, RotorDegradation(4, 0.8, 0.5), governor=True, detector=True)
    assert log.status == "completed"
    assert log.extra["detections"] == []
    settings = DetectorSettings()
    for t, _, msg in log.events:
        if msg.startswith("detector"):
            assert msg.startswith("detector: rotor 4 gives about ") and "partial loss" in msg
            fraction = 1.0 - float(msg.split("about ")[1].split()[0])  # the lost fraction
            assert settings.degraded <= fraction < settings.loss
            assert t >= 0.8 + settings.persist_degraded
    assert log.extra["faults"] == [{"kind": "degradation", "rotor": 4, "t": 0.8,
                                    "fraction": 0.5}]


def test_degrade_rotor_scales_the_thrust_of_its_spin_speed():
    """`MujocoPlant.degrade_rotor`: the thrust is the fraction of the spin speed's k_f w^2,
    at once and on the next steps; the motor still follows its command (the same speed as
    the healthy rotors with the same command)."""
    plant = MujocoPlant()
    plant.reset()
    command = plant.hover_command()
    for _ in range(100):
        plant.step(command)
    geo = plant.geometry

    def full() -> np.ndarray:
        w = plant.data.qvel[geo.spin_dofadr]
        return np.minimum(geo.kf * w**2, geo.thrust_max)

    plant.degrade_rotor(2, 0.25)
    np.testing.assert_allclose(plant.thrust_fractions, [1, 1, 0.25, 1])
    np.testing.assert_allclose(plant.thrust, full() * [1, 1, 0.25, 1], rtol=1e-12)
    for _ in range(20):
        plant.step(command)
    # The table holds the thrust of the last physics step's speeds: within the change of
    # k_f w^2 over one step (a steady command: well under 1 %).
    np.testing.assert_allclose(plant.thrust, full() * [1, 1, 0.25, 1], rtol=1e-2)
    w = np.abs(plant.data.qvel[geo.spin_dofadr])
    assert w[2] == pytest.approx(w[0], rel=0.05)
    with pytest.raises(ValueError, match="thrust fraction"):
        plant.degrade_rotor(0, 1.5)


# --------------------------------------------------------------------------------------------
# The options as run-config fields


@pytest.mark.parametrize("faults, expected", [
    ((), (False, False)),
    (("fail-rotor 1@10",), (True, False)),
    (("fail-rotor 1@10:silent",), (True, True)),
    (("degrade-rotor 2@5:0.5",), (True, True)),
    (("stuck-servo push3@5",), (False, False)),
])
def test_governor_and_detector_defaults(faults, expected):
    config = RunConfig(duration=20.0, faults=faults)
    assert rotor_fault_defaults(config, config.fault_schedule()) == expected
    off = config.replace(governor=False, detector=False)
    assert rotor_fault_defaults(off, off.fault_schedule()) == (False, False)
    on = config.replace(governor=True, detector=True)
    assert rotor_fault_defaults(on, on.fault_schedule()) == (True, True)


def test_fault_fields_round_trip_and_build():
    config = RunConfig(duration=2.0, faults=("fail-rotor 1@1:silent", "degrade-rotor 3@1:0.25"),
                       governor=False)
    back = RunConfig.from_json(config.to_json())
    assert back == config and back.id == config.id
    assert back.id != config.replace(governor=None).id
    flight = build(config)
    assert flight.governor is None and isinstance(flight.detector, DetectorSettings)
    kinds = [type(f).__name__ for f in flight.faults.faults]
    assert kinds == ["RotorFailure", "RotorDegradation"] and flight.faults.faults[0].silent
    assert flight.allocator.lift_floor is not None  # the default floor with a rotor fault


@pytest.mark.parametrize("field, value, match", [
    ("governor", "on", "governor: must be true, false or null"),
    ("detector", 1, "detector: must be true, false or null"),
])
def test_bad_switch_fields(field, value, match):
    with pytest.raises(ValueError, match=match):
        RunConfig(**{field: value})


def test_fly_silent_failure_writes_the_fault_metrics(tmp_path, capsys):
    path = tmp_path / "m.json"
    code = main(["fly", "--reference", "hover", "--duration", "1.3", "--fail-rotor",
                 "4@1:silent", "--metrics", str(path)])
    assert code == 0
    m = json.loads(path.read_text())
    assert m["config"]["faults"] == ["fail-rotor 4@1:silent"]
    assert m["config"]["governor"] is None and m["config"]["detector"] is None
    assert m["detected_rotors"] == [4] and 0 < m["detection_delay_s"] <= 0.2
    assert math.isfinite(m["min_altitude_above_floor"])
    assert "detector: rotor 4 lost its thrust" in capsys.readouterr().out


def test_the_fault_study_spec_is_the_fault_table():
    from pathlib import Path

    from tiltquad.campaign import load_spec, parse_spec
    from tiltquad.cli.faults import CASES, fault_spec

    example = load_spec(Path(__file__).parents[1] / "examples" / "fault_study.toml")
    table = parse_spec(fault_spec(["aftnc", "anc"], "paper", 20.0, 10.0))
    assert len(table.runs) == 2 * len(CASES)
    assert sorted((r.controller, r.faults) for r in example.runs) == sorted(
        (r.controller, r.faults) for r in table.runs)


def test_faults_command_writes_the_table(tmp_path, capsys):
    out = tmp_path / "faults"
    code = main(["faults", "--controller", "anc", "--duration", "0.3", "--at", "0.1",
                 "--jobs", "1", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    data = json.loads((out / "faults.json").read_text())
    from tiltquad.cli.faults import CASES

    assert [e["case"] for e in data["runs"]] == [name for name, _ in CASES]
    assert all(e["controller"] == "anc" for e in data["runs"])
    silent = [e for e in data["runs"] if e["case"].endswith("silent")]
    assert all(e["detection_delay_s"] is None or 0 < e["detection_delay_s"] <= 0.2
               for e in silent)
    text = (out / "faults.txt").read_text()
    assert text.splitlines()[0] in printed and "rotors 1+3 (opposite)" in text
    assert (out / "faults.png").stat().st_size > 0 and (out / "results.parquet").exists()


def test_aftnc_keeps_its_hover_through_a_known_rotor_failure(monkeypatch):
    """Rotor 1 fails at 4 s of a hover (a failure time at which AFTNC without its roll/pitch
    anti-windup slid 0.6 m off within 0.8 s and 5-9 m later): with it the position error
    stays within a quarter of the rotor arm (the pivots' distance from the centre, read from
    the model) for the 2 s after the failure, and the attitude within 0.2 rad."""
    from tiltquad.allocation import priority
    from tiltquad.model import rotor_geometry

    # The anti-windup under the strict failure priorities (the flight it was measured on; with
    # the roll/pitch-for-force trade docs/reliability.md gives its numbers).
    monkeypatch.setattr(priority, "TRADE_WEIGHT", priority.ROLL_PITCH_WEIGHT)
    t_f = 4.0
    log, plant = _fly(t_f + 2.0, RotorFailure(1, t_f), reference=Hover(), governor=True)
    arm = float(np.linalg.norm(rotor_geometry(plant.model).position, axis=1).min())
    assert log.status == "completed", log.message
    after = log.t >= t_f
    error = np.linalg.norm(log.xi - log.xi_d, axis=1)[after]
    assert error.max() < 0.25 * arm, error.max()
    assert np.abs(log.eta - log.eta_d)[after].max() < 0.2


def test_trade_weight_and_force_clip():
    """W_t of the failure priorities' trade QP (d'): TRADE_WEIGHT level, / cos^4 of the tilt,
    the strict ROLL_PITCH_WEIGHT at most (and from tilts beyond 90 deg); the force clip keeps
    the direction."""
    from tiltquad import frames
    from tiltquad.allocation import priority as pr

    assert pr.trade_weight(None) == pr.TRADE_WEIGHT
    assert pr.trade_weight(np.array([0.0, 0.0, 1.0])) == pytest.approx(pr.TRADE_WEIGHT)
    for phi, theta in ((0.5, 0.0), (0.3, -0.6), (-0.9, -0.9)):
        up = frames.rot_e2b(np.array([phi, theta, 0.7]))[:, 2]
        c = math.cos(phi) * math.cos(theta)  # the up axis' body z
        assert pr.trade_weight(up) == pytest.approx(pr.TRADE_WEIGHT / c ** 4, rel=1e-12)
    for up in ([0.995, 0.0, 0.0999], [1.0, 0.0, 0.0], [0.0, 0.6, -0.8]):
        assert pr.trade_weight(np.array(up)) == pr.ROLL_PITCH_WEIGHT
    w = np.array([300.0, -400.0, 0.0, 0.1, 0.2, 0.3])
    clipped = pr.clipped_force(w, 50.0)
    assert np.linalg.norm(clipped[:3]) == pytest.approx(50.0, rel=1e-12)
    assert clipped[:3] == pytest.approx(w[:3] / 10.0, rel=1e-12)
    assert clipped[3:] == pytest.approx(w[3:], abs=0)
    assert pr.clipped_force(w, 600.0) is w


def _trade_cost(allocator, answer, wrench, up):
    """The objective of QP (d') (tiltquad.allocation.priority) at an answer, without the
    regularisation eps ||x||^2 (1e-6 N^2 per N^2 of thrust) and the continuity term."""
    from tiltquad.allocation import priority as pr

    a = allocator.wrench_matrix
    w_t = pr.trade_weight(up)
    u_c = pr.clipped_force(wrench, allocator._settings.tmax_sum)[:3]
    ach = a @ answer.f.reshape(-1)
    return 0.5 * (np.sum((ach[3:5] - wrench[3:5]) ** 2)
                  + (np.sum((ach[:3] - u_c) ** 2)
                     + pr.YAW_WEIGHT * (ach[5] - wrench[5]) ** 2) / w_t)


@pytest.mark.parametrize("failed", [0, 2], ids=["rotor1-failed", "rotor3-failed"])
def test_trade_gives_roll_pitch_torque_for_force(failed, monkeypatch):
    """Saturated demands with a rotor failed, nearly level: the trade's answer is no worse in
    its own objective than the strict priorities' answer (a point of the same feasible set:
    the lift floor row and the rotors' limits; to the regularisation's scale), keeps the lift
    floor, and where the strict answer meets the roll/pitch torque and gives up force, the
    trade gives up less force for some roll/pitch torque; an attainable demand is met exactly
    either way (the trade acts only when saturated)."""
    from tiltquad.allocation import priority as pr

    plant = MujocoPlant()
    weight = plant.params.mass * float(np.linalg.norm(plant.params.gravity))
    rng = np.random.default_rng(5 + failed)
    traded = 0
    for _ in range(40):
        eta = np.array([*rng.uniform(-0.3, 0.3, size=2), rng.uniform(-3, 3)])
        up = _up(eta)
        wrench = np.concatenate([up * weight * 1.2 + rng.normal(size=3) * 12,
                                 rng.normal(size=3) * 0.8])
        trade = Allocator(plant.model, lift_floor=1.1 * weight).allocate(
            wrench, failed={failed}, up=up)
        with monkeypatch.context() as m:
            m.setattr(pr, "TRADE_WEIGHT", pr.ROLL_PITCH_WEIGHT)
            strict = Allocator(plant.model, lift_floor=1.1 * weight).allocate(
                wrench, failed={failed}, up=up)
        if strict.feasible:
            assert trade.feasible
            assert np.abs(trade.residual).max() < 1e-6
            continue
        alloc = Allocator(plant.model, lift_floor=1.1 * weight)
        scale = 1e-6 * float(np.sum(strict.f ** 2)) + 1e-9
        assert (_trade_cost(alloc, trade, wrench, up)
                <= _trade_cost(alloc, strict, wrench, up) + scale)
        lift = min(float(up @ wrench[:3]), 1.1 * weight)
        assert float(up @ trade.achieved[:3]) >= min(lift, float(up @ strict.achieved[:3])) - 1e-6
        f_strict = np.linalg.norm(strict.residual[:3])
        if np.linalg.norm(strict.residual[3:5]) < 1e-6 and f_strict > 1.0:
            assert np.linalg.norm(trade.residual[:3]) < f_strict
            assert np.linalg.norm(trade.residual[3:5]) > 1e-4
            traded += 1
    assert traded >= 3


def _up(eta):
    from tiltquad import frames

    return frames.rot_e2b(eta)[:, 2]
