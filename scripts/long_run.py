"""Long flights with bounded memory: a hover-and-track flight in MuJoCo through the allocator,
logged with a ring buffer of the last ``--window`` seconds (``simulate(..., log_window=...)``),
with the peak RSS and wall time measured for each duration.

    python scripts/long_run.py [--durations 60,600] [--controller aftnc|anc] [--window 10]
                               [--full-log-reference 60] [--out out/long_run.json]

Each duration flies in a fresh process, so its peak RSS (``resource.getrusage``, ru_maxrss) is
its own. The RSS is also sampled every 1000 steps during the flight (``/proc/self/statm``): with
the ring buffer it is flat once the buffer is allocated, whatever the duration. The reference
run ``--full-log-reference S`` keeps every row (no window) for comparison: its log grows by
about 0.65 kB per step (0.65 MB per simulated second).

The reference: ``hover-track`` (`tiltquad.references.HOVER_AND_TRACK`): hover at the origin and
track a slow circle with a gentle attitude, starting at the initial state (no start transient).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def hover_and_track():
    """The hover-and-track reference (`tiltquad.references.HOVER_AND_TRACK`, ``tiltquad fly
    --reference hover-track``)."""
    from tiltquad.references import HOVER_AND_TRACK

    return HOVER_AND_TRACK


def _rss_mb() -> float:
    """Current resident set size, MB (Linux /proc)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * resource.getpagesize() / 2**20


def one_flight(duration: float, controller: str, window: float | None) -> dict[str, Any]:
    """Fly once in this process; returns wall time, peak and sampled RSS and the stats."""
    from tiltquad.allocation import Allocator
    from tiltquad.control import make_controller
    from tiltquad.plants import MujocoPlant
    from tiltquad.sim import simulate

    reference = hover_and_track()
    plant = MujocoPlant()
    allocator = Allocator(plant.model)
    ctrl = make_controller(controller, plant.params, dt=plant.dt)
    samples: list[tuple[float, float]] = []
    every = max(1, int(round(duration / plant.dt)) // 50)  # about 50 samples

    def progress(k: int) -> None:
        if k % every < 1000:
            samples.append((k * plant.dt, _rss_mb()))

    rss_before = _rss_mb()
    start = time.perf_counter()
    log = simulate(plant, ctrl, duration, reference=reference, allocator=allocator,
                   plant_name="mujoco", progress=progress, log_window=window)
    wall = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux -> MB
    return {
        "duration": duration, "controller": controller, "window": window,
        "status": log.status, "message": log.message, "wall_s": wall,
        "realtime_factor": duration / wall, "peak_rss_mb": peak,
        "rss_before_flight_mb": rss_before, "rss_samples": samples,
        "rows_kept": int(log.t.size), "stats": log.stats,
        "log_mb": sum(v.nbytes for v in vars(log).values() if hasattr(v, "nbytes")) / 2**20,
        "events": len(log.events),
    }


def _child(duration: float, controller: str, window: float | None) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--single", repr(duration), "--controller", controller,
           "--window", repr(window or 0.0)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--durations", default="60,600", help="simulated seconds, comma list")
    parser.add_argument("--controller", default="aftnc", choices=("aftnc", "anc"))
    parser.add_argument("--window", type=float, default=10.0,
                        help="seconds of log kept (the ring buffer); 0 keeps every row")
    parser.add_argument("--full-log-reference", type=float, default=60.0,
                        help="also fly this many seconds keeping every row (0: skip)")
    parser.add_argument("--out", type=Path, default=Path("out/long_run.json"))
    parser.add_argument("--single", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.single is not None:  # child: one flight, JSON on stdout
        window = args.window if args.window > 0 else None  # 0: keep every row
        print(json.dumps(one_flight(args.single, args.controller, window)))
        return 0

    from tiltquad.io import check_writable, write_json

    args.out.parent.mkdir(parents=True, exist_ok=True)
    check_writable(args.out, "--out")
    runs = [_child(float(d), args.controller, args.window) for d in args.durations.split(",")]
    if args.full_log_reference > 0:
        runs.append(_child(args.full_log_reference, args.controller, None))
    print(f"Hover-and-track flight in MuJoCo through the allocator, {args.controller.upper()}")
    head = ("duration s", "log", "status", "wall s", "sim s / wall s", "peak RSS MB",
            "RSS at 10% / end MB", "log arrays MB", "rms xi err m")
    rows = []
    for r in runs:
        s = r["rss_samples"]
        first = next((mb for t, mb in s if t >= 0.1 * r["duration"]), s[0][1] if s else math.nan)
        last = s[-1][1] if s else math.nan
        rms = math.sqrt(sum(v * v for v in r["stats"]["rms_xi_err"]))
        rows.append((f"{r['duration']:g}",
                     f"last {r['window']:g} s" if r["window"] else "every row",
                     r["status"], f"{r['wall_s']:.0f}", f"{r['realtime_factor']:.2f}",
                     f"{r['peak_rss_mb']:.0f}", f"{first:.0f} / {last:.0f}",
                     f"{r['log_mb']:.1f}", f"{rms:.3g}"))
    widths = [max(len(str(c)) for c in col) for col in zip(head, *rows)]
    for cells in [head, ["-" * w for w in widths]] + rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(cells, widths)))
    write_json(args.out, {"controller": args.controller, "window": args.window, "runs": runs})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
