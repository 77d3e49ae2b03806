"""``tiltquad compare``: AFTNC against ANC on the same plant, seed and faults; writes
metrics.json and the paper's figures. Imports numba, MuJoCo and matplotlib."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..control import CONTROLLERS
from ..io import write_json
from ..metrics import flight_metrics
from .common import EXIT_COMPLETED, EXIT_STOPPED, check_folder, report_stop, summary_table
from .fly import FlightSetup, fly, setup_flight


def compare(setups: list[FlightSetup], out: Path) -> dict[str, dict[str, Any]]:
    """Fly the setups (AFTNC and ANC on the same plant, seed and faults); write metrics.json
    and the figures into ``out``."""
    from ..plots import paper_figures

    out.mkdir(parents=True, exist_ok=True)
    logs = [fly(s) for s in setups]
    metrics = {log.controller: flight_metrics(log) for log in logs}
    for log in logs:
        report_stop(log)
    write_json(out / "metrics.json", metrics)
    paths = paper_figures(logs, out)
    print(summary_table(metrics))
    print(f"\nwrote {out / 'metrics.json'} and {len(paths)} figures in {out}/")
    return metrics


def cmd_compare(args: argparse.Namespace) -> int:
    """Run ``tiltquad compare``; returns the exit code."""
    check_folder(args.out, "--out")
    setups = [setup_flight(args, name) for name in CONTROLLERS]
    metrics = compare(setups, args.out)
    done = all(m["status"] == "completed" for m in metrics.values())
    return EXIT_COMPLETED if done else EXIT_STOPPED
