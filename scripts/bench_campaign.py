"""Campaign engines (tiltquad.campaign): a 16-run campaign of 5 s ANC flights in MuJoCo
(seeds 0-15, the paper's scenario through the allocator), each engine timed end to end
(`run_campaign`: the checks, the runs, the rows, the table and the figure), median of
``repeats``:

* local engine, --jobs 1 (in this process) against --jobs 2 (a pool of 2 processes): the
  speed-up;
* Ray (a local instance of 2 CPUs, started once, its start-up timed apart; the first campaign
  on it, whose workers load the flight kernels, timed apart too) against the local engine on 2
  processes: the overhead.

Runs per core-second (runs / (processes x wall s)) size a study on a cluster
(docs/campaigns.md). On a shared machine, the medians of the ratios of the runs made one after
the other are steadier than the ratio of the medians.

    python scripts/bench_campaign.py [--repeats 3]     (or scripts/bench.py --only campaign)
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

SPEC = """
[campaign]
name = "bench"
plant = "mujoco"
duration = 5.0
controllers = ["anc"]
seeds = { start = 0, count = 16 }
"""


def _time(campaign, folder: Path, **kw) -> float:
    from tiltquad.campaign import run_campaign

    start = time.perf_counter()
    outcome = run_campaign(campaign, folder, progress=False, **kw)
    wall = time.perf_counter() - start
    assert outcome.ran == len(campaign.runs), outcome
    return wall


def bench_campaign(repeats: int = 3) -> None:
    """Print the engines' wall times, the speed-up of 2 processes and Ray's overhead."""
    from tiltquad.campaign import parse_spec

    try:
        import tomllib
    except ImportError:  # pragma: no cover - Python < 3.11
        raise SystemExit("needs Python >= 3.11") from None
    campaign = parse_spec(tomllib.loads(SPEC), Path("bench.toml"))
    n = len(campaign.runs)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        count = [0]

        def fresh() -> Path:
            count[0] += 1
            return root / f"c{count[0]}"

        _time(campaign, fresh(), jobs=1)  # warm-up: the kernels, pyarrow, matplotlib
        one, two = [], []
        for _ in range(repeats):
            one.append(_time(campaign, fresh(), jobs=1))
            two.append(_time(campaign, fresh(), jobs=2))
        t1, t2 = statistics.median(one), statistics.median(two)
        paired = statistics.median(a / b for a, b in zip(one, two))
        print(f"== campaign: {n} runs of 5 s ANC flights in MuJoCo (median of {repeats}) ==")
        print(f"local --jobs 1     {t1:6.2f} s   {n / t1:5.2f} runs/core-s")
        print(f"local --jobs 2     {t2:6.2f} s   {n / (2 * t2):5.2f} runs/core-s   speed-up "
              f"{t1 / t2:.2f}x (median of the paired ratios {paired:.2f}x)")
        try:
            import ray
        except ImportError:
            print("ray: not installed (pip install 'tiltquad[cluster]')")
            return
        start = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        init = time.perf_counter() - start
        try:
            cold = _time(campaign, fresh(), engine="ray")
            warm, local = [], []
            for _ in range(repeats):
                warm.append(_time(campaign, fresh(), engine="ray"))
                local.append(_time(campaign, fresh(), jobs=2))
        finally:
            start = time.perf_counter()
            ray.shutdown()
            stop = time.perf_counter() - start
        tr, tl = statistics.median(warm), statistics.median(local)
        paired = statistics.median(a / b for a, b in zip(warm, local))
        print(f"ray (2 CPUs)       {tr:6.2f} s   {n / (2 * tr):5.2f} runs/core-s   against "
              f"local --jobs 2 {tl:.2f} s: overhead {100 * (tr / tl - 1):+.1f} % (median of "
              f"the paired ratios {100 * (paired - 1):+.1f} %)")
        print(f"ray start-up {init:.2f} s, first campaign (workers load the kernels) "
              f"{cold:.2f} s, shut-down {stop:.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    bench_campaign(parser.parse_args().repeats)


if __name__ == "__main__":
    main()
