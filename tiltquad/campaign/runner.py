"""Running a campaign: every run of a `Campaign` flown once, on this machine (a process pool)
or on a Ray cluster, its row written as soon as it finishes.

The output folder DIR:

    campaign.json          the spec, the run ids in order, the summary's groups and window
    runs/<id>.json         each run's config (tiltquad fly --config replays it)
    runs/<id>.rrd          each run's flight log (--keep-rrd)
    rows/<id>.json         each finished run's row (written atomically when it finishes)
    results.parquet, results.csv, summary.png   at the end (and when interrupted)

A run that diverges, reaches the singularity or the floor is a row with that status; a run that
raises is a row with status ``error`` and the exception as its message; a run whose worker
process dies (twice: once among others, once alone) is ``crashed``. The campaign goes on.
Ctrl-C or SIGTERM stops it: the runs in flight are dropped, every finished row is on disk, the
table is written, and ``resume=True`` runs only the runs without a row. Nothing but the rows is
kept from a run (its log only with ``keep_rrd``): the memory does not grow with the number of
runs.
"""

from __future__ import annotations

import collections
import json
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..cli.common import Terminated
from ..config import RunConfig, build, fly, run_metrics
from ..io import write_json
from . import results as R
from .spec import Campaign

__all__ = ["ENGINES", "Outcome", "execute", "read_rows", "run_campaign", "summary"]

ENGINES = ("local", "ray")
#: Runs in flight per worker (the queue the workers draw from is kept this short).
IN_FLIGHT_PER_WORKER = 2


class CampaignError(ValueError):
    """A campaign that cannot start (one line): a folder holding another campaign, a run
    that cannot be built."""


@dataclass
class Outcome:
    """What `run_campaign` did: the runs, those already done before it (resume), those it
    ran, and the statuses of all finished runs."""

    runs: int
    skipped: int
    ran: int
    statuses: dict[str, int]


@dataclass(frozen=True)
class _Item:
    index: int
    config: RunConfig
    text: str
    rrd: str | None


def execute(text: str, rrd: str | None = None) -> dict[str, Any]:
    """Fly the run of the config JSON ``text`` (in a worker process); its result: status,
    message, metrics, wall_s (s: build, flight, metrics and the .rrd) and host. Writes the
    flight log to ``rrd`` if given (also of a flight that stopped early). An exception of the
    run is the status ``error`` with its type and message (one line)."""
    start = time.perf_counter()
    host = socket.gethostname()
    try:
        config = RunConfig.from_json(text)
        flight = build(config)
        log = fly(flight)
        metrics = run_metrics(log, config)
        if rrd is not None:
            from ..rerun_log import write_rrd

            write_rrd(log, rrd, getattr(flight.plant, "geometry", None),
                      model=getattr(flight.plant, "render_model", None),
                      config=config.to_json(indent=None))
        status, message = log.status, log.message
    except Terminated:  # SIGTERM (tiltquad.cli): stop the campaign, not a row
        raise
    except Exception as exc:  # noqa: BLE001 - a run that raises is a row, the campaign goes on
        metrics = None
        status = "error"
        message = f"{type(exc).__name__}: {' '.join(str(exc).split()) or '(no message)'}"
    return {"status": status, "message": message, "metrics": metrics, "host": host,
            "wall_s": time.perf_counter() - start}


def _crashed(item: _Item) -> dict[str, Any]:
    return {"status": "crashed", "message": "the worker process died while flying this run "
            "(alone in its pool)", "metrics": None, "host": None, "wall_s": None}


# --------------------------------------------------------------------------------------------
# Engines: each calls done(item, result) as runs finish, and stops its workers on any exception


def _prefetch() -> None:
    """Import the libraries of the table and the figure (pyarrow, matplotlib) in a background
    thread, while the runs fly (the parent waits for its workers then)."""
    def load() -> None:
        try:
            import matplotlib
            import pyarrow.csv  # noqa: F401
            import pyarrow.parquet  # noqa: F401

            matplotlib.use("Agg")
            import matplotlib.pyplot  # noqa: F401
        except Exception:  # noqa: BLE001 - only a head start: finish imports them again
            pass

    threading.Thread(target=load, name="tiltquad-prefetch", daemon=True).start()


