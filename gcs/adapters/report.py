"""report.png: trajectories and tracking errors, laid out like the paper's Figs. 8-11."""

from __future__ import annotations

import math
import pathlib

import matplotlib

matplotlib.use("Agg")  # files only; never a window (CI and servers have no screen)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gcs.core.control.trajectory import Path  # noqa: E402
from gcs.core.metrics import Series  # noqa: E402


def _finish(ax, title: str, ylabel: str, *, xlabel: str = "t [s]", legend_size: int = 7) -> None:
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=legend_size)
    ax.grid(alpha=0.3)


def write_report(path_out: str | pathlib.Path, *, path: Path, series: Series, metrics: dict) -> pathlib.Path:
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    t = np.asarray(series.t_s)
    t = t - t[0] if t.size else t

    ax = axes[0, 0]
    ax.plot(path.x_m, path.y_m, "k--", lw=1, label="planned path")
    if series.ugv_xy:
        u = np.asarray(series.ugv_xy)
        ax.plot(u[:, 0], u[:, 1], "tab:red", lw=1.5, label="UGV")
    for name, d in series.uav.items():
        if d["xyz"]:
            a = np.asarray(d["xyz"])
            r = np.asarray(d["ref_xy"])
            ax.plot(a[:, 0], a[:, 1], lw=1.5, label=f"{name}")
            ax.plot(r[:, 0], r[:, 1], ":", lw=1, label=f"{name} x_RF (eq. 5)")
    ax.set_aspect("equal", adjustable="datalim")
    _finish(ax, "Trajectories (cf. Fig. 8)", "y [m]", xlabel="x [m]")

    ax = axes[0, 1]
    ax.plot(t, series.ugv_lateral_m, label="lateral")
    ax.plot(t, series.ugv_longitudinal_m, label="longitudinal")
    ax.axhline(0.1, color="k", lw=0.5, ls="--")
    ax.axhline(-0.1, color="k", lw=0.5, ls="--")
    _finish(ax, "UGV tracking error (cf. Fig. 9)", "m", legend_size=8)

    ax = axes[0, 2]
    for name, d in series.uav.items():
        ax.plot(t, d["ex"], label=f"{name} x")
        ax.plot(t, d["ey"], label=f"{name} y")
        ax.plot(t, d["ez"], label=f"{name} z")
    _finish(ax, "UAV position error vs formation reference (cf. Fig. 10)", "m", legend_size=7)

    ax = axes[1, 0]
    ax.plot(t, np.degrees(series.ugv_yaw_rad), "k--", label="UGV heading = psi_RF")
    for name, d in series.uav.items():
        ax.plot(t, np.degrees(d["yaw"]), label=f"{name} yaw")
    _finish(ax, "Yaw (cf. Fig. 11)", "deg", legend_size=7)

    ax = axes[1, 1]
    for name, d in series.uav.items():
        ax.plot(t, np.degrees(d["roll"]), label=f"{name} roll")
        ax.plot(t, np.degrees(d["pitch"]), label=f"{name} pitch")
    _finish(ax, "Attitude (cf. Fig. 11)", "deg", legend_size=7)

    ax = axes[1, 2]
    ax.axis("off")
    lines = [f"completed: {metrics.get('completed')}", f"source: {metrics.get('source')}", ""]
    for group in ("ugv", "uav"):
        for k, v in metrics.get(group, {}).items():
            lines.append(f"{group}.{k}: {v:.4f}" if isinstance(v, float) and math.isfinite(v) else f"{group}.{k}: {v}")
    lines.append("")
    lines.append(f"realtime factor: {metrics.get('realtime_factor')}")
    lines.append(f"failsafes: {len(metrics.get('failsafes', []))}")
    ax.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=9)

    out = pathlib.Path(path_out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
