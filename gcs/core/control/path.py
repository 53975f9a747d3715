"""The planned UGV path: geometry of a smooth planar curve and the queries on it.

The UGV of Li & Zhu (2022) is the leader: it follows a planned trajectory from
(-2.0, -0.2) to (0.5, 1.6) (section 4) with pure pursuit (eq. 22) on the rear axle.
:class:`Path` is that curve through waypoints, resampled densely and uniformly in arc
length, with heading and curvature at every sample, a cheap closest-point query
(:meth:`Path.project`: the along-track position and the signed cross-track, i.e.
lateral, error of the metrics) and the circle-path exit point pure pursuit aims at
(:meth:`Path.circle_target`).

Apart from the speed profile (:mod:`gcs.core.control.speed_profile`) because it is
geometry only, with no time in it: the car's steering, the error metrics, the recorders
and the viewer need the path alone. ``gcs.core.control.trajectory`` re-exports both.

World frame ENU, yaw counter-clockwise from +x; SI units throughout.
Pure core: no clocks, threads, sockets or files.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline

__all__ = [
    "DEFAULT_WAYPOINTS_M",
    "Path",
    "Projection",
    "Smoothing",
]

Smoothing = Literal["cubic", "catmull_rom"]
"""How :meth:`Path.from_waypoints` interpolates: a natural cubic spline on the
chord-length parameter (C2, continuous curvature; the default) or a centripetal
Catmull-Rom spline (C1, never overshoots or cusps between unevenly spaced points)."""

DEFAULT_WAYPOINTS_M: tuple[tuple[float, float], ...] = (
    (-2.0, -0.2),
    (-1.3, -0.15),
    (-0.6, 0.25),
    (-0.1, 0.9),
    (0.5, 1.6),
)
"""The paper's start (-2.0, -0.2) and end (0.5, 1.6) points (section 4) joined by a
gentle S; with the default cubic smoothing the tightest radius is about 1.3 m, well
above the ~0.47 m a QCar (wheelbase 0.256 m, steering limit 0.5 rad) can turn."""

_TWO_PI = 2.0 * math.pi
_MIN_WAYPOINT_GAP_M = 1e-6


def _wrap(angle_rad: float) -> float:
    """Wrap to (-pi, pi]."""
    a = math.remainder(angle_rad, _TWO_PI)
    return math.pi if a == -math.pi else a


class Projection(NamedTuple):
    """Closest point of a :class:`Path` to a query point (see :meth:`Path.project`).

    A NamedTuple rather than a frozen dataclass: it is built on every control tick
    and costs a third as much to construct.
    """

    s_m: float
    """Arc length of the closest point, in [0, length_m]; continuous (segments, not vertices)."""
    lateral_m: float
    """Signed cross-track distance, positive when the point is LEFT of the path direction."""
    index: int  # type: ignore[assignment]  # (shadows tuple.index; mypy objects)
    """Index of the path segment (vertex index..index+1) holding the closest point."""
    heading_rad: float
    """Path heading at s_m, in (-pi, pi]."""
    x_m: float
    """World x of the closest path point."""
    y_m: float
    """World y of the closest path point."""


def _as_waypoints(waypoints_m: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    try:
        pts = np.array(waypoints_m, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"waypoints must be a sequence of (x, y) numbers: {exc}") from None
    if pts.ndim == 0 or len(pts) < 2:
        raise ValueError(f"a path needs at least 2 waypoints, got {0 if pts.ndim == 0 else len(pts)}")
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"waypoints must have shape (n, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise ValueError(f"waypoint {bad} is not finite: {pts[bad].tolist()}")
    gaps = np.hypot(*np.diff(pts, axis=0).T)
    if np.any(gaps < _MIN_WAYPOINT_GAP_M):
        i = int(np.flatnonzero(gaps < _MIN_WAYPOINT_GAP_M)[0])
        raise ValueError(
            f"waypoints {i} and {i + 1} repeat the same point {pts[i].tolist()} "
            f"(consecutive waypoints must be at least {_MIN_WAYPOINT_GAP_M} m apart)"
        )
    return pts


def _spline(pts: np.ndarray, smoothing: str) -> tuple[CubicSpline | CubicHermiteSpline, float]:
    """A vector spline r(u) through pts and the parameter's end value."""
    if smoothing == "cubic":
        # Chord-length parameter keeps |r'(u)| close to 1, so the curve does not bunch
        # up or overshoot where waypoints are unevenly spaced; natural ends put zero
        # curvature at the start and the end, where the car starts and stops straight.
        u = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
        return CubicSpline(u, pts, axis=0, bc_type="natural"), float(u[-1])
    if smoothing == "catmull_rom":
        # Centripetal (alpha = 1/2) knots; tangents of the Barry-Goldman form, which
        # make a C1 cubic Hermite spline. Phantom end points mirror the end segments.
        ext = np.vstack((2.0 * pts[0] - pts[1], pts, 2.0 * pts[-1] - pts[-2]))
        dt = np.sqrt(np.hypot(*np.diff(ext, axis=0).T))
        t = np.concatenate(([0.0], np.cumsum(dt)))
        p0, p1, p2 = ext[:-2], ext[1:-1], ext[2:]
        t0, t1, t2 = t[:-2, None], t[1:-1, None], t[2:, None]
        tangents = (p1 - p0) / (t1 - t0) - (p2 - p0) / (t2 - t0) + (p2 - p1) / (t2 - t1)
        knots = t[1:-1] - t[1]
        return CubicHermiteSpline(knots, pts, tangents, axis=0), float(knots[-1])
    raise ValueError(f"unknown smoothing {smoothing!r}; use 'cubic' or 'catmull_rom'")


