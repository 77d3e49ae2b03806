"""A campaign's results: one flat row per run (the config's columns, the swept labels, the
metrics), the table (DIR/results.parquet and DIR/results.csv, written from the row files in
batches, so the memory does not grow with the number of runs) and the summary (success rate,
median and 95th percentile of the tracking RMS per group; DIR/summary.png).

Column names: the config fields (``xi0`` as ``xi0_x, xi0_y, xi0_z``; lists and tables as text),
the metrics of `tiltquad.config.run_metrics` (3-vectors as ``_x, _y, _z``, e.g.
``rms_xi_5_20_x``; the flight's wall time as ``flight_wall_s``), and ``id``, ``index``,
``status``, ``message``, ``host``, ``wall_s`` (the whole run: build, flight, metrics).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..config import RunConfig
from ..io import atomic_path

__all__ = ["LEAD", "config_columns", "group_summary", "make_row", "metric_columns",
           "summary_figure", "summary_text", "write_table"]

#: The first columns of every row.
LEAD = ("id", "index", "status", "message", "host", "wall_s")
#: Metrics that repeat a config column (left out of the row).
_REPEATED = ("status", "message", "controller", "plant", "seed")
#: Metrics of 3 values (per axis), also when they are None.
_VECTORS = ("rms_eta_", "rms_xi_", "f13_err_", "f2_err_")
#: Statuses of a run: the flight's (tiltquad.sim.STATUSES), or it raised (error), or its
#: worker process died twice (crashed).
FAILED = ("error", "crashed")


def _num(x: float) -> str:
    return repr(float(x))


def config_columns(config: RunConfig) -> dict[str, Any]:
    """The config as flat columns (module docstring)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if f.name in ("xi0", "eta0"):
            for axis, x in zip("xyz", v):
                out[f"{f.name}_{axis}"] = x
        elif f.name == "sensor_noise":
            out[f.name] = None if v is None else ",".join(map(_num, v))
        elif f.name in ("gusts", "faults"):
            out[f.name] = "; ".join(v)
        elif f.name == "gains":
            out[f.name] = "; ".join(
                f"{k}={','.join(map(_num, x)) if isinstance(x, tuple) else x}" for k, x in v)
        elif f.name == "windows":
            out[f.name] = ", ".join(f"{a:g}-{b:g}" for a, b in v)
        else:
            out[f.name] = v
    return out


def metric_columns(metrics: dict[str, Any]) -> dict[str, Any]:
    """The metrics as flat columns (module docstring)."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        if k in _REPEATED or k in ("events", "config"):
            continue
        if k == "wall_s":
            k = "flight_wall_s"
        if (isinstance(v, list) and len(v) == 3) or (v is None and k.startswith(_VECTORS)):
            v = v or [None, None, None]
            for axis, x in zip("xyz", v):
                out[f"{k}_{axis}"] = x
        elif isinstance(v, (list, dict)):
            out[k] = json.dumps(v)
        else:
            out[k] = v
    return out


def make_row(index: int, config: RunConfig, labels: dict[str, Any],
             result: dict[str, Any]) -> dict[str, Any]:
    """The flat row of run ``index``: ``result`` is what `tiltquad.campaign.runner.execute`
    returned (status, message, host, wall_s, metrics)."""
    row = {"id": config.id, "index": index, "status": result["status"],
           "message": result.get("message", ""), "host": result.get("host"),
           "wall_s": result.get("wall_s")}
    row.update(config_columns(config))
    for k, v in labels.items():
        row.setdefault(k, v)
    row.update(metric_columns(result.get("metrics") or {}))
    return row


# --------------------------------------------------------------------------------------------
# The table


def _kind(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    return "str"


def write_table(rows: Any, folder: Path, batch: int = 1000) -> int:
    """Write DIR/results.parquet and DIR/results.csv (atomically) from ``rows``, a function
    that yields the rows in order (called twice: the columns and their types, then the
    values, ``batch`` rows at a time); returns the number of rows. Imports pyarrow."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    columns: dict[str, set[str]] = {c: set() for c in LEAD}
    n = 0
    for row in rows():
        n += 1
        for k, v in row.items():
            kinds = columns.setdefault(k, set())
            kind = _kind(v)
            if kind is not None:
                kinds.add(kind)

    def arrow_type(kinds: set[str]) -> Any:
        if not kinds:
            return pa.string()
        if kinds <= {"bool"}:
            return pa.bool_()
        if kinds <= {"int"}:
            return pa.int64()
        if kinds <= {"int", "float", "bool"}:
            return pa.float64()
        return pa.string()

    schema = pa.schema([(c, arrow_type(k)) for c, k in columns.items()])

    def cell(v: Any, t: Any) -> Any:
        if v is None:
            return None
        if t == pa.string() and not isinstance(v, str):
            return json.dumps(v) if isinstance(v, (list, dict)) else str(v)
        if t == pa.float64():
            return float(v)
        return v

    def batches() -> Iterator[Any]:
        chunk: list[dict[str, Any]] = []
        for row in rows():
            chunk.append(row)
            if len(chunk) == batch:
                yield chunk
                chunk = []
        if chunk or not n:
            yield chunk

    with atomic_path(folder / "results.parquet") as pq_tmp, \
            atomic_path(folder / "results.csv") as csv_tmp:
        with pq.ParquetWriter(pq_tmp, schema) as pw, pacsv.CSVWriter(csv_tmp, schema) as cw:
            for chunk in batches():
                table = pa.table({f.name: pa.array([cell(r.get(f.name), f.type) for r in chunk],
                                                   type=f.type) for f in schema},
                                 schema=schema)
                pw.write_table(table)
                cw.write_table(table)
    return n


