"""report.png: the run laid out like the paper's Figs. 8-11, with its bounds dashed.

Rows: Fig. 8 (the team's spatial trajectory) and Fig. 9 (the UGV's path and its
lateral/longitudinal errors); Fig. 10 (the UAV's x and y against the formation
reference x_RF of eq. 5, and its x/y/z errors); Fig. 11 (yaw against the UGV's heading,
roll and pitch), then the metrics. Every bound of ``gcs.core.metrics.PAPER_BOUNDS`` is a
dashed line on the panel of its error.

:func:`write_report` draws from the live run's series; :func:`render_run` redraws a run
folder from its telemetry.jsonl and metrics.json (``tandem report RUN_DIR``), replaying
the rows through the same :class:`~gcs.core.metrics.MetricsAccumulator` the run used.
"""

from __future__ import annotations

import json
import math
import pathlib

import matplotlib

matplotlib.use("Agg")  # files only; never a window (CI and servers have no screen)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gcs.core.control.trajectory import Path  # noqa: E402
from gcs.core.metrics import PAPER_BOUNDS, MetricsAccumulator, Series, metrics_table  # noqa: E402
from gcs.core.mission import Phase  # noqa: E402

_BOUND_STYLE = {"color": "0.25", "lw": 0.8, "ls": "--"}


def _bound(ax, value: float, label: str) -> None:
    """The paper's bound as a symmetric pair of dashed lines (one legend entry)."""
    ax.axhline(value, label=label, **_BOUND_STYLE)
    ax.axhline(-value, **_BOUND_STYLE)


def _finish(ax, title: str, ylabel: str, *, xlabel: str = "t [s]", ncol: int = 1) -> None:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=ncol, loc="best", framealpha=0.8)
    ax.grid(alpha=0.3)


def write_report(path_out: str | pathlib.Path, *, path: Path, series: Series, metrics: dict) -> pathlib.Path:
    """Draw report.png from a run's series (one row per cooperative-phase cycle)."""
    fig = draw_report(path=path, series=series, metrics=metrics)
    out = pathlib.Path(path_out)
    try:
        fig.savefig(out, dpi=DPI)
    finally:
        plt.close(fig)
    return out


DPI = 90