@dataclass(frozen=True, eq=False)
class Path:
    """A planar path densely sampled (nearly uniformly) in arc length.

    Vertices are joined by straight segments; ``s_m`` is the exact cumulative chord
    length of that polyline, so lengths and projections are self-consistent. Heading
    and curvature are those of the smooth curve at each vertex (not finite
    differences) and are interpolated linearly in s between vertices.

    Build one with :meth:`from_waypoints`; the arrays are read-only.
    """

    x_m: np.ndarray
    """Vertex world x, shape (n,)."""
    y_m: np.ndarray
    """Vertex world y, shape (n,)."""
    s_m: np.ndarray
    """Cumulative arc length at each vertex, s_m[0] == 0, strictly increasing."""
    heading_rad: np.ndarray
    """Tangent heading at each vertex, unwrapped (continuous; wrap it for display)."""
    curvature_1pm: np.ndarray
    """Signed curvature at each vertex, 1/m, positive turning left (counter-clockwise)."""

    # Plain-float copies for the hot queries: indexing a Python list is several times
    # cheaper than indexing a numpy array element by element.
    _xs: list[float] = field(init=False, repr=False)
    _ys: list[float] = field(init=False, repr=False)
    _ss: list[float] = field(init=False, repr=False)
    _ux: list[float] = field(init=False, repr=False)
    _uy: list[float] = field(init=False, repr=False)
    _seg: list[float] = field(init=False, repr=False)
    _hd: list[float] = field(init=False, repr=False)
    _kp: list[float] = field(init=False, repr=False)
    _ds_mean_m: float = field(init=False, repr=False)
    _ux_a: np.ndarray = field(init=False, repr=False)
    _uy_a: np.ndarray = field(init=False, repr=False)
    _seg_a: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("x_m", "y_m", "s_m", "heading_rad", "curvature_1pm"):
            a = np.array(getattr(self, name), dtype=float)
            if a.ndim != 1:
                raise ValueError(f"Path.{name} must be 1-D, got shape {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"Path.{name} contains non-finite values")
            a.setflags(write=False)
            arrays[name] = a
            object.__setattr__(self, name, a)
        n = arrays["x_m"].size
        if n < 2 or any(a.size != n for a in arrays.values()):
            raise ValueError(f"Path arrays must all have the same length >= 2, got {[a.size for a in arrays.values()]}")
        dx = np.diff(arrays["x_m"])
        dy = np.diff(arrays["y_m"])
        seg = np.hypot(dx, dy)
        if np.any(seg <= 0.0):
            raise ValueError("Path has repeated consecutive vertices")
        if arrays["s_m"][0] != 0.0 or not np.allclose(np.diff(arrays["s_m"]), seg, rtol=1e-9, atol=1e-12):
            raise ValueError("Path.s_m must start at 0 and be the cumulative vertex distance")
        set_ = object.__setattr__
        set_(self, "_xs", arrays["x_m"].tolist())
        set_(self, "_ys", arrays["y_m"].tolist())
        set_(self, "_ss", arrays["s_m"].tolist())
        set_(self, "_ux", (dx / seg).tolist())
        set_(self, "_uy", (dy / seg).tolist())
        set_(self, "_seg", seg.tolist())
        set_(self, "_hd", arrays["heading_rad"].tolist())
        set_(self, "_kp", arrays["curvature_1pm"].tolist())
        set_(self, "_ds_mean_m", float(arrays["s_m"][-1]) / (n - 1))
        set_(self, "_ux_a", dx / seg)
        set_(self, "_uy_a", dy / seg)
        set_(self, "_seg_a", seg)

    # ------------------------------------------------------------------ building

    @classmethod
    def from_waypoints(
        cls,
        waypoints_m: Sequence[Sequence[float]] | np.ndarray,
        *,
        spacing_m: float = 0.01,
        smoothing: Smoothing = "cubic",
    ) -> Path:
        """Smooth a path through ``waypoints_m`` and resample it every ~``spacing_m``.

        Two waypoints give the straight segment between them. Raises ValueError for
        fewer than two waypoints, non-finite values, consecutive repeated points, a
        non-positive spacing or an unknown smoothing.
        """
        pts = _as_waypoints(waypoints_m)
        if not (math.isfinite(spacing_m) and spacing_m > 0.0):
            raise ValueError(f"spacing_m must be a positive finite number, got {spacing_m!r}")
        if smoothing not in ("cubic", "catmull_rom"):
            raise ValueError(f"unknown smoothing {smoothing!r}; use 'cubic' or 'catmull_rom'")

        if pts.shape[0] == 2:
            chord = float(np.hypot(*(pts[1] - pts[0])))
            n = max(2, math.ceil(chord / spacing_m) + 1)
            w = np.linspace(0.0, 1.0, n)
            x = pts[0, 0] + w * (pts[1, 0] - pts[0, 0])
            y = pts[0, 1] + w * (pts[1, 1] - pts[0, 1])
            heading = np.full(n, math.atan2(pts[1, 1] - pts[0, 1], pts[1, 0] - pts[0, 0]))
            curvature = np.zeros(n)
        else:
            r, u_end = _spline(pts, smoothing)
            # Arc length of the smooth curve from a fine polyline, then invert s(u) to
            # place the output vertices uniformly in arc length.
            chords_m = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
            u_fine = np.linspace(0.0, u_end, 16 * (pts.shape[0] - 1) + 8 * math.ceil(chords_m / spacing_m))
            p_fine = r(u_fine)
            s_fine = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(p_fine, axis=0).T))))
            n = max(3, math.ceil(s_fine[-1] / spacing_m) + 1)
            u = np.interp(np.linspace(0.0, s_fine[-1], n), s_fine, u_fine)
            u[-1] = u_end
            p, d1, d2 = r(u), r(u, 1), r(u, 2)
            x, y = p[:, 0], p[:, 1]
            heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
            speed = np.hypot(d1[:, 0], d1[:, 1])
            curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
        s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
        return cls(x_m=x, y_m=y, s_m=s, heading_rad=heading, curvature_1pm=curvature)

    # ------------------------------------------------------------------ queries

    @property
    def length_m(self) -> float:
        """Total arc length."""
        return self._ss[-1]

    def _locate(self, s_m: float) -> tuple[int, float]:
        """Segment index and the fraction along it for arc length s (clamped)."""
        ss = self._ss
        if s_m <= 0.0:
            return 0, 0.0
        if s_m >= ss[-1]:
            return len(ss) - 2, 1.0
        i = bisect.bisect_right(ss, s_m) - 1
        return i, (s_m - ss[i]) / self._seg[i]

    def point_at(self, s_m: float) -> tuple[float, float]:
        """World (x, y) at arc length s_m, clamped to [0, length_m]."""
        i, w = self._locate(s_m)
        xs, ys = self._xs, self._ys
        return xs[i] + w * (xs[i + 1] - xs[i]), ys[i] + w * (ys[i + 1] - ys[i])

    def heading_at(self, s_m: float) -> float:
        """Tangent heading at arc length s_m (clamped), in (-pi, pi]."""
        i, w = self._locate(s_m)
        hd = self._hd
        return _wrap(hd[i] + w * (hd[i + 1] - hd[i]))

    def curvature_at(self, s_m: float) -> float:
        """Signed curvature (1/m, positive to the left) at arc length s_m (clamped)."""
        i, w = self._locate(s_m)
        kp = self._kp
        return kp[i] + w * (kp[i + 1] - kp[i])

    def project(
        self,
        x_m: float,
        y_m: float,
        *,
        s_hint_m: float | None = None,
        window_m: float = 0.5,
    ) -> Projection:
        """Closest point of the path to (x_m, y_m).

        Without a hint every segment is checked (vectorised). With ``s_hint_m`` (the
        previous answer) the search walks from the hint's segment downhill in
        distance, at most ``window_m`` of arc either way: a car moves a centimetre
        or so per control tick, so this costs a handful of segment checks. If the
        minimum found lies on the window's edge with the distance still decreasing
        beyond it (the car moved further than the window since the hint, or the hint
        is stale), the search falls back to the global one, so a bad hint costs time,
        never a wrong answer. A point farther from the path than its local radius of
        curvature (or beside a path that doubles back) can have several local
        minima; the windowed search then keeps the branch near the hint, which is
        what tracking wants.

        ``lateral_m`` is the cross product of the closest segment's direction with
        the offset: inside a segment that is the signed distance; beyond the path's
        ends it is the offset from the end tangent line (so a car that overshoots
        the end along the path shows no lateral error), and s_m is clamped.
        """
        if s_hint_m is None or not math.isfinite(s_hint_m):
            i, t = self._project_global(x_m, y_m)
        else:
            i, t = self._project_local(x_m, y_m, s_hint_m, window_m)
        xs, ys, ux, uy = self._xs, self._ys, self._ux, self._uy
        ex = x_m - xs[i]
        ey = y_m - ys[i]
        uxi = ux[i]
        uyi = uy[i]
        seg = self._seg[i]
        hd = self._hd
        return Projection(
            self._ss[i] + t,
            uxi * ey - uyi * ex,
            i,
            _wrap(hd[i] + (t / seg) * (hd[i + 1] - hd[i])),
            xs[i] + t * uxi,
            ys[i] + t * uyi,
        )

    def circle_target(
        self,
        cx_m: float,
        cy_m: float,
        radius_m: float,
        *,
        start: Projection,
    ) -> tuple[float, float, float, bool]:
        """First point ahead of ``start`` where the path leaves a circle (pure pursuit's target).

        ``start`` must be the projection of the circle's centre (x, y) = (cx_m, cy_m)
        onto this path. The path is treated as continuing along its final tangent
        past its end, so near the end the target slides out along that line and a
        car keeps aiming straight at the end instead of turning back to it.

        Returns (x_m, y_m, s_m, reached): the exact segment-circle intersection and
        its arc length (s_m > length_m on the extension), reached True; or, when the
        circle does not reach the path (the centre is farther than radius_m from
        it), the closest point of the (extended) path and reached False.
        """
        xs, ys, ux, uy, seg, ss = self._xs, self._ys, self._ux, self._uy, self._seg, self._ss
        last = len(seg) - 1
        r2 = radius_m * radius_m
        i = start.index
        fx, fy, fs = start.x_m, start.y_m, start.s_m
        on_ray = False
        if i == last:
            along = (cx_m - xs[-1]) * ux[last] + (cy_m - ys[-1]) * uy[last]
            if along > 0.0:
                # Past the end: the foot of the perpendicular on the extension is closer.
                on_ray = True
                fx = xs[-1] + along * ux[last]
                fy = ys[-1] + along * uy[last]
                fs = ss[-1] + along
        ex = fx - cx_m
        ey = fy - cy_m
        d2 = ex * ex + ey * ey
        if d2 >= r2:
            return fx, fy, fs, False
        if not on_ray:
            # Every point less than (radius - d) of arc ahead of the foot is strictly
            # inside the circle (chord <= arc), so the exit cannot be there: skip it.
            k, _ = self._locate(fs + (radius_m - math.sqrt(d2)))
            if k < i:
                k = i
            while k <= last:
                qx = xs[k + 1] - cx_m
                qy = ys[k + 1] - cy_m
                if qx * qx + qy * qy > r2:
                    # This segment starts inside (all before it did) and ends outside:
                    # the larger root of |P_k + t u - c|^2 = r^2 is the exit.
                    px = xs[k] - cx_m
                    py = ys[k] - cy_m
                    b = px * ux[k] + py * uy[k]
                    disc = b * b - (px * px + py * py - r2)
                    t = -b + math.sqrt(disc if disc > 0.0 else 0.0)
                    if t > seg[k]:
                        t = seg[k]
                    elif t < 0.0:
                        t = 0.0
                    return xs[k] + t * ux[k], ys[k] + t * uy[k], ss[k] + t, True
                k += 1
        # The circle holds the rest of the path: its exit lies on the extension.
        px = xs[-1] - cx_m
        py = ys[-1] - cy_m
        b = px * ux[last] + py * uy[last]
        disc = b * b - (px * px + py * py - r2)
        t = -b + math.sqrt(disc if disc > 0.0 else 0.0)
        if t < 0.0:
            t = 0.0
        return xs[-1] + t * ux[last], ys[-1] + t * uy[last], ss[-1] + t, True

    def _project_local(self, px: float, py: float, s_hint_m: float, window_m: float) -> tuple[int, float]:
        xs, ys, ux, uy, seg = self._xs, self._ys, self._ux, self._uy, self._seg
        last = len(seg) - 1
        i0, _ = self._locate(s_hint_m)
        w = math.ceil(window_m / self._ds_mean_m) if window_m > 0.0 else 1
        lo = i0 - w if i0 > w else 0
        hi = i0 + w if i0 + w < last else last
        best = math.inf
        t_best = 0.0
        i = i0
        # Walk downhill in distance from the hint's segment, forward first (the car
        # usually moved forward); the squared distance to consecutive segments is
        # unimodal near a smooth path, so the first rise ends the walk. The body is
        # the segment projection, inlined: this is the hottest loop of a tick.
        for step in (1, -1):
            j = i0 if step == 1 else i0 - 1
            moved = False
            while lo <= j <= hi:
                dx = px - xs[j]
                dy = py - ys[j]
                uxj = ux[j]
                uyj = uy[j]
                t = dx * uxj + dy * uyj
                if t < 0.0:
                    t = 0.0
                elif t > seg[j]:
                    t = seg[j]
                ex = dx - t * uxj
                ey = dy - t * uyj
                d = ex * ex + ey * ey
                if d >= best:
                    break
                best = d
                t_best = t
                i = j
                moved = j != i0
                j += step
            else:
                if 0 <= j <= last and self._segment_d2(j, px, py) < best:
                    # The window's best is on its edge and the path keeps getting
                    # closer beyond it: the hint is stale, search everything.
                    return self._project_global(px, py)
            if moved:
                break
        return i, t_best

    def _segment_d2(self, j: int, px: float, py: float) -> float:
        dx = px - self._xs[j]
        dy = py - self._ys[j]
        t = min(max(dx * self._ux[j] + dy * self._uy[j], 0.0), self._seg[j])
        ex = dx - t * self._ux[j]
        ey = dy - t * self._uy[j]
        return ex * ex + ey * ey

    def _project_global(self, px: float, py: float) -> tuple[int, float]:
        x = self.x_m
        y = self.y_m
        ux = self._ux_a
        uy = self._uy_a
        dx = px - x[:-1]
        dy = py - y[:-1]
        t = np.clip(dx * ux + dy * uy, 0.0, self._seg_a)
        ex = dx - t * ux
        ey = dy - t * uy
        i = int(np.argmin(ex * ex + ey * ey))
        return i, float(t[i])