# --------------------------------------------------------------------------------------------
# The summary


def _norm(row: dict[str, Any], prefix: str) -> float | None:
    values = [row.get(f"{prefix}_{axis}") for axis in "xyz"]
    if any(v is None for v in values):
        return None
    return math.sqrt(sum(float(v) ** 2 for v in values))


def group_summary(rows: Any, group_by: tuple[str, ...], window: str | None
                  ) -> list[dict[str, Any]]:
    """Per group of ``group_by`` columns (in the order the groups first appear): the runs,
    how many completed, their statuses, and |xi| and |eta| RMS over ``window`` (the norm of
    the per-axis RMS, m and rad) of the completed runs: median and 95th percentile (linear
    interpolation). ``rows`` yields the rows."""
    import numpy as np

    groups: dict[tuple[Any, ...], dict[str, Any]] = {}
    for row in rows:
        key = tuple(row.get(c) for c in group_by)
        g = groups.setdefault(key, {"key": key, "runs": 0, "completed": 0, "statuses": {},
                                    "xi": [], "eta": []})
        g["runs"] += 1
        status = row.get("status")
        g["statuses"][status] = g["statuses"].get(status, 0) + 1
        if status != "completed":
            continue
        g["completed"] += 1
        if window is not None:
            for name in ("xi", "eta"):
                v = _norm(row, f"rms_{name}_{window}")
                if v is not None:
                    g[name].append(v)
    out = []
    for g in groups.values():
        for name in ("xi", "eta"):
            values = np.asarray(g[name], dtype=float)
            g[f"{name}_median"] = float(np.median(values)) if values.size else None
            g[f"{name}_p95"] = float(np.percentile(values, 95)) if values.size else None
        g["success"] = g["completed"] / g["runs"] if g["runs"] else None
        out.append(g)
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def summary_text(groups: list[dict[str, Any]], group_by: tuple[str, ...],
                 window: str | None) -> str:
    """The summary as a fixed-width table, one line per group."""
    w = "-" if window is None else window.replace("_", "-")
    head = [*group_by, "runs", "success", f"|xi| {w} s median (m)", "p95",
            f"|eta| {w} s median (rad)", "p95", "not completed"]
    lines = []
    for g in groups:
        failed = ", ".join(f"{s} {n}" for s, n in g["statuses"].items() if s != "completed")
        cells = [_fmt(k).upper() if c == "controller" else _fmt(k)
                 for c, k in zip(group_by, g["key"])]
        lines.append(cells + [str(g["runs"]), f"{100 * g['success']:.0f} %",
                              _fmt(g["xi_median"]), _fmt(g["xi_p95"]), _fmt(g["eta_median"]),
                              _fmt(g["eta_p95"]), failed or "-"])
    widths = [max(len(r[i]) for r in lines + [head]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(r) for r in lines])


def summary_figure(groups: list[dict[str, Any]], group_by: tuple[str, ...],
                   window: str | None, path: Path, title: str = "") -> None:
    """DIR/summary.png: the success rate and the distributions (box plots, log scale) of
    |xi| and |eta| RMS per group; written atomically. Imports matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def short(column: str) -> str:
        return column.rsplit("_", 1)[-1] if len(column) > 10 else column

    names = ["\n".join(str(k).upper() if c == "controller" else f"{short(c)}={_fmt(k)}"
                       for c, k in zip(group_by, g["key"])) for g in groups]
    x = list(range(1, len(groups) + 1))
    fig, axes = plt.subplots(3, 1, figsize=(max(6.0, 0.9 * len(groups) + 2.0), 9.0),
                             sharex=True)
    bars = axes[0].bar(x, [100 * (g["success"] or 0) for g in groups], color="tab:green")
    axes[0].bar_label(bars, labels=[f"{100 * (g['success'] or 0):.0f} % of {g['runs']}"
                                    for g in groups], fontsize=8)
    axes[0].set_ylim(0, 115)
    axes[0].set_ylabel("completed runs (%)")
    axes[0].set_title("success rate")
    w = "-" if window is None else window.replace("_", "-")
    for ax, name, unit in ((axes[1], "xi", "m"), (axes[2], "eta", "rad")):
        data = [g[name] if g[name] else [math.nan] for g in groups]
        ax.boxplot(data, positions=x, whis=(5, 95), showfliers=True)
        if any(g[name] for g in groups):
            ax.set_yscale("log")
        ax.set_title(f"|{name}| RMS {w} s of the completed runs (whiskers: 5-95 %)")
        ax.set_ylabel(unit)
    axes[2].set_xticks(x, names, fontsize=8)
    if title:
        fig.suptitle(title)
    # Fixed margins (room for three lines of group names below): tight_layout measures every
    # text and would take most of the figure's time.
    width = fig.get_figwidth()
    fig.subplots_adjust(left=0.9 / width, right=1 - 0.25 / width, top=0.93, bottom=0.11,
                        hspace=0.3)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
