"""``tiltquad campaign SPEC.toml --out DIR``: the runs of a campaign spec on this machine or a
Ray cluster (`tiltquad.campaign`); ``tiltquad campaign --summary DIR`` prints the summary of
one that finished or was interrupted. Imports the flight libraries when it runs, pyarrow and
matplotlib to write the table and the figure, Ray with ``--engine ray``."""

from __future__ import annotations

import argparse
import os
import sys

from .common import EXIT_COMPLETED, UsageError, check_folder


def _check(args: argparse.Namespace) -> None:
    """The options that go together (UsageError, one line)."""
    if args.summary is not None:
        extra = [flag for flag, given in (
            ("SPEC.toml", args.spec is not None), ("--out", args.out is not None),
            ("--resume", args.resume), ("--keep-rrd", args.keep_rrd),
            ("--address", args.address is not None), ("--jobs", args.jobs is not None),
            ("--engine", args.engine != "local")) if given]
        if extra:
            raise UsageError(f"--summary DIR prints a campaign's summary; it takes no "
                             f"{', '.join(extra)}")
        return
    if args.spec is None:
        raise UsageError("campaign needs a SPEC.toml and --out DIR (or --summary DIR)")
    if args.out is None:
        raise UsageError("campaign needs --out DIR (the folder of the results)")
    if args.address is not None and args.engine != "ray":
        raise UsageError("--address needs --engine ray")
    check_folder(args.out, "--out")


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run ``tiltquad campaign``; returns the exit code (0: every run has its row, whatever
    its status)."""
    _check(args)
    from ..campaign import CampaignError, SpecError, load_spec, run_campaign, summary

    if args.summary is not None:
        try:
            print(summary(args.summary))
        except CampaignError as exc:
            raise UsageError(f"--summary: {exc}") from None
        return EXIT_COMPLETED
    if args.engine == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UsageError("--engine ray needs Ray: pip install 'tiltquad[cluster]'") from None
    try:
        campaign = load_spec(args.spec)
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    if not campaign.runs:
        raise UsageError(f"{args.spec}: the spec gives no run")
    note = f", {campaign.duplicates} duplicate runs dropped" if campaign.duplicates else ""
    where = (f"Ray ({args.address or 'a local instance'})" if args.engine == "ray" else
             f"this machine ({args.jobs or os.cpu_count()} process"
             f"{'' if args.jobs == 1 else 'es'})")
    print(f"campaign {campaign.name}: {len(campaign.runs)} runs{note}, on {where}; "
          f"results in {args.out}", flush=True)
    try:
        outcome = run_campaign(campaign, args.out, jobs=args.jobs, engine=args.engine,
                               address=args.address, resume=args.resume,
                               keep_rrd=args.keep_rrd)
    except CampaignError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        print(f"tiltquad: campaign interrupted; the finished runs are in {args.out} "
              f"(tiltquad campaign {args.spec} --out {args.out} --resume runs the rest)",
              file=sys.stderr)
        print(summary(args.out))
        raise
    print(summary(args.out))
    if outcome.skipped:
        print(f"({outcome.skipped} runs were done already, {outcome.ran} run now)")
    print(f"results: {args.out}/results.parquet, results.csv, summary.png; replay a run: "
          f"tiltquad fly --config {args.out}/runs/<id>.json")
    return EXIT_COMPLETED
