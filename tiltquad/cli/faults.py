"""``tiltquad faults``: the fault table, a campaign (`tiltquad.campaign`) of the paper's flight
(or another reference) with no fault, each rotor failing (known, then silent), two neighbouring
and two opposite rotors failing, and one rotor at 50 % thrust, for each controller; writes the
campaign's folder (rows, results.parquet, runs/<id>.json to replay each run), the table
(faults.txt), the metrics of every run (faults.json) and a figure (faults.png), and prints the
table. Imports the flight libraries when it runs, pyarrow and matplotlib to write the table and
the figures."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from .common import EXIT_COMPLETED, UsageError, check_folder

#: The cases of the table: (name, fault kinds with ``{t}`` for the fault time).
CASES = (
    ("none", ()),
    *((f"rotor {i} known", (f"fail-rotor {i}@{{t}}",)) for i in range(1, 5)),
    *((f"rotor {i} silent", (f"fail-rotor {i}@{{t}}:silent",)) for i in range(1, 5)),
    ("rotors 1+2 (neighbours)", ("fail-rotor 1@{t}", "fail-rotor 2@{t}")),
    ("rotors 1+3 (opposite)", ("fail-rotor 1@{t}", "fail-rotor 3@{t}")),
    ("rotor 1 at 50 %", ("degrade-rotor 1@{t}:0.5",)),
)


def fault_spec(controllers: list[str], reference: str, duration: float, at: float,
               name: str = "faults") -> dict[str, Any]:
    """The campaign spec (the ``[campaign]`` table, as `tiltquad.campaign.parse_spec` reads
    it) of the fault table: every case of `CASES` with the faults at ``at`` s, for each
    controller, on the MuJoCo plant (the governor, the detector and the lift floor at their
    defaults)."""
    return {"campaign": {
        "name": name, "plant": "mujoco", "reference": reference, "duration": duration,
        "controllers": list(controllers),
        "faults": [[f.format(t=f"{at:g}") for f in faults] for _, faults in CASES],
    }}


def _axes(row: dict[str, Any], key: str) -> list[float | None]:
    return [row.get(f"{key}_{a}") for a in "xyz"]


def _num(v: Any, fmt: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt)


def table_rows(rows: list[dict[str, Any]], at: float) -> list[dict[str, Any]]:
    """One entry per run of the fault campaign's rows (faults at ``at`` s): case, controller,
    status and the fault metrics (`tiltquad.metrics.fault_metrics`)."""
    cases = {"; ".join(f.format(t=f"{at:g}") for f in faults): name for name, faults in CASES}
    out = []
    for row in rows:
        out.append({
            "case": cases.get(row.get("faults") or "", row.get("faults")),
            "controller": row.get("controller"),
            "status": row.get("status"), "id": row.get("id"),
            "min_altitude_above_floor": row.get("min_altitude_above_floor"),
            "rms_xi_post_fault": _axes(row, "rms_xi_post_fault"),
            "rms_eta_post_fault": _axes(row, "rms_eta_post_fault"),
            "detection_delay_s": row.get("detection_delay_s"),
            "detected_rotors": row.get("detected_rotors"),
            "governor_active_fraction": row.get("governor_active_fraction"),
            "max_tilt_post_fault": row.get("max_tilt_post_fault"),
            "max_sink_rate_post_fault": row.get("max_sink_rate_post_fault"),
            "rms_xi_5_20": _axes(row, "rms_xi_5_20"),
            "saturated_fraction": row.get("saturated_fraction"),
        })
    return out


def table_text(entries: list[dict[str, Any]]) -> str:
    """The fault table as text: one line per run (m, rad, s; ``-``: not applicable)."""
    head = (f"{'case':<24} {'ctrl':<6} {'status':<11} {'alt_min':>7} "
            f"{'rms_xi_post x/y/z (m)':>26} {'rms_eta_post x/y/z (rad)':>26} {'detect':>7} "
            f"{'gov':>5} {'tilt':>5} {'sink':>5}")
    lines = [head, "-" * len(head)]
    for e in entries:
        xi = "/".join(_num(v) for v in e["rms_xi_post_fault"])
        eta = "/".join(_num(v) for v in e["rms_eta_post_fault"])
        if e["case"] == "none":  # no fault: the 5-20 s window instead
            xi = "/".join(_num(v) for v in e["rms_xi_5_20"]) + "*"
        lines.append(
            f"{e['case']:<24} {e['controller']:<6} {e['status']:<11} "
            f"{_num(e['min_altitude_above_floor'], '.2f'):>7} {xi:>26} {eta:>26} "
            f"{_num(e['detection_delay_s'], '.3f'):>7} "
            f"{_num(e['governor_active_fraction'], '.2f'):>5} "
            f"{_num(e['max_tilt_post_fault'], '.2f'):>5} "
            f"{_num(e['max_sink_rate_post_fault'], '.2f'):>5}")
    lines.append("* no fault: rms_xi over 5-20 s. alt_min: lowest height above the floor (m); "
                 "detect: detection delay (s); gov: governed fraction of the flight; tilt: "
                 "largest |roll|, |pitch| after the fault (rad); sink: largest downward speed "
                 "after it (m/s)")
    return "\n".join(lines)


def write_figure(entries: list[dict[str, Any]], path: Path) -> None:
    """Bars of the largest axis of rms_xi_post_fault and rms_eta_post_fault per case and
    controller (log scale), written atomically to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..io import atomic_path

    cases = [name for name, _ in CASES if any(e["case"] == name for e in entries)]
    controllers = sorted({e["controller"] for e in entries})
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    width = 0.8 / max(len(controllers), 1)
    for panel, (key, unit) in zip(axes, (("rms_xi_post_fault", "m"),
                                         ("rms_eta_post_fault", "rad"))):
        for j, c in enumerate(controllers):
            values = []
            for case in cases:
                e = next((e for e in entries if e["case"] == case and e["controller"] == c),
                         None)
                vec = None if e is None else (e["rms_xi_5_20"] if case == "none" and
                                              key == "rms_xi_post_fault" else e[key])
                finite = [v for v in vec or () if v is not None and math.isfinite(v)]
                values.append(max(finite) if finite else np.nan)
            panel.bar(np.arange(len(cases)) + (j - (len(controllers) - 1) / 2) * width, values,
                      width, label=c.upper())
        panel.set_yscale("log")
        panel.set_ylabel(f"{key} ({unit}), largest axis")
        panel.grid(True, axis="y", alpha=0.3)
    axes[0].legend()
    axes[1].set_xticks(np.arange(len(cases)), cases, rotation=30, ha="right")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def cmd_faults(args: argparse.Namespace) -> int:
    """Run ``tiltquad faults``; returns the exit code (0: every run has its row)."""
    from ..campaign import CampaignError, SpecError, parse_spec, read_rows, run_campaign
    from ..io import write_json

    out = check_folder(args.out, "--out")
    if args.at >= args.duration:
        raise UsageError(f"--at {args.at:g} must be before the end of the flight (--duration "
                         f"{args.duration:g})")
    controllers = args.controller or ["aftnc", "anc"]
    try:
        campaign = parse_spec(fault_spec(controllers, args.reference, args.duration, args.at),
                              out / "faults.toml")
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    print(f"fault table: {len(campaign.runs)} runs ({len(CASES)} cases x "
          f"{len(controllers)} controllers); results in {out}", flush=True)
    try:
        run_campaign(campaign, out, jobs=args.jobs, resume=args.resume)
    except CampaignError as exc:
        raise UsageError(str(exc)) from None
    rows = list(read_rows(out, [r.id for r in campaign.runs]))
    entries = table_rows(rows, args.at)
    text = table_text(entries)
    from ..io import atomic_path

    with atomic_path(out / "faults.txt") as tmp:
        Path(tmp).write_text(text + "\n")
    write_json(out / "faults.json", {"spec": fault_spec(controllers, args.reference,
                                                        args.duration, args.at),
                                     "runs": entries})
    write_figure(entries, out / "faults.png")
    print(text)
    print(f"written: {out}/faults.txt, faults.json, faults.png (and the campaign's "
          f"results.parquet; replay a run: tiltquad fly --config {out}/runs/<id>.json)")
    return EXIT_COMPLETED