def draw_report(*, path: Path, series: Series, metrics: dict):
    """The report's matplotlib Figure (the caller saves and closes it)."""
    fig = plt.figure(figsize=(16, 13), layout="constrained")
    gs = fig.add_gridspec(3, 3)
    t = np.asarray(series.t_s, dtype=float)
    t = t - t[0] if t.size else t
    uavs = {n: d for n, d in series.uav.items() if d["xyz"]}

    # --- Fig. 8: the team in space
    ax = fig.add_subplot(gs[0, 0], projection="3d")
    ax.plot(path.x_m, path.y_m, np.zeros_like(path.x_m), "k--", lw=0.8, label="planned path")
    if series.ugv_xy:
        u = np.asarray(series.ugv_xy)
        ax.plot(u[:, 0], u[:, 1], np.zeros(len(u)), color="tab:red", lw=1.5, label="UGV")
    for name, d in uavs.items():
        a = np.asarray(d["xyz"])
        ax.plot(a[:, 0], a[:, 1], a[:, 2], lw=1.5, label=name)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("Cooperative trajectory (cf. Fig. 8)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")

    # --- Fig. 9: the UGV's path and errors
    ax = fig.add_subplot(gs[0, 1])
    if series.ugv_xy:
        u = np.asarray(series.ugv_xy)
        ax.plot(u[:, 0], u[:, 1], color="tab:blue", lw=2.0, label="UGV (rear axle)")
    # On top: the UGV's line covers it otherwise (their gap is millimetres).
    ax.plot(path.x_m, path.y_m, "r--", lw=1, label="planned path", zorder=3)
    ax.set_aspect("equal", adjustable="datalim")
    _finish(ax, "UGV trajectory (cf. Fig. 9)", "y [m]", xlabel="x [m]")

    ax = fig.add_subplot(gs[0, 2])
    ax.plot(t, series.ugv_lateral_m, label="lateral")
    ax.plot(t, series.ugv_longitudinal_m, label="longitudinal")
    _bound(ax, PAPER_BOUNDS[("ugv", "lateral_max_m")], "paper bound 0.1 m")
    _finish(ax, "UGV tracking errors (cf. Fig. 9)", "error [m]")

    # --- Fig. 10: UAV position against x_RF, and its errors
    ax = fig.add_subplot(gs[1, 0])
    for name, d in uavs.items():
        a = np.asarray(d["xyz"])
        r = np.asarray(d["ref_xy"])
        ax.plot(t, a[:, 0], color="tab:blue", lw=1.3, label=f"{name} x")
        ax.plot(t, r[:, 0], "r--", lw=1.0, label="x_RF")
        ax.plot(t, a[:, 1], color="tab:cyan", lw=1.3, label=f"{name} y")
        ax.plot(t, r[:, 1], "--", color="tab:orange", lw=1.0, label="y_RF")
    _finish(ax, "UAV x, y and reference (cf. Fig. 10)", "[m]", ncol=2)

    ax = fig.add_subplot(gs[1, 1])
    for name, d in uavs.items():
        ax.plot(t, d["ex"], label=f"{name} x")
        ax.plot(t, d["ey"], label=f"{name} y")
    ax.axhline(PAPER_BOUNDS[("uav", "x_max_m")], label="bound x 0.08 m", color="tab:blue", lw=0.8, ls="--")
    ax.axhline(-PAPER_BOUNDS[("uav", "x_max_m")], color="tab:blue", lw=0.8, ls="--")
    ax.axhline(PAPER_BOUNDS[("uav", "y_max_m")], label="bound y 0.09 m", color="tab:orange", lw=0.8, ls="--")
    ax.axhline(-PAPER_BOUNDS[("uav", "y_max_m")], color="tab:orange", lw=0.8, ls="--")
    _finish(ax, "UAV x/y error vs x_RF (cf. Fig. 10)", "error [m]", ncol=2)

    ax = fig.add_subplot(gs[1, 2])
    for name, d in uavs.items():
        a = np.asarray(d["xyz"])
        ax.plot(t, a[:, 2], color="tab:blue", lw=1.3, label=f"{name} z")
        ax.plot(t, a[:, 2] - np.asarray(d["ez"]), "r--", lw=1.0, label="z reference")
        ax.plot(t, d["ez"], color="tab:green", lw=1.0, label=f"{name} z error")
    _bound(ax, PAPER_BOUNDS[("uav", "z_max_m")], "paper bound 0.1 m")
    _finish(ax, "UAV height and error (cf. Fig. 10)", "[m]", ncol=2)

    # --- Fig. 11: attitude
    ax = fig.add_subplot(gs[2, 0])
    ax.plot(t, np.degrees(series.ugv_yaw_rad), "r--", lw=1.0, label="UGV heading = psi_RF")
    for name, d in uavs.items():
        ax.plot(t, np.degrees(d["yaw"]), color="tab:blue", lw=1.3, label=f"{name} yaw")
        ax.plot(t, np.degrees(d["eyaw"]), color="tab:green", lw=1.0, label=f"{name} yaw error")
    _bound(ax, PAPER_BOUNDS[("uav", "yaw_max_deg")], "paper bound 10 deg")
    _finish(ax, "Yaw (cf. Fig. 11)", "[deg]", ncol=2)

    ax = fig.add_subplot(gs[2, 1])
    for name, d in uavs.items():
        ax.plot(t, np.degrees(d["roll"]), label=f"{name} roll")
        ax.plot(t, np.degrees(d["pitch"]), label=f"{name} pitch")
    _bound(ax, PAPER_BOUNDS[("uav", "roll_max_deg")], "paper bound 5 deg")
    _finish(ax, "Roll and pitch (cf. Fig. 11)", "[deg]")

    ax = fig.add_subplot(gs[2, 2])
    ax.axis("off")
    ax.set_title("Metrics (cooperative phase)", fontsize=10)
    ax.text(0.0, 1.0, _table_text(metrics), va="top", ha="left", family="monospace", fontsize=8.5,
            transform=ax.transAxes)
    return fig


