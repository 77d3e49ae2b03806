"""Figures equivalent to the paper's Figs. 3-10, for one or more flights on the same plant:
attitude tracking (3), F13 estimate against its true value (4), |W_hat_c| (5), |L1| (6),
position tracking (7), F2 estimate against its true value (8), |W_hat_b| (9), |L2| (10)."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .io import save_with

if TYPE_CHECKING:
    from .sim import FlightLog


@functools.cache
def _pyplot():
    """matplotlib.pyplot on the Agg backend (files only), imported when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt

_STYLE = {"aftnc": dict(color="tab:blue"), "anc": dict(color="tab:orange", ls="--")}
_AXES_ETA = ("phi", "theta", "psi")
_AXES_XI = ("x", "y", "z")


def _label(log: FlightLog) -> str:
    return log.controller.upper()


def _finish_axes(fig, axes, names, unit, title, path: Path, *, legend_cols: int,
                 legend_size: int) -> None:
    """Labels, grid, legend and title of a three-axis figure, then save it (PNG) and close."""
    plt = _pyplot()
    for ax, name in zip(axes, names):
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=legend_size, ncol=legend_cols)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    save_with(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


def _three_axes(logs, value, reference, names, unit, title, path: Path, ref_label: str) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for i, ax in enumerate(axes):
        first = True
        for log in logs:
            if reference is not None and first:
                ax.plot(log.t, reference(log)[:, i], color="k", lw=1.0, label=ref_label)
                first = False
            style = _STYLE.get(log.controller, {})
            ax.plot(log.t, value(log)[:, i], lw=1.2, label=_label(log), **style)
    _finish_axes(fig, axes, names, unit, title, path, legend_cols=3, legend_size=8)


def _estimate(logs, hat, true, names, unit, title, path: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for i, ax in enumerate(axes):
        for log in logs:
            style = _STYLE.get(log.controller, {})
            ax.plot(log.t, getattr(log, true)[:, i], lw=0.8, alpha=0.6,
                    color=style.get("color", "k"), ls=":", label=f"true ({_label(log)})")
            ax.plot(log.t, getattr(log, hat)[:, i], lw=1.2, label=f"estimate ({_label(log)})",
                    **style)
    _finish_axes(fig, axes, names, unit, title, path, legend_cols=2, legend_size=7)


def _norm(logs, field: str, ylabel: str, title: str, path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for log in logs:
        values = getattr(log, field)
        if values.size and not np.all(np.isnan(values)):  # ANC has no L: skip it
            ax.plot(log.t, values, lw=1.2, label=_label(log), **_STYLE.get(log.controller, {}))
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_with(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


def paper_figures(logs: list[FlightLog], out_dir: str | Path) -> list[Path]:
    """Write the eight figures (PNG) for ``logs`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    paths = [out / f for f in (
        "fig3_attitude.png", "fig4_f13.png", "fig5_wc_norm.png", "fig6_l1_norm.png",
        "fig7_position.png", "fig8_f2.png", "fig9_wb_norm.png", "fig10_l2_norm.png",
    )]
    _three_axes(logs, lambda g: g.eta, lambda g: g.eta_d, _AXES_ETA, "rad",
                "Attitude tracking (Fig. 3)", paths[0], "reference")
    _estimate(logs, "f13_hat", "f13_true", ("F13,1", "F13,2", "F13,3"), "N m",
              "F13: NN estimate against the true value (Fig. 4)", paths[1])
    _norm(logs, "w_c_norm", "|W_c|", "Rotational NN weights (Fig. 5)", paths[2])
    _norm(logs, "l1_norm", "|L1|", "Rotational leakage term L1 (Fig. 6)", paths[3])
    _three_axes(logs, lambda g: g.xi, lambda g: g.xi_d, _AXES_XI, "m",
                "Position tracking (Fig. 7)", paths[4], "reference")
    _estimate(logs, "f2_hat", "f2_true", ("F2,x", "F2,y", "F2,z"), "m/s^2",
              "F2: NN estimate against the true value (Fig. 8)", paths[5])
    _norm(logs, "w_b_norm", "|W_b|", "Translational NN weights (Fig. 9)", paths[6])
    _norm(logs, "l2_norm", "|L2|", "Translational leakage term L2 (Fig. 10)", paths[7])
    return paths


def flight_figure(log: FlightLog, path: str | Path) -> Path:
    """One summary figure of a flight (PNG): position and attitude against their references,
    and, for MuJoCo runs, the gimbal angles and rotor thrusts. Returns the path."""
    plt = _pyplot()
    mujoco_run = log.servo is not None
    rows = 4 if mujoco_run else 2
    fig, axes = plt.subplots(rows, 1, figsize=(8, 2.3 * rows), sharex=True)
    colors = ("tab:red", "tab:green", "tab:blue", "tab:purple")
    for ax, value, ref, names, unit, title in (
        (axes[0], log.xi, log.xi_d, _AXES_XI, "m", "position"),
        (axes[1], log.eta, log.eta_d, _AXES_ETA, "rad", "attitude"),
    ):
        for i in range(3):
            ax.plot(log.t, ref[:, i], color=colors[i], lw=0.8, ls="--")
            ax.plot(log.t, value[:, i], color=colors[i], lw=1.3, label=names[i])
        ax.set_ylabel(f"{title} [{unit}]")
        ax.legend(loc="upper right", fontsize=8, ncol=3)
        ax.grid(alpha=0.3)
    if mujoco_run:
        for i in range(log.servo.shape[1]):
            axes[2].plot(log.t, log.servo[:, i], color=colors[i], lw=1.0, label=f"servo{i + 1}")
            axes[2].plot(log.t, log.push[:, i], color=colors[i], lw=1.0, ls=":")
            axes[3].plot(log.t, log.thrust[:, i], color=colors[i], lw=1.0, label=f"rotor {i + 1}")
        axes[2].set_ylabel("tilt [rad]")
        axes[2].legend(loc="upper right", fontsize=7, ncol=4, title="solid servo, dotted push",
                       title_fontsize=7)
        axes[3].set_ylabel("thrust [N]")
        axes[3].legend(loc="upper right", fontsize=7, ncol=4)
        for ax in axes[2:]:
            ax.grid(alpha=0.3)
    axes[0].set_title(f"{log.controller.upper()} on the {log.plant} plant: flown (solid) "
                      f"against reference (dashed), status {log.status}")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    save_with(path, lambda p: fig.savefig(p, dpi=100, format="png"))
    plt.close(fig)
    return Path(path)
