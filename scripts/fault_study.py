"""Fault study: the paper flight with each single rotor failing at t = 10 s, AFTNC and ANC.

    python scripts/fault_study.py [--out out/fault_study.json] [--jobs 2] [--duration 20]
                                  [--fail-time 10] [--rotors 1,2,3,4] [--controllers aftnc,anc]
                                  [--reference paper|track|hover] [--windows 12-20,10-20]
                                  [--lift-floor 1.1] [--no-floor] [--no-baseline] [--seed 0]

Each flight is `tiltquad fly --plant mujoco --fail-rotor I@10`: the paper's 20 s 6-DOF scenario
(Sect. 4) in MuJoCo through the allocator, rotor I (1-based, MJCF ``thrust{I}``) producing no
thrust from t = 10 s on and the allocator told (``failed={I-1}``). The allocator has a lift
floor of K m g (``--lift-floor K``, default 1.1 ~ (g + 1 m/s^2) / g, the reference's largest
vertical acceleration; 0: none, the torque-first allocation of `tiltquad fly`): a saturated
answer keeps that much lift along the world's up axis before it meets the torque
(docs/allocation.md, "The lift floor"). For each flight: the exit
status and time, and the tracking RMS after the failure over t in [12, 20] s and [10, 20] s
(|RMS| = the RMS of the error vector's norm: sqrt of the sum of the per-axis mean squares; rad
for eta, m for xi; "-" when the flight stopped before the window's end), the fraction of the
steps after the failure that the allocator saturated, and the largest torque and force errors
of those steps (the allocator meets the torque first). A baseline row per controller flies
without a fault. The table is printed and the rows written as JSON (atomically) to ``--out``.
``--reference track`` or ``hover`` flies the same study on a gentler reference (the paper's
needs, with any one rotor out, a wrench outside the attainable set over 19-49 % of the 20 s:
``allocation.check_trajectory(..., failed={i})``); ``--no-floor`` removes the floor.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from tiltquad.io import check_writable, write_json

WINDOWS = ((12.0, 20.0), (10.0, 20.0))


def reference(name: str):
    """'paper': Sect. 4's 6-DOF reference; 'track': the gentle hover-and-track reference of
    scripts/long_run.py; 'hover': hold the origin, level."""
    from tiltquad.references import PAPER_REFERENCE, Combined, Constant

    if name == "paper":
        return PAPER_REFERENCE
    if name == "hover":
        return Combined(Constant(), Constant())
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from long_run import hover_and_track

    return hover_and_track()


def fly_one(controller: str, rotor: int | None, fail_time: float, duration: float, seed: int,
            floor: bool, reference_name: str = "paper",
            windows: tuple[tuple[float, float], ...] = WINDOWS,
            lift_floor: float = 0.0) -> dict[str, Any]:
    """One flight; returns its row of the study (JSON-ready). ``lift_floor``: the allocator's
    lift floor as a multiple of the vehicle's weight m g (0: none)."""
    from tiltquad.allocation import Allocator
    from tiltquad.control import make_controller
    from tiltquad.faults import FaultSchedule, RotorFailure
    from tiltquad.plants import MujocoPlant
    from tiltquad.sim import simulate

    plant = MujocoPlant(scene=floor)
    weight = plant.params.mass * float(np.linalg.norm(plant.params.gravity))
    allocator = Allocator(plant.model, lift_floor=lift_floor * weight if lift_floor else None)
    ctrl = make_controller(controller, plant.params, dt=plant.dt, seed=seed)
    faults = FaultSchedule.of(RotorFailure(rotor, fail_time)) if rotor else None
    start = time.perf_counter()
    log = simulate(plant, ctrl, duration, reference=reference(reference_name),
                   allocator=allocator, seed=seed, plant_name="mujoco", faults=faults)
    row: dict[str, Any] = {
        "controller": controller, "rotor": rotor, "fail_time": fail_time if rotor else None,
        "lift_floor": lift_floor or None,
        "status": log.status, "message": log.message, "t_end": log.duration_s,
        "wall_s": time.perf_counter() - start,
    }
    for a, b in windows:
        rms = log.tracking_rms(a, min(b, duration))
        key = f"{a:g}_{b:g}"
        row[f"rms_eta_{key}"] = None if rms is None else rms[0].tolist()
        row[f"rms_xi_{key}"] = None if rms is None else rms[1].tolist()
    after = log.t >= fail_time - 1e-9
    flown = after & np.isfinite(log.alloc_margin)
    sat = flown & ~log.alloc_feasible
    row["steps_after_failure"] = int(flown.sum())
    row["saturated_fraction_after"] = float(sat.sum() / flown.sum()) if flown.any() else None
    res = log.alloc_residual[sat] if sat.any() else np.zeros((1, 6))
    row["torque_error_max_after"] = float(np.linalg.norm(res[:, 3:], axis=1).max())
    row["force_error_max_after"] = float(np.linalg.norm(res[:, :3], axis=1).max())
    row["events_after_failure"] = [list(e) for e in log.events if e[0] >= fail_time - 1e-9][:8]
    return row


