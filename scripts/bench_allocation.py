"""Benchmark of tiltquad.allocation: time per call of the fast path and of the QP path.

Usage:  python scripts/bench_allocation.py [--calls N] [--json]

One run, after a warm-up, times every call with time.perf_counter_ns around
``Allocator.allocate`` (Python overhead included: argument checks, result object). BLAS is
limited to one thread (threadpoolctl): for 6 x 12 matrices threads only add latency. The garbage
collector is paused while timing, as timeit does.

Demands: hover plus Gaussian force (sd 20 N) and torque (sd 4 N m), about half of them
attainable, in random order. A first pass sorts them by the layer that answers them:
  fast path      the pseudo-inverse is inside every limit ("pinv");
  QP path        all others, and by QP step: "exact" (attainable, the pseudo-inverse broke a
                 limit), "torque_first" (unattainable force, attainable torque), "weighted"
                 (unattainable torque).
Also the paper's 6-DOF reference at 1 kHz (consecutive demands, each call given the previous
answer, as in flight; the QP warm-starts from its last active set, and the QPs carry the
continuity term), and the same reference run twice as fast, which saturates the vehicle about
half of the time: with the default allocator, and with rate limits (servo_rate = 10 rad/s,
thrust_rate = T_max / 30 ms), whose layer 3 answers the calls whose layer-2 answer moves too far
("rate").

The targets (docs/allocation.md, "Speed") are on the random set, called without a previous
answer.
"""

from __future__ import annotations

import argparse
import gc
import json
import time

import numpy as np
from threadpoolctl import threadpool_limits

from tiltquad.allocation import Allocator, paper_reference_wrenches
from tiltquad.model import load_model, vehicle_params
from tiltquad.references import Combined, Cosine

TARGET_FAST_US = 30.0  # median, docs/allocation.md
TARGET_QP_US = 150.0
SERVO_RATE = 10.0  # rad/s
THRUST_RATE = 20.0 / 0.03  # N/s: T_max over the rotor lag


def _time_calls(
    allocator: Allocator, wrenches: np.ndarray, chained: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Per-call wall time (us) of allocate for each wrench, in order, and the stage that
    answered ("pinv" or "qp")."""
    out = np.empty(len(wrenches))
    stages = []
    previous = None
    clock = time.perf_counter_ns
    allocate = allocator.allocate
    for k, w in enumerate(wrenches):
        start = clock()
        answer = allocate(w, previous)
        out[k] = clock() - start
        stages.append(answer.stage)
        if chained:
            previous = answer
    return out / 1e3, np.array(stages)


def run(calls: int = 20000, seed: int = 0) -> dict[str, dict[str, float]]:
    """Time the allocator; returns {case: {"calls", "median_us", "p99_us"}}."""
    model = load_model()
    allocator = Allocator(model)
    rated = Allocator(model, servo_rate=SERVO_RATE, thrust_rate=THRUST_RATE)
    params = vehicle_params(model)
    rng = np.random.default_rng(seed)
    hover = np.concatenate([-params.mass * params.gravity, np.zeros(3)])
    noise = np.hstack([rng.normal(size=(calls, 3)) * 20.0, rng.normal(size=(calls, 3)) * 4.0])
    wrenches = hover + noise
    times = np.arange(0.0, 20.0, 1e-3)
    paper = paper_reference_wrenches(model, times)
    # The same reference twice as fast (omega = 2 rad/s): it saturates about half the time.
    fast_reference = Combined(
        Cosine(omega=(2.0, 2.0, 2.0), phase=(-1.0, 0.0, 0.0), offset=(0.0, 0.0, 0.5)),
        Cosine(omega=(2.0, 2.0, 2.0), phase=(-0.8, 0.0, 0.0), offset=(0.0, 0.0, 0.3)),
    )
    aggressive = paper_reference_wrenches(model, times[:10000], reference=fast_reference)

    with threadpool_limits(1):
        answers = [allocator.allocate(w) for w in wrenches]  # sort, and warm up
        step = np.array([a.qp_step for a in answers])
        _time_calls(allocator, wrenches[:2000])
        gc.collect()
        gc.disable()
        try:
            elapsed, stage = _time_calls(allocator, wrenches)
            paper_elapsed, _ = _time_calls(allocator, paper, chained=True)
            aggressive_elapsed, aggressive_stage = _time_calls(allocator, aggressive, chained=True)
            _time_calls(rated, aggressive[:2000], chained=True)  # warm-up
            rated_elapsed, rated_stage = _time_calls(rated, aggressive, chained=True)
        finally:
            gc.enable()

    def summary(values: np.ndarray) -> dict[str, float]:
        return {
            "calls": int(values.size),
            "median_us": float(np.median(values)) if values.size else float("nan"),
            "p99_us": float(np.percentile(values, 99)) if values.size else float("nan"),
        }

    results: dict[str, dict[str, float]] = {
        "fast path (pinv)": summary(elapsed[stage == "pinv"]),
        "QP path (all)": summary(elapsed[stage == "qp"]),
    }
    for name in ("exact", "torque_first", "weighted"):
        results[f"QP path: {name}"] = summary(elapsed[step == name])
    results["paper reference, 1 kHz"] = summary(paper_elapsed)
    results["2x paper reference: pinv calls"] = summary(
        aggressive_elapsed[aggressive_stage == "pinv"]
    )
    results["2x paper reference: QP calls"] = summary(aggressive_elapsed[aggressive_stage == "qp"])
    for name in ("pinv", "qp", "rate"):
        results[f"2x paper, rate limits: {name} calls"] = summary(
            rated_elapsed[rated_stage == name]
        )
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="random demands (default 20000)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args()
    results = run(args.calls)
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"{'case':34s} {'calls':>7s} {'median us':>10s} {'p99 us':>9s}")
    for name, r in results.items():
        print(f"{name:34s} {r['calls']:7d} {r['median_us']:10.1f} {r['p99_us']:9.1f}")
    fast = results["fast path (pinv)"]["median_us"]
    qp = results["QP path (all)"]["median_us"]
    verdict = {True: "met", False: "MISSED"}
    print(f"targets (median): fast <= {TARGET_FAST_US:.0f} us: {verdict[fast <= TARGET_FAST_US]}, "
          f"QP <= {TARGET_QP_US:.0f} us: {verdict[qp <= TARGET_QP_US]}")


if __name__ == "__main__":
    main()
