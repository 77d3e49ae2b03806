"""``tiltquad demo``: the paper's 6-DOF scenario flown in MuJoCo by AFTNC through the
allocation solver, with its metrics, Rerun log, figures and an MP4 video rendered offscreen
(``make demo``; the video is left out, with a note, where no OpenGL backend works). Imports
numba, MuJoCo, Rerun, matplotlib and the video encoder."""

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


def _recorder(setup, path: Path):
    """The demo's video recorder (640x480 at 30 fps from the tracking camera), or None with a
    note when no offscreen OpenGL backend works on this machine."""
    from .. import video

    try:
        video.check_backend()
    except video.BackendError as exc:
        print(f"tiltquad demo: no video ({exc})")
        return None
    options = video.video_options(path, model=setup.plant.render_model, dt=setup.plant.dt)
    return video.VideoRecorder(setup.plant, options, keep_samples=True)


def cmd_demo(args: argparse.Namespace) -> int:
    """Run ``tiltquad demo``; returns the exit code."""
    from ..plots import flight_figure, paper_figures

    out: Path = args.out
    check_folder(out, "--out")
    setup = default_setup("mujoco", "aftnc", args.duration, 0)
    out.mkdir(parents=True, exist_ok=True)
    print(f"tiltquad demo: the paper's {args.duration:g} s 6-DOF scenario (Sect. 4) flown in "
          "MuJoCo by AFTNC, through the allocation solver")
    recorder = _recorder(setup, out / "flight.mp4")
    if recorder is None:
        log = fly(setup)
    else:
        with recorder:
            log = fly(setup, hook=recorder, hook_every=recorder.every)
    m = flight_metrics(log)
    print(summary_table({"aftnc": m}))
    report_stop(log)
    write_json(out / "metrics.json", m)
    write_rrd(log, setup.plant, out / "flight.rrd",
              recorder.encoded if recorder is not None else None)
    figures = paper_figures([log], out) + [flight_figure(log, out / "flight.png")]
    print(f"\nstatus: {log.status} {log.message}")
    video = f", {out / 'flight.mp4'}" if recorder is not None else ""
    print(f"wrote {out / 'metrics.json'}, {out / 'flight.rrd'}{video} and {len(figures)} "
          f"figures in {out}/")
    print(f"replay the flight: .venv/bin/rerun {out / 'flight.rrd'}")
    return EXIT_COMPLETED if log.status == "completed" else EXIT_STOPPED