def _table_text(metrics: dict) -> str:
    try:
        text = metrics_table(metrics)
    except (KeyError, TypeError):  # a partial metrics object (a killed run): what there is
        text = "\n".join(f"{k}: {v}" for k, v in metrics.items() if not isinstance(v, (dict, list)))
    extra = []
    if "source" in metrics:
        extra.append(f"{'source':<28}{metrics['source']:>10}")
    if metrics.get("stop_reason"):
        extra.append(f"stop: {str(metrics['stop_reason'])[:40]}")
    return "\n".join([text, *extra])


# --- a run folder, again ---------------------------------------------------------------

def series_from_telemetry(rows, path: Path, followers) -> tuple[Series, str]:
    """Replay telemetry rows (``tandem.telemetry.v1``) of the cooperative phase through
    a :class:`MetricsAccumulator`: the series the run itself drew. Errors come from truth
    where the rows carry it (simulation), else from the fused estimates (then roll and
    pitch are unknown: the rows carry heading only). Velocities and yaw rates are
    backward differences of the logged poses. Returns the series and its source."""
    acc = MetricsAccumulator(path, followers, source="truth")
    names = list(followers)
    prev: tuple[float, tuple[float, float], float] | None = None
    used_mocap = False
    for row in rows:
        if row.get("phase") != str(Phase.COOPERATIVE):
            continue
        t = float(row["t_s"])
        truth, est = row.get("truth") or {}, row.get("est") or {}
        ugv = next((k for k in truth if k not in names), None) if truth else None
        if ugv is not None and all(n in truth for n in names):
            u = truth[ugv]
            ugv_xy, yaw = (u[0], u[1]), u[5]
            uavs = {n: ((truth[n][0], truth[n][1], truth[n][2]), (truth[n][3], truth[n][4], truth[n][5])) for n in names}
        else:
            ugv = next((k for k in est if k not in names), None)
            if ugv is None or not all(n in est for n in names):
                continue
            used_mocap = True
            u = est[ugv]
            ugv_xy, yaw = (u[0], u[1]), u[3]
            uavs = {n: ((est[n][0], est[n][1], est[n][2]), (math.nan, math.nan, est[n][3])) for n in names}
        if prev is not None and t > prev[0]:
            dt = t - prev[0]
            vel = ((ugv_xy[0] - prev[1][0]) / dt, (ugv_xy[1] - prev[1][1]) / dt)
            yaw_rate = math.remainder(yaw - prev[2], math.tau) / dt
        else:
            vel, yaw_rate = (0.0, 0.0), 0.0
        prev = (t, ugv_xy, yaw)
        acc.add(t, ugv_xy_m=ugv_xy, ugv_yaw_rad=yaw, ugv_velocity_mps=vel, ugv_yaw_rate_radps=yaw_rate,
                s_ref_m=float(row.get("s_ref_m", 0.0)), uavs=uavs)
    return acc.series, ("mocap" if used_mocap else "truth")


def read_jsonl(p: pathlib.Path) -> list[dict]:
    """The rows of a JSON-lines file; a line cut short by a crash is skipped."""
    rows = []
    with open(p, encoding="utf-8") as f:
        for line in f:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def render_run(run_dir: str | pathlib.Path, cfg) -> tuple[pathlib.Path, dict]:
    """Redraw ``run_dir``/report.png from its telemetry.jsonl and metrics.json; returns
    the PNG's path and the metrics (an empty object when metrics.json is missing, as
    after a crash)."""
    from gcs.core.station import formation_params

    run_dir = pathlib.Path(run_dir)
    tr = cfg.trajectory
    path = Path.from_waypoints(tr.waypoints_m, spacing_m=tr.spacing_m)
    rows = read_jsonl(run_dir / "telemetry.jsonl")
    series, _ = series_from_telemetry(rows, path, formation_params(cfg))
    mp = run_dir / "metrics.json"
    metrics = json.loads(mp.read_text(encoding="utf-8")) if mp.exists() else {}
    return write_report(run_dir / "report.png", path=path, series=series, metrics=metrics), metrics