def _norm(values: list[float] | None) -> str:
    return "-" if values is None else f"{float(np.linalg.norm(values)):.3g}"


def table(rows: list[dict[str, Any]], windows: tuple[tuple[float, float], ...] = WINDOWS) -> str:
    """The study as a fixed-width text table."""
    keys = [f"{a:g}_{b:g}" for a, b in windows]
    head = ["ctrl", "rotor", "status", "t_end s"]
    for key in keys:
        head += [f"|eta| {key.replace('_', '-')}", f"|xi| {key.replace('_', '-')}"]
    head += ["sat. after", "max tau err", "max F err"]
    lines = []
    for r in rows:
        sat = r["saturated_fraction_after"]
        cells = [r["controller"].upper(), str(r["rotor"] or "none"), r["status"],
                 f"{r['t_end']:.2f}"]
        for key in keys:
            cells += [_norm(r[f"rms_eta_{key}"]), _norm(r[f"rms_xi_{key}"])]
        lines.append(cells + [
            "-" if sat is None else f"{100 * sat:.0f} %",
            f"{r['torque_error_max_after']:.3g}", f"{r['force_error_max_after']:.3g}",
        ])
    widths = [max(len(x) for x in col) for col in zip(head, *lines)]
    fmt = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([fmt(head), fmt(["-" * w for w in widths])] + [fmt(c) for c in lines])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/fault_study.json"))
    parser.add_argument("--jobs", type=int, default=1, help="flights in parallel (processes)")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--fail-time", type=float, default=10.0)
    parser.add_argument("--rotors", default="1,2,3,4")
    parser.add_argument("--controllers", default="aftnc,anc")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-floor", action="store_true",
                        help="fly without the floor 1.5 m below the start (scene.xml)")
    parser.add_argument("--no-baseline", action="store_true", help="skip the no-fault flights")
    parser.add_argument("--reference", default="paper", choices=("paper", "track", "hover"),
                        help="paper: Sect. 4 (default); track: the gentle hover-and-track "
                             "reference of scripts/long_run.py; hover: hold the origin")
    parser.add_argument("--windows", default="12-20,10-20",
                        help="RMS windows A-B (s), comma separated")
    parser.add_argument("--lift-floor", type=float, default=1.1, metavar="K",
                        help="the allocator's lift floor, K times the weight m g (default 1.1; "
                             "0: none, torque first as in `tiltquad fly`)")
    args = parser.parse_args(argv)
    if not 0 < args.fail_time < args.duration or args.jobs < 1:
        parser.error("need 0 < --fail-time < --duration and --jobs >= 1")
    if not (0 <= args.lift_floor < float("inf")):
        parser.error(f"--lift-floor must be a finite number >= 0, got {args.lift_floor}")
    try:
        windows = tuple(tuple(float(v) for v in w.split("-")) for w in args.windows.split(","))
        assert all(len(w) == 2 and w[0] < w[1] for w in windows)
    except (ValueError, AssertionError):
        parser.error(f"--windows must be A-B,... with A < B, got {args.windows!r}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    check_writable(args.out, "--out")
    controllers = [c.strip() for c in args.controllers.split(",")]
    rotors: list[int | None] = [int(r) for r in args.rotors.split(",")]
    if not args.no_baseline:
        rotors = [None] + rotors
    jobs = [(c, r, args.fail_time, args.duration, args.seed, not args.no_floor, args.reference,
             windows, args.lift_floor) for c in controllers for r in rotors]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(fly_one, *zip(*jobs)))
    print(f"{args.reference.capitalize()} reference, {args.duration:g} s in MuJoCo through the "
          "allocator, one rotor failed "
          f"at t = {args.fail_time:g} s{' (no floor)' if args.no_floor else ''}"
          f"{f'; lift floor {args.lift_floor:g} m g' if args.lift_floor else ''}; |RMS| of the "
          "tracking error vector (rad, m)")
    print(table(rows, windows))
    for r in rows:
        if r["status"] != "completed":
            print(f"  {r['controller'].upper()} rotor {r['rotor']}: {r['message']}")
    write_json(args.out, {"reference": args.reference, "duration": args.duration,
                          "lift_floor": args.lift_floor or None,
                          "fail_time": args.fail_time, "windows": windows,
                          "floor": not args.no_floor, "seed": args.seed, "rows": rows})
    print(f"wrote {args.out} ({time.perf_counter() - start:.0f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
