"""Flight metrics: tracking RMS over time windows, estimation errors of the networks, weight
and leakage norms, and the Remark 1 excitation check at the end of the run.

The metrics object (a plain dict, JSON-ready: NaN becomes None) is the contract of
`tiltquad fly --metrics` and `tiltquad compare`; keys:

    status, message, controller, plant, seed, duration_s, wall_s, realtime_factor,
    rms_eta_0_2, rms_eta_2_5, rms_eta_5_20      (3 values, rad: RMS of eta - eta_d per axis)
    rms_xi_0_2,  rms_xi_2_5,  rms_xi_5_20       (3 values, m)
    f13_err_rms_last5, f2_err_rms_last5         (3 values: RMS of estimate - true, last 5 s)
    w_c_norm_end, w_b_norm_end                  (|W_hat_c|, |W_hat_b| at the end, Frobenius)
    l1_norm_mean_last5, l2_norm_mean_last5      (mean |L1|, |L2| over the last 5 s)
    p1_lambda_min_end, p1_excited_rank_end, p2_lambda_min_end, p2_excited_rank_end
    saturated_fraction, allocation_margin_min   (MuJoCo runs through the allocator only: the
                                                 fraction of control steps whose demand was
                                                 out of reach, and the least margin)

With a rotor fault (`tiltquad.faults.RotorFailure`, `tiltquad.faults.RotorDegradation`) on
the flight, at t_f the first one's start:

    rms_eta_post_fault, rms_xi_post_fault       (3 values, rad and m: RMS of eta - eta_d and
                                                 xi - xi_d per axis over [t_f + 2 s, end], the
                                                 reference as governed: the log's eta_d, xi_d)
    max_tilt_post_fault                         (rad: the largest |roll| or |pitch| after t_f)
    max_sink_rate_post_fault                    (m/s: the largest downward speed after t_f)
    detection_delay_s                           (s: from the first unannounced rotor fault to
                                                 the detector naming that rotor; None if there
                                                 is none or it was not found)
    detected_rotors                             (the rotors the detector named, 1-based; also
                                                 without a fault when a detector flew)
    governor_active_fraction                    (of the log's rows with the attitude reference
                                                 governed, roll/pitch or yaw blend > 0; 0
                                                 without a governor)
    min_altitude_above_floor                    (m: the lowest height of the centre of mass
                                                 above the floor plane; None without a floor)

A window [a, b] s is evaluated on the samples with a <= t <= b (so 5_20 of a 20 s run
includes the last sample), and only when the log holds rows from a to b: any other window is
None (JSON null), whether the flight ended before b (a 10 s flight has no 5_20, not the RMS of
its 5-10 s) or the log does not hold a (a ``log_window`` log keeps only the last rows). The
"last5" keys are the window [max(end - 5, 0), end] s under the same rule: they need the log
to hold the last 5 s of the flight (or all of a shorter flight).
`window_metrics` adds, for windows [a, b] s of your own (a campaign's ``windows``, e.g. the
time after a fault), rms_eta_A_B and rms_xi_A_B, and on MuJoCo runs through the allocator
saturated_fraction_A_B (of the steps in the window), torque_error_max_A_B and
force_error_max_A_B (N m, N: the largest |achieved - demanded| torque and force in it), under
the same rule.
saturated_fraction and allocation_margin_min cover every step flown (`FlightLog.stats`), also
with a ``log_window``. ANC has no P or L: those keys are None for it; a controller of your own
that does not log the built-ins' signals (`FlightLog.signals`) has None for the estimate,
weight and leakage keys.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .sim import FlightLog

#: Tracking windows (s) of the metrics contract.
WINDOWS = ((0.0, 2.0), (2.0, 5.0), (5.0, 20.0))


def _window(t: np.ndarray, a: float, b: float) -> np.ndarray:
    return (t >= a - 1e-9) & (t <= b + 1e-9)


def rms(x: np.ndarray, mask: np.ndarray | None = None) -> list[float] | None:
    """Per-column RMS of x (N, k) over the rows in mask; None if no row is selected."""
    sel = x if mask is None else x[mask]
    if sel.shape[0] == 0:
        return None
    return [float(v) for v in np.sqrt(np.mean(sel**2, axis=0))]


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


def covers(t: np.ndarray, a: float, b: float) -> bool:
    """Whether the log times ``t`` (s, increasing) hold rows from ``a`` to ``b`` s (to 1 ns):
    the rule every windowed metric is held to."""
    return bool(t.size) and float(t[0]) <= a + 1e-9 and float(t[-1]) >= b - 1e-9


def flight_metrics(log: FlightLog) -> dict[str, Any]:
    """The metrics object of one flight (see the module docstring)."""
    t = log.t
    end = log.duration_s
    m: dict[str, Any] = {
        "status": log.status,
        "message": log.message,
        "controller": log.controller,
        "plant": log.plant,
        "seed": log.seed,
        "duration_s": end,
        "wall_s": log.wall_s,
        "realtime_factor": end / log.wall_s if log.wall_s > 0 else None,
    }
    eta_err, xi_err = log.eta - log.eta_d, log.xi - log.xi_d
    for a, b in WINDOWS:
        key = f"{a:g}_{b:g}"
        held = covers(t, a, b)
        mask = _window(t, a, b)
        m[f"rms_eta_{key}"] = rms(eta_err, mask) if held else None
        m[f"rms_xi_{key}"] = rms(xi_err, mask) if held else None
    held5 = covers(t, max(end - 5.0, 0.0), end)
    last5 = (t >= end - 5.0 - 1e-9) & held5
    def error(hat: np.ndarray | None, true: np.ndarray | None) -> list[float] | None:
        return None if hat is None or true is None else rms(hat - true, last5)

    def end_of(x: np.ndarray | None) -> float | None:
        return None if x is None or not x.size else float(x[-1])

    def mean_last5(x: np.ndarray | None) -> float | None:
        return float(np.mean(x[last5])) if held5 and x is not None else None

    # The estimates, norms and P of the built-in controllers (None for a controller that
    # does not log them, docs/flight-loop.md).
    m["f13_err_rms_last5"] = error(log.f13_hat, log.f13_true)
    m["f2_err_rms_last5"] = error(log.f2_hat, log.f2_true)
    m["w_c_norm_end"] = end_of(log.w_c_norm)
    m["w_b_norm_end"] = end_of(log.w_b_norm)
    m["l1_norm_mean_last5"] = mean_last5(log.l1_norm)
    m["l2_norm_mean_last5"] = mean_last5(log.l2_norm)
    for p in ("p1", "p2"):
        lam, rank = getattr(log, f"{p}_lambda_min"), getattr(log, f"{p}_rank")
        m[f"{p}_lambda_min_end"] = float(lam[-1]) if lam.size else None
        m[f"{p}_excited_rank_end"] = int(rank[-1]) if rank.size and rank[-1] >= 0 else None
    m.update(fault_metrics(log))
    if log.alloc_margin is not None:
        stats = log.stats
        if "saturated_steps" in stats:  # every step flown (a log_window keeps fewer rows)
            m["saturated_fraction"] = stats["saturated_steps"] / max(stats["rows_flown"], 1)
            margin = stats["alloc_margin_min"]
            m["allocation_margin_min"] = math.nan if margin is None else float(margin)
        else:  # a log built by hand, without the statistics of simulate
            m["saturated_fraction"] = float(np.mean(~log.alloc_feasible.astype(bool)))
            m["allocation_margin_min"] = float(np.nanmin(log.alloc_margin))
    return {k: _clean(v) for k, v in m.items()}


#: Seconds after the fault where the post-fault RMS window starts.
POST_FAULT_DELAY = 2.0


def fault_metrics(log: FlightLog) -> dict[str, Any]:
    """The rotor-fault keys of the metrics (module docstring); {} for a flight without a rotor
    fault (``log.extra["faults"]``, `tiltquad.sim.simulate`)."""
    faults = log.extra.get("faults") or []
    detections = log.extra.get("detections") or []
    if not faults:  # a detector without a fault: what it named (a false alarm)
        return ({"detected_rotors": [int(r) for _, r in detections]}
                if log.extra.get("detector") is not None else {})
    t = log.t
    end = log.duration_s
    t_f = min(f["t"] for f in faults)
    a = t_f + POST_FAULT_DELAY
    held = end >= a - 1e-9 and covers(t, a, end)
    mask = _window(t, a, end)
    after = t >= t_f - 1e-9
    m: dict[str, Any] = {
        "rms_eta_post_fault": rms(log.eta - log.eta_d, mask) if held else None,
        "rms_xi_post_fault": rms(log.xi - log.xi_d, mask) if held else None,
        "max_tilt_post_fault": (float(np.nanmax(np.abs(log.eta[after, :2])))
                                if after.any() else None),
        "max_sink_rate_post_fault": (float(max(0.0, np.nanmax(-log.xi_dot[after, 2])))
                                     if after.any() else None),
    }
    silent = [f for f in faults if f["kind"] != "failure"]
    delay = None
    if silent:
        first = min(silent, key=lambda f: f["t"])
        found = [tt for tt, rotor in detections if rotor == first["rotor"] and tt >= first["t"]]
        delay = min(found) - first["t"] if found else None
    m["detection_delay_s"] = delay
    m["detected_rotors"] = [int(rotor) for _, rotor in detections]
    gov = log.extra.get("governor")
    m["governor_active_fraction"] = (float(np.mean((gov[:, 0] > 0) | (gov[:, 1] > 0)))
                                     if gov is not None and len(gov) else 0.0)
    floor = log.extra.get("floor_z")
    m["min_altitude_above_floor"] = (None if floor is None
                                     else float(np.nanmin(log.xi[:, 2])) - floor)
    return m


def window_metrics(log: FlightLog, windows: tuple[tuple[float, float], ...]) -> dict[str, Any]:
    """The tracking RMS (3 values each, rad and m) and the allocation saturation of ``log``
    over each window [a, b] s of ``windows`` (module docstring); None where the log does not
    hold the window."""
    t = log.t
    m: dict[str, Any] = {}
    for a, b in windows:
        key = f"{a:g}_{b:g}"
        held = covers(t, a, b)
        mask = _window(t, a, b)
        m[f"rms_eta_{key}"] = rms(log.eta - log.eta_d, mask) if held else None
        m[f"rms_xi_{key}"] = rms(log.xi - log.xi_d, mask) if held else None
        if log.alloc_margin is None:
            continue
        flown = mask & np.isfinite(log.alloc_margin)
        sat = flown & ~log.alloc_feasible.astype(bool)
        res = log.alloc_residual[sat] if sat.any() else np.zeros((1, 6))
        m[f"saturated_fraction_{key}"] = (float(sat.sum() / flown.sum())
                                           if held and flown.any() else None)
        m[f"torque_error_max_{key}"] = (float(np.linalg.norm(res[:, 3:], axis=1).max())
                                        if held else None)
        m[f"force_error_max_{key}"] = (float(np.linalg.norm(res[:, :3], axis=1).max())
                                       if held else None)
    return {k: _clean(v) for k, v in m.items()}
