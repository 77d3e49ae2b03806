"""``tiltquad inspect F.rrd``: a headless summary of a logged flight. Imports Rerun (to read
the file); no numba, MuJoCo or matplotlib."""

from __future__ import annotations

import argparse

from .common import UsageError


def cmd_inspect(args: argparse.Namespace) -> int:
    """Run ``tiltquad inspect``; returns the exit code."""
    from ..rerun_log import format_summary, summarise_rrd

    try:
        summary = summarise_rrd(args.rrd)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(format_summary(summary))
    return 0
