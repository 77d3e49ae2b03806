"""``tiltquad demo``: the paper's 6-DOF scenario flown in MuJoCo by AFTNC through the
allocation solver, with its metrics, Rerun log and figures (``make demo``). Imports numba,
MuJoCo, Rerun and matplotlib."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..io import write_json
from ..metrics import flight_metrics
from .common import (
    EXIT_COMPLETED,
    EXIT_STOPPED,
    check_folder,
    report_stop,
    summary_table,
    write_rrd,
)
from .fly import default_setup, fly


def cmd_demo(args: argparse.Namespace) -> int:
    """Run ``tiltquad demo``; returns the exit code."""
    from ..plots import flight_figure, paper_figures

    out: Path = args.out
    check_folder(out, "--out")
    setup = default_setup("mujoco", "aftnc", args.duration, 0)
    out.mkdir(parents=True, exist_ok=True)
    print(f"tiltquad demo: the paper's {args.duration:g} s 6-DOF scenario (Sect. 4) flown in "
          "MuJoCo by AFTNC, through the allocation solver")
    log = fly(setup)
    m = flight_metrics(log)
    print(summary_table({"aftnc": m}))
    report_stop(log)
    write_json(out / "metrics.json", m)
    write_rrd(log, setup.plant, out / "flight.rrd")
    figures = paper_figures([log], out) + [flight_figure(log, out / "flight.png")]
    print(f"\nstatus: {log.status} {log.message}")
    print(f"wrote {out / 'metrics.json'}, {out / 'flight.rrd'} and {len(figures)} figures in "
          f"{out}/")
    print(f"replay the flight: .venv/bin/rerun {out / 'flight.rrd'}")
    return EXIT_COMPLETED if log.status == "completed" else EXIT_STOPPED
