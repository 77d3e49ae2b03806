"""The metrics contract and the `tiltquad` command (fly, compare)."""

import json

import numpy as np
import pytest

from tiltquad.cli import main
from tiltquad.metrics import flight_metrics
from tiltquad.sim import EXCITATION_EVERY, FlightLog

CONTRACT = {
    "status", "duration_s", "wall_s", "rms_eta_0_2", "rms_eta_2_5", "rms_eta_5_20",
    "rms_xi_0_2", "rms_xi_2_5", "rms_xi_5_20", "f13_err_rms_last5", "f2_err_rms_last5",
    "w_c_norm_end", "w_b_norm_end", "l1_norm_mean_last5", "l2_norm_mean_last5",
    "p1_lambda_min_end", "p1_excited_rank_end",
}


def _synthetic_log(duration=20.0, dt=1e-3):
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    ne = n // EXCITATION_EVERY + 1
    z = np.zeros((n, 3))
    # eta - eta_d = [A, 0, 2A] in each window with A = 1, 0.1, 0.01 -> RMS exactly A.
    amp = np.where(t <= 2, 1.0, np.where(t <= 5, 0.1, 0.01))
    err = np.stack([amp, 0 * amp, 2 * amp], axis=1)
    signals = dict(
        alpha1=z, alpha1_dot=z, alpha2_dot=z, f13_hat=z + 0.5, f13_true=z.copy(),
        f2_hat=z.copy(), f2_true=z + np.array([1.0, 2.0, 3.0]), w_c_norm=np.linspace(0, 1, n),
        w_b_norm=np.full(n, 2.0), l1_norm=np.where(t >= 15, 3.0, 100.0), l2_norm=np.ones(n))
    return FlightLog(
        controller="aftnc", plant="paper", seed=0, dt=dt, t=t, eta=err.copy(), eta_d=z.copy(),
        eta_dot=z, xi=-err, xi_d=z.copy(), xi_dot=z, force=z, torque=z, signals=signals,
        exc_t=np.arange(ne) * dt * EXCITATION_EVERY, p1_lambda_min=np.zeros(ne),
        p1_rank=np.full(ne, 5), p2_lambda_min=np.zeros(ne), p2_rank=np.full(ne, 3), wall_s=2.0,
    )


def test_metrics_windows_and_values():
    m = flight_metrics(_synthetic_log())
    # Boundary samples t = 2 and t = 5 belong to both neighbouring windows.
    assert m["rms_eta_0_2"] == pytest.approx([1.0, 0.0, 2.0])
    late = np.sqrt((0.1**2 + 15000 * 0.01**2) / 15001)  # t = 5 itself carries 0.1
    assert m["rms_eta_5_20"] == pytest.approx([late, 0.0, 2 * late], rel=1e-9)
    assert m["rms_xi_5_20"] == pytest.approx([late, 0.0, 2 * late], rel=1e-9)
    assert m["rms_eta_2_5"][0] == pytest.approx(np.sqrt((1 + 3000 * 0.01) / 3001), rel=1e-9)
    assert m["f13_err_rms_last5"] == pytest.approx([0.5, 0.5, 0.5])
    assert m["f2_err_rms_last5"] == pytest.approx([1.0, 2.0, 3.0])
    assert m["w_c_norm_end"] == 1.0 and m["w_b_norm_end"] == 2.0
    assert m["l1_norm_mean_last5"] == 3.0
    assert m["p1_excited_rank_end"] == 5 and m["p1_lambda_min_end"] == 0.0
    assert m["realtime_factor"] == pytest.approx(10.0)
    assert CONTRACT <= set(m)


def test_window_not_reached_is_none():
    m = flight_metrics(_synthetic_log(duration=3.0))
    assert m["rms_eta_5_20"] is None and m["rms_eta_2_5"] is None
    assert m["rms_eta_0_2"] == pytest.approx([1.0, 0.0, 2.0])


def test_window_the_flight_does_not_cover_is_none():
    # A 10 s flight covers 0-2 s and 2-5 s, not 5-20 s: no RMS of its 5-10 s fragment.
    m = flight_metrics(_synthetic_log(duration=10.0))
    assert m["rms_eta_5_20"] is None and m["rms_xi_5_20"] is None
    assert isinstance(m["rms_eta_2_5"], list) and isinstance(m["rms_xi_2_5"], list)
    assert m["rms_eta_2_5"][0] == pytest.approx(np.sqrt((1 + 3000 * 0.01) / 3001), rel=1e-9)
    # The last-5-s keys are the window 5-10 s, which this log holds.
    assert m["f13_err_rms_last5"] == pytest.approx([0.5, 0.5, 0.5])
    # A window that ends 1 ms past the last row is not covered either.
    m = flight_metrics(_synthetic_log(duration=4.999))
    assert m["rms_eta_2_5"] is None and m["rms_eta_0_2"] is not None


def test_fly_writes_the_metrics_contract(tmp_path, capsys):
    path = tmp_path / "m.json"
    assert main(["fly", "--plant", "paper", "--controller", "anc", "--duration", "0.3",
                 "--metrics", str(path)]) == 0
    m = json.loads(path.read_text())
    assert CONTRACT <= set(m)
    assert m["status"] == "completed" and m["duration_s"] == pytest.approx(0.3)
    assert m["controller"] == "anc" and m["l1_norm_mean_last5"] is None
    # A 0.3 s flight covers no tracking window: each is null in the JSON.
    assert all(m[f"rms_{v}_{w}"] is None for v in ("eta", "xi") for w in ("0_2", "2_5", "5_20"))
    assert m["f13_err_rms_last5"] is not None  # the whole of a flight shorter than 5 s
    assert "rms_eta_0_2" in capsys.readouterr().out


def test_compare_writes_metrics_and_eight_figures(tmp_path):
    out = tmp_path / "new" / "cmp"  # created with its parents
    assert main(["compare", "--plant", "paper", "--duration", "0.3", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) == {"aftnc", "anc"}
    assert m["aftnc"]["p1_excited_rank_end"] >= 1
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == 8 and all((out / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)


@pytest.mark.parametrize("argv, message", [
    (["fly", "--duration", "-1"], "--duration must be > 0 s, got -1"),
    (["fly", "--duration", "abc"], "--duration must be a number of seconds"),
    (["fly", "--seed", "-3"], "--seed must be a non-negative integer"),
    (["fly", "--controller", "pid"], "invalid choice: 'pid'"),
    (["fly", "--plant", "gazebo"], "invalid choice: 'gazebo'"),
    (["fly", "--metrics", "/no/such/folder/m.json"], "folder '/no/such/folder' does not exist"),
    (["compare", "--out", "/proc/version/out"], "'/proc/version' is not a folder"),
])
def test_bad_arguments_exit_2_with_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
