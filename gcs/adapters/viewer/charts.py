"""The live tracking-error charts (viser's uPlot): the UGV's lateral/longitudinal
error and, per UAV, its x/y/z error to the formation reference (eq. 5) and yaw error.

History is sampled by the frames' own clock at ``CHART_SAMPLE_HZ`` into rings on the
server, and the last ``CHART_S`` seconds are pushed as whole columns; viser replays
the newest data to a page that connects later, so a page opened mid-run gets the
history.

What the page may be sent (why :func:`chart_columns` exists): viser's uPlot component
keeps the x range *relative* to the data's extent across updates, computed from the x
column's min and max. Empty columns make that extent ``(+inf, -inf)``; the relative
range becomes NaN once and stays NaN for every later update, so a page that connected
before the first sample (any page opened at the start of a run) drew axes and never a
line. And a single NaN in a y column makes uPlot's auto scale NaN, which blanks the
chart until it leaves the window. So the columns sent always hold at least one row,
and only finite rows; with no finite row yet, one placeholder row at the current time
whose y values are NaN (nothing drawn, and the first real rows rescale the chart).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from gcs.adapters.viewer._util import Ring, yield_gil

CHART_S = 30.0
"""Window the charts show (s of mission clock)."""
CHART_SAMPLE_HZ = 10.0
"""Rows per second of mission clock kept for the charts."""

UGV_SERIES = ("ugv_lateral_m", "ugv_longitudinal_m")
UAV_SERIES = ("x_m", "y_m", "z_m", "yaw_deg")

# Stroke colours of the series (the browser tests look for these pixels).
LATERAL_RGB = (214, 69, 65)
LONGITUDINAL_RGB = (38, 110, 206)
X_RGB = (214, 69, 65)
Y_RGB = (46, 160, 67)
Z_RGB = (38, 110, 206)
YAW_RGB = (153, 153, 153)


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def chart_columns(rows: np.ndarray, *, t_min_s: float, t_now_s: float) -> tuple[np.ndarray, ...]:
    """The columns to send for ``rows`` (``(n, k)``: time, then k-1 series): the rows
    at or after ``t_min_s`` whose values are all finite, oldest first; never empty (see
    the module docstring): with none, one row ``(t_now_s, NaN, ...)``."""
    rows = np.asarray(rows, dtype=np.float64)
    keep = rows[(rows[:, 0] >= t_min_s) & np.all(np.isfinite(rows), axis=1)]
    if len(keep) == 0:
        t = t_now_s if math.isfinite(t_now_s) else 0.0
        keep = np.full((1, rows.shape[1]), np.nan)
        keep[0, 0] = t
    return tuple(np.ascontiguousarray(keep[:, i]) for i in range(keep.shape[1]))


class Charts:
    """The charts of one page: build them in the panel (inside the caller's folder
    context), sample frames into rings, push the window to the page."""

    def __init__(self, gui: Any, uplot: Any, folder: Any, uav_names: list[str]) -> None:
        self._gui = gui
        self._uplot = uplot
        self._folder = folder
        self._last_sample_t = -math.inf
        self._last_t = -math.inf
        self.dirty = False
        n = int(CHART_S * CHART_SAMPLE_HZ) + 1
        with folder:
            self.ugv = gui.add_uplot(
                chart_columns(np.zeros((0, 3)), t_min_s=-math.inf, t_now_s=0.0),
                (
                    uplot.Series(label="t [s]"),
                    uplot.Series(label="lateral [m]", stroke=_hex(LATERAL_RGB), width=2),
                    uplot.Series(label="longitudinal [m]", stroke=_hex(LONGITUDINAL_RGB), width=2),
                ),
                title="UGV",
                scales={"x": uplot.Scale(time=False)},
                aspect=2.5,
            )
        self._ugv_ring = Ring(n, 1 + len(UGV_SERIES))
        self._ring_size = n
        self.uavs: dict[str, Any] = {}
        self._uav_rings: dict[str, Ring] = {}
        for name in uav_names:
            self.ensure_uav(name)

    def ensure_uav(self, name: str) -> Any:
        """The chart of UAV ``name``, added at the end of the folder on first sight."""
        chart = self.uavs.get(name)
        if chart is not None:
            return chart
        uplot = self._uplot
        with self._folder:
            chart = self._gui.add_uplot(
                chart_columns(np.zeros((0, 5)), t_min_s=-math.inf, t_now_s=max(self._last_t, 0.0)),
                (
                    uplot.Series(label="t [s]"),
                    uplot.Series(label="x [m]", stroke=_hex(X_RGB), width=2, scale="m"),
                    uplot.Series(label="y [m]", stroke=_hex(Y_RGB), width=2, scale="m"),
                    uplot.Series(label="z [m]", stroke=_hex(Z_RGB), width=2, scale="m"),
                    uplot.Series(label="yaw [deg]", stroke=_hex(YAW_RGB), width=1.5, scale="deg", dash=(4.0, 3.0)),
                ),
                title=f"UAV {name}",
                scales={"x": uplot.Scale(time=False), "m": uplot.Scale(auto=True), "deg": uplot.Scale(auto=True)},
                axes=(
                    uplot.Axis(),
                    uplot.Axis(scale="m", label="m"),
                    uplot.Axis(scale="deg", side=1, label="deg", grid={"show": False}),
                ),
                aspect=2.5,
            )
        self.uavs[name] = chart
        self._uav_rings[name] = Ring(self._ring_size, 1 + len(UAV_SERIES))
        return chart

    def sample(self, t_s: float, errors: Mapping[str, Any]) -> None:
        """Keep a row per series at ``CHART_SAMPLE_HZ`` of the mission clock; a clock
        that went back (a new run) starts the history afresh."""
        if not math.isfinite(t_s):
            return
        if t_s < self._last_t:
            self._ugv_ring.clear()
            for ring in self._uav_rings.values():
                ring.clear()
            self._last_sample_t = -math.inf
        self._last_t = t_s
        if t_s - self._last_sample_t < 1.0 / CHART_SAMPLE_HZ - 1e-9:
            return
        self._last_sample_t = t_s
        self._ugv_ring.append((t_s, *(float(errors.get(k, math.nan)) for k in UGV_SERIES)))
        for name, ring in self._uav_rings.items():
            ue = errors.get(name) or {}
            ring.append((t_s, *(float(ue.get(k, math.nan)) for k in UAV_SERIES)))
        self.dirty = True

    def push(self) -> None:
        """Send the last ``CHART_S`` seconds of every chart."""
        self.dirty = False
        t_min = self._last_t - CHART_S
        pairs = [(self._ugv_ring, self.ugv), *((self._uav_rings[n], c) for n, c in self.uavs.items())]
        for ring, handle in pairs:
            handle.data = chart_columns(ring.rows(), t_min_s=t_min, t_now_s=self._last_t)
            yield_gil()
