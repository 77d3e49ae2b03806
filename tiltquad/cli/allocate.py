"""``tiltquad allocate``: one body wrench -> tilt angles and rotor speeds with the feasibility
verdict, or the check of the paper reference's wrenches (``--check-trajectory paper``).
Imports MuJoCo and the allocator; no Rerun or matplotlib."""

from __future__ import annotations

import argparse
import json

from .common import UsageError


def cmd_allocate(args: argparse.Namespace) -> int:
    """Run ``tiltquad allocate``; returns the exit code."""
    if args.check_trajectory is not None:
        given = [flag for flag, value in (("--force", args.force), ("--torque", args.torque),
                                          ("--json", args.json or None),
                                          ("--failed", args.failed)) if value is not None]
        if given:
            raise UsageError(f"--check-trajectory checks the paper's reference wrenches; it "
                             f"takes no {', '.join(given)}")
    elif args.force is None:
        raise UsageError("allocate needs --force FX FY FZ (and --torque) or --check-trajectory")
    import numpy as np

    from ..allocation import (
        Allocator,
        check_trajectory,
        format_report,
        paper_reference_wrenches,
        to_json,
    )
    from ..model import load_model

    model = load_model()
    allocator = Allocator(model)
    failed = set()
    if args.failed is not None:
        n = allocator.n_rotors
        for text in args.failed.split(","):
            text = text.strip()
            if not text.isdigit() or not 1 <= int(text) <= n:
                raise UsageError(f"--failed must be rotor numbers 1..{n} separated by commas "
                                 f"(1-based, like --fail-rotor), got {args.failed!r}")
            failed.add(int(text) - 1)
    if args.check_trajectory == "paper":
        times = np.arange(0.0, 20.0 + 1e-9, 1e-3)
        report = check_trajectory(allocator, times, paper_reference_wrenches(model, times))
        print("The wrench the paper's 6-DOF reference needs (Sect. 4, Tables 1 and 2 damping),")
        print("checked every 1 ms over 20 s:")
        print(format_report(report))
        return 0
    answer = allocator.allocate(np.array(args.force + (args.torque or [0.0, 0.0, 0.0])),
                                failed=failed)
    if args.json:
        print(json.dumps(to_json(answer)))
    else:
        print(f"feasible {answer.feasible}   margin {answer.margin:.4g}   stage {answer.stage}"
              + (f" ({answer.qp_step})" if answer.qp_step else "")
              + (f"   failed rotors {', '.join(str(i + 1) for i in answer.failed)}"
                 if answer.failed else "")
              + (f"   unmet {answer.unmet}" if answer.unmet else ""))
        print(f"residual   {np.array2string(answer.residual, precision=4)}  [N, N m]")
        for i in range(answer.thrust.size):
            print(f"rotor {i + 1}: thrust {answer.thrust[i]:7.3f} N  speed "
                  f"{answer.rotor_speed[i]:7.1f} rad/s  servo {answer.servo[i]:+.4f} rad  "
                  f"push {answer.push[i]:+.4f} rad")
        if answer.active:
            print("active limits ([i] is rotor i + 1): " + ", ".join(answer.active))
    return 0