def _run_inline(items: list[_Item], done: Callable[[_Item, dict], None]) -> None:
    _prefetch()
    for item in items:
        done(item, execute(item.text, item.rrd))


def _worker_init() -> None:
    """A pool worker leaves Ctrl-C to the parent (which stops it), dies on SIGTERM, and runs
    its linear algebra on one thread (the workers share the cores; as Ray's tasks do)."""
    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    threadpool_limits(1)


def _pool(jobs: int) -> Any:
    from concurrent.futures import ProcessPoolExecutor

    # fork: the workers start with the kernels the parent loaded (`tiltquad.warmup.warm`).
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context(method),
                               initializer=_worker_init)


def _stop_pool(pool: Any) -> None:
    for process in list(getattr(pool, "_processes", {}).values()):
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _run_pool(items: list[_Item], jobs: int, done: Callable[[_Item, dict], None]) -> None:
    """The runs on a pool of ``jobs`` processes. A pool whose worker died: its runs in flight
    run again in a new pool, one at a time; one that kills a worker alone is ``crashed``."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = collections.deque(items)
    suspects: set[int] = set()
    inflight: dict[Any, _Item] = {}
    pool = _pool(jobs)
    prefetched = False
    try:
        while queue or inflight:
            careful = bool(suspects) and (
                any(i.index in suspects for i in inflight.values())
                or (queue and queue[0].index in suspects))
            limit = 1 if careful else IN_FLIGHT_PER_WORKER * jobs
            while queue and len(inflight) < limit:
                item = queue.popleft()
                inflight[pool.submit(execute, item.text, item.rrd)] = item
                if item.index in suspects:
                    break
            if not prefetched:  # the workers are forked at the first submission
                _prefetch()
                prefetched = True
            finished, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            broken: list[_Item] = []
            for future in finished:
                item = inflight.pop(future)
                try:
                    done(item, future.result())
                except BrokenProcessPool:
                    broken.append(item)
            if not broken:
                continue
            for future, item in list(inflight.items()):  # they fail the same way
                del inflight[future]
                if future.done() and future.exception() is None:
                    done(item, future.result())
                else:
                    broken.append(item)
            pool.shutdown(wait=True)
            alone = len(broken) == 1 and broken[0].index in suspects
            for item in reversed(broken):
                if alone:
                    done(item, _crashed(item))
                else:
                    suspects.add(item.index)
                    queue.appendleft(item)
            pool = _pool(jobs)
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _run_ray(items: list[_Item], jobs: int | None, address: str | None,
             done: Callable[[_Item, dict], None]) -> None:
    """The runs as Ray tasks (one CPU each) on the instance this process is connected to,
    or on ``ray.init(address=address)`` (None: a local instance of ``jobs`` CPUs, shut down
    after); at most ``jobs`` (default: the cluster's CPUs) x 2 tasks in flight."""
    import ray

    started = not ray.is_initialized()
    if started:
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address is None:
            options["num_cpus"] = jobs or os.cpu_count() or 1
        else:
            options["address"] = address
        ray.init(**options)
    inflight: dict[Any, _Item] = {}
    _prefetch()
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(execute)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        limit = IN_FLIGHT_PER_WORKER * (min(jobs, cpus) if jobs else cpus)
        queue = collections.deque(items)
        while queue or inflight:
            while queue and len(inflight) < limit:
                item = queue.popleft()
                inflight[task.remote(item.text, item.rrd)] = item
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                item = inflight.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.WorkerCrashedError:
                    result = _crashed(item)
                except ray.exceptions.RayError as exc:
                    result = {"status": "error", "message": f"{type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:500]}", "metrics": None,
                              "host": None, "wall_s": None}
                done(item, result)
    except BaseException:
        for ref in inflight:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------------------------
# The campaign


def _kinds(campaign: Campaign) -> list[str]:
    """The kinds of flight (`tiltquad.warmup.KINDS`) of the campaign's runs: controller and
    plant, and on the MuJoCo plant the resilience stages its rotor faults turn on."""
    from ..config import rotor_fault_defaults
    from ..warmup import KINDS

    known = {k[0] for k in KINDS}
    kinds = set()
    for r in campaign.runs:
        kind = f"{r.controller}-{r.plant}"
        if r.plant == "mujoco":
            governor, detector = rotor_fault_defaults(r, r.fault_schedule())
            if governor:
                kind += "-detected" if detector else "-governed"
        kinds.add(kind if kind in known else f"{r.controller}-{r.plant}")
    return sorted(kinds)


def check_runs(campaign: Campaign) -> None:
    """Build (without flying) one run of each distinct setup, so that a bad model, control
    period, reference file or fault stops the campaign before any run (CampaignError)."""
    seen: set[str] = set()
    for config in campaign.runs:
        setup = config.replace(seed=0, xi0=(0.0, 0.0, 0.0), eta0=(0.0, 0.0, 0.0),
                               inertia_scale=1.0, rot_damping_scale=1.0,
                               trans_damping_scale=1.0)
        if setup.id in seen:
            continue
        seen.add(setup.id)
        try:
            build(config, lambda key, item=None: f"campaign.{key}" + (
                f" {item!r}" if item else ""))
        except ValueError as exc:
            raise CampaignError(f"{campaign.path}: {exc}") from None


def read_rows(folder: Path, ids: list[str] | None = None) -> Iterator[dict[str, Any]]:
    """The rows in ``folder``/rows, in the order of ``ids`` (default: campaign.json's)."""
    if ids is None:
        ids = json.loads((folder / "campaign.json").read_text())["runs"]
    rows = folder / "rows"
    for run_id in ids:
        path = rows / f"{run_id}.json"
        try:
            yield json.loads(path.read_text())
        except FileNotFoundError:
            continue


def _write_config(path: Path, text: str) -> None:
    """A run's config file (rename of a complete temporary file; not synced to disk: it is
    written again on resume if it is missing or differs)."""
    try:
        if path.read_text() == text:
            return
    except OSError:
        pass
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _header(campaign: Campaign, folder: Path) -> dict[str, Any]:
    return {"name": campaign.name, "spec_file": str(campaign.path), "spec": campaign.spec,
            "group_by": list(campaign.group_by), "window": campaign.window,
            "runs": [r.id for r in campaign.runs]}


def finish(folder: Path, *, figure: bool = True) -> str:
    """Write the table (and the figure) of the campaign in ``folder`` from its rows; returns
    the summary text."""
    header = json.loads((folder / "campaign.json").read_text())
    ids, group_by, window = header["runs"], tuple(header["group_by"]), header["window"]
    R.write_table(lambda: read_rows(folder, ids), folder)
    groups = R.group_summary(read_rows(folder, ids), group_by, window)
    if figure and groups:
        R.summary_figure(groups, group_by, window, folder / "summary.png",
                         title=f"{header['name']}: {sum(g['runs'] for g in groups)} runs")
    return R.summary_text(groups, group_by, window) if groups else "(no finished run)"


def summary(folder: Path) -> str:
    """The summary of the (finished or interrupted) campaign in ``folder``: how many runs are
    done and the summary table; reads only (CampaignError if it holds no campaign)."""
    try:
        header = json.loads((folder / "campaign.json").read_text())
    except (OSError, ValueError):
        raise CampaignError(f"{folder}: no campaign here (campaign.json missing or "
                            "unreadable)") from None
    ids, group_by, window = header["runs"], tuple(header["group_by"]), header["window"]
    groups = R.group_summary(read_rows(folder, ids), group_by, window)
    done = sum(g["runs"] for g in groups)
    head = f"campaign {header['name']}: {done} of {len(ids)} runs done"
    if done < len(ids):
        head += (f" ({len(ids) - done} missing: tiltquad campaign {header['spec_file']} "
                 f"--out {folder} --resume)")
    return head + "\n" + (R.summary_text(groups, group_by, window) if groups else
                          "(no finished run)")


def run_campaign(campaign: Campaign, folder: str | os.PathLike[str], *, jobs: int | None = None,
                 engine: str = "local", address: str | None = None, resume: bool = False,
                 keep_rrd: bool = False, progress: bool | None = None,
                 warm: bool = True) -> Outcome:
    """Fly every run of ``campaign`` that has no row in ``folder`` yet, write its row, then
    the table and the figure (module docstring).

    Args:
        jobs: worker processes (local; default this machine's cores) or runs in flight / 2
            (ray; default the cluster's CPUs; also the CPUs of a local instance it starts).
            1 on the local engine flies in this process.
        engine: ``"local"`` or ``"ray"``. address: ``ray.init``'s address (``"auto"``,
            ``"ray://HOST:PORT"``); None: the instance this process is connected to, else a
            new local one.
        resume: run only the runs without a row (else a folder that holds a campaign is an
            error).
        keep_rrd: write each run's flight log to runs/<id>.rrd.
        progress: a progress bar with an ETA (default: when the standard error is a terminal).
        warm: load (or compile) the flight kernels in this process first
            (`tiltquad.warmup.warm`), so that the workers find them compiled.

    Raises:
        CampaignError: the folder holds a campaign and ``resume`` is False, or a run cannot be
            built (before any run).
        KeyboardInterrupt, tiltquad.cli.common.Terminated: after the finished rows and the
            table are written.
    """
    if engine not in ENGINES:
        raise CampaignError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    folder = Path(folder)
    if (folder / "campaign.json").exists() and not resume:
        raise CampaignError(f"{folder} holds a campaign already (campaign.json): resume it "
                            "with --resume, or choose another --out")
    check_runs(campaign)
    (folder / "runs").mkdir(parents=True, exist_ok=True)
    (folder / "rows").mkdir(exist_ok=True)
    write_json(folder / "campaign.json", _header(campaign, folder))
    rows_dir = folder / "rows"
    have = ({p.stem for p in rows_dir.glob("*.json") if not p.name.startswith(".")}
            if resume else set())
    items = []
    for index, config in enumerate(campaign.runs):
        text = config.to_json()
        _write_config(folder / "runs" / f"{config.id}.json", text + "\n")
        if config.id not in have:
            rrd = str((folder / "runs" / f"{config.id}.rrd").resolve()) if keep_rrd else None
            items.append(_Item(index, config, text, rrd))
    labels_of = dict(enumerate(campaign.labels))
    statuses: dict[str, int] = {}
    for row in read_rows(folder, [r.id for r in campaign.runs if r.id in have]):
        statuses[row["status"]] = statuses.get(row["status"], 0) + 1
    skipped = len(campaign.runs) - len(items)

    if warm and items:
        from ..warmup import warm as warm_kernels

        warm_kernels(_kinds(campaign))
    bar = None
    if progress if progress is not None else sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=len(campaign.runs), initial=skipped, unit="run",
                   desc=campaign.name, smoothing=0.05)
    ran = [0]

    def done(item: _Item, result: dict[str, Any]) -> None:
        row = R.make_row(item.index, item.config, labels_of[item.index], result)
        write_json(rows_dir / f"{item.config.id}.json", row)
        statuses[row["status"]] = statuses.get(row["status"], 0) + 1
        ran[0] += 1
        if bar is not None:
            bar.update(1)
            bad = sum(n for s, n in statuses.items() if s != "completed")
            if bad:
                bar.set_postfix(not_completed=bad, refresh=False)

    workers = jobs if jobs is not None else (os.cpu_count() or 1)
    try:
        if not items:
            pass
        elif engine == "ray":
            _run_ray(items, jobs, address, done)
        elif workers == 1 or len(items) == 1:
            _run_inline(items, done)
        else:
            _run_pool(items, min(workers, len(items)), done)
    finally:
        if bar is not None:
            bar.close()
        finish(folder)
    return Outcome(len(campaign.runs), skipped, ran[0], statuses)
