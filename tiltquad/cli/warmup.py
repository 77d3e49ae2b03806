"""``tiltquad warmup``: compile the flight kernels for this machine ahead of use
(`tiltquad.warmup`)."""

from __future__ import annotations

import argparse

from .common import EXIT_COMPLETED


def cmd_warmup(args: argparse.Namespace) -> int:
    """Run ``tiltquad warmup``; returns the exit code."""
    from ..warmup import main

    main(["--jobs", str(args.jobs)])
    return EXIT_COMPLETED
