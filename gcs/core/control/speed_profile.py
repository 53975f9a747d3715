"""The time-parameterised speed profile along the planned UGV path.

The UGV of Li & Zhu (2022) runs its planned path with a feedforward + PI speed loop
(eq. 23) whose desired speed, and the longitudinal error of the metrics, come from a
reference moving along the path in time. :class:`SpeedProfile` is that reference: v(s)
limited by a top speed, by the lateral acceleration on curves and by forward/backward
acceleration passes, starting and ending at rest, and integrated exactly into s(t). Its
:meth:`SpeedProfile.reference_at` is evaluated every station tick.

Apart from the path's geometry (:mod:`gcs.core.control.path`) because it adds time and
the speed limits to it: a path is planned once from waypoints, a profile from a path
and the car's limits. ``gcs.core.control.trajectory`` re-exports both.

World frame ENU, yaw counter-clockwise from +x; SI units throughout.
Pure core: no clocks, threads, sockets or files.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from gcs.core.control.path import Path

__all__ = [
    "Reference",
    "SpeedProfile",
]


class Reference(NamedTuple):
    """The time-parameterised reference at one instant (see :meth:`SpeedProfile.reference_at`)."""

    s_m: float
    """Reference arc length along the path."""
    speed_mps: float
    """Reference speed ds/dt."""
    accel_mps2: float
    """Reference longitudinal acceleration d2s/dt2."""
    x_m: float
    """World x of the reference point."""
    y_m: float
    """World y of the reference point."""
    heading_rad: float
    """Path heading at the reference point, in (-pi, pi]."""


def _smooth_stop_cap(remaining_m: np.ndarray, v0_mps: float, accel_max_mps2: float) -> np.ndarray:
    """Speed cap of a raised-cosine stop from ``v0_mps``, by the distance still to go.

    v(t) = v0 (1 + cos(pi t / T)) / 2 over the stop time T = pi v0 / (2 a_max): the
    deceleration v0 pi / (2 T) sin(pi t / T) peaks at exactly ``accel_max_mps2`` and is
    zero at both ends (jerk bounded by a_max pi / T). With phi = pi (1 - t / T), the
    distance to go is d = c (phi - sin phi) with c = v0^2 / (4 a_max), and
    v = v0 (1 - cos phi) / 2; phi(d) is found by bisection (monotone). Beyond the stop
    distance c pi the cap is v0. Its deceleration never exceeds a_max, so the
    backward acceleration pass leaves it as it is.
    """
    d = np.asarray(remaining_m, dtype=float)
    c = v0_mps * v0_mps / (4.0 * accel_max_mps2)
    target = np.clip(d / c, 0.0, math.pi)
    lo = np.zeros_like(target)
    hi = np.full_like(target, math.pi)
    for _ in range(60):  # 2^-60 of pi: exact to the last bit that matters
        mid = 0.5 * (lo + hi)
        below = mid - np.sin(mid) < target
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    phi = 0.5 * (lo + hi)
    return np.where(d >= c * math.pi, v0_mps, 0.5 * v0_mps * (1.0 - np.cos(phi)))


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """Time-parameterised reference along a :class:`Path`, from rest to rest.

    v(s) is the largest speed that respects, at every knot, ``speed_max_mps``, the
    curve limit sqrt(lateral_accel_max / |curvature|), and ``accel_max_mps2`` in
    both directions (a forward pass from rest at s = 0 and a backward pass to rest at
    the end). Between knots v^2 is linear in s, i.e. the acceleration is constant, so
    s(t) is integrated exactly (dt = 2 ds / (v_i + v_i+1)) rather than by stepping.
    :meth:`reference_at` evaluates that closed form; the ``t_s``/``s_m``/... tables
    are the same curve sampled every ``dt_s`` for plotting and recording.
    """

    path: Path
    s_knots_m: np.ndarray
    """Arc length of each knot (the path vertices)."""
    speed_knots_mps: np.ndarray
    """Planned speed at each knot; 0 at the first and the last."""
    t_knots_s: np.ndarray
    """Time at which the reference passes each knot; t_knots_s[-1] is the duration."""
    accel_segments_mps2: np.ndarray
    """Constant acceleration between knot i and i+1, shape (n-1,)."""
    dt_s: float
    """Sample interval of the tables below."""
    t_s: np.ndarray
    """Sample times 0, dt_s, ..., duration_s (the last one exactly the duration)."""
    s_m: np.ndarray
    """Reference arc length at each sample time."""
    speed_mps: np.ndarray
    """Reference speed at each sample time."""
    accel_mps2: np.ndarray
    """Reference acceleration at each sample time."""

    _tk: list[float] = field(init=False, repr=False)
    _sk: list[float] = field(init=False, repr=False)
    _vk: list[float] = field(init=False, repr=False)
    _ak: list[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("s_knots_m", "speed_knots_mps", "t_knots_s", "accel_segments_mps2", "t_s", "s_m", "speed_mps", "accel_mps2"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "_tk", self.t_knots_s.tolist())
        object.__setattr__(self, "_sk", self.s_knots_m.tolist())
        object.__setattr__(self, "_vk", self.speed_knots_mps.tolist())
        object.__setattr__(self, "_ak", self.accel_segments_mps2.tolist())

    @classmethod
    def plan(
        cls,
        path: Path,
        *,
        speed_max_mps: float,
        accel_max_mps2: float,
        lateral_accel_max_mps2: float,
        dt_s: float = 0.01,
        smooth_stop: bool = False,
    ) -> SpeedProfile:
        """Plan the fastest rest-to-rest profile within the three limits.

        ``smooth_stop``: the final stop follows a raised-cosine speed from
        ``speed_max_mps`` (:func:`_smooth_stop_cap`) instead of braking at a constant
        ``accel_max_mps2``: the deceleration rises from zero and falls back to zero at
        rest, so it has no step at the onset of braking. That step is what a follower
        flying the leader's acceleration as feed-forward felt as a pitch jolt (2.5-2.6
        deg in ``tandem run``, against 1.5 deg for the deceleration itself)."""
        for name, value in (
            ("speed_max_mps", speed_max_mps),
            ("accel_max_mps2", accel_max_mps2),
            ("lateral_accel_max_mps2", lateral_accel_max_mps2),
            ("dt_s", dt_s),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        s = np.asarray(path.s_m)
        if s.size < 3:
            # Rest-to-rest needs one interior knot to be moving at.
            s = np.linspace(0.0, path.length_m, 3)
        kappa = np.abs(np.interp(s, path.s_m, path.curvature_1pm))
        with np.errstate(divide="ignore"):
            v_curve = np.sqrt(lateral_accel_max_mps2 / kappa)
        v = np.minimum(speed_max_mps, v_curve)
        if smooth_stop:
            v = np.minimum(v, _smooth_stop_cap(s[-1] - s, speed_max_mps, accel_max_mps2))
        ds = np.diff(s)
        two_a_ds = 2.0 * accel_max_mps2 * ds
        # Plain loops: each pass is a sequential recurrence over a few hundred knots.
        vl = v.tolist()
        vl[0] = 0.0
        vl[-1] = 0.0
        tad = two_a_ds.tolist()
        for i in range(len(vl) - 1):
            vl[i + 1] = min(vl[i + 1], math.sqrt(vl[i] * vl[i] + tad[i]))
        for i in range(len(vl) - 2, -1, -1):
            vl[i] = min(vl[i], math.sqrt(vl[i + 1] * vl[i + 1] + tad[i]))
        v = np.array(vl)
        dt = 2.0 * ds / (v[:-1] + v[1:])
        t_knots = np.concatenate(([0.0], np.cumsum(dt)))
        accel = (v[1:] ** 2 - v[:-1] ** 2) / (2.0 * ds)

        duration = float(t_knots[-1])
        n_samples = math.floor(duration / dt_s) + 1
        t_tab = np.arange(n_samples) * dt_s
        if duration - t_tab[-1] > 1e-12:
            t_tab = np.append(t_tab, duration)
        k = np.clip(np.searchsorted(t_knots, t_tab, side="right") - 1, 0, ds.size - 1)
        tau = t_tab - t_knots[k]
        s_tab = np.minimum(s[k] + v[k] * tau + 0.5 * accel[k] * tau**2, s[-1])
        v_tab = np.maximum(v[k] + accel[k] * tau, 0.0)
        a_tab = accel[k].copy()
        v_tab[0] = v_tab[-1] = 0.0
        a_tab[-1] = 0.0
        s_tab[-1] = s[-1]
        return cls(
            path=path,
            s_knots_m=s,
            speed_knots_mps=v,
            t_knots_s=t_knots,
            accel_segments_mps2=accel,
            dt_s=float(dt_s),
            t_s=t_tab,
            s_m=s_tab,
            speed_mps=v_tab,
            accel_mps2=a_tab,
        )

    @property
    def duration_s(self) -> float:
        """Time from rest at the start to rest at the end."""
        return self._tk[-1]

    def motion_at(self, t_s: float) -> tuple[float, float, float]:
        """(s_m, speed_mps, accel_mps2) of :meth:`reference_at` without the point and
        heading (for callers that need only the motion along the path)."""
        tk = self._tk
        if not t_s > 0.0:  # also catches NaN: hold the start, the safe place to be
            return 0.0, 0.0, 0.0
        if t_s >= tk[-1]:
            return self._sk[-1], 0.0, 0.0
        k = bisect.bisect_right(tk, t_s) - 1
        tau = t_s - tk[k]
        a = self._ak[k]
        v0 = self._vk[k]
        v = v0 + a * tau
        return self._sk[k] + v0 * tau + 0.5 * a * tau * tau, (0.0 if v < 0.0 else v), a

    def reference_at(self, t_s: float) -> Reference:
        """The reference at time t_s; at rest at the start before 0 and at the end after the duration."""
        s, v, a = self.motion_at(t_s)
        path = self.path
        x, y = path.point_at(s)
        return Reference(s, v, a, x, y, path.heading_at(s))
