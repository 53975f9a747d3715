"""Planned UGV path and its time-parameterised speed profile: the one import for both.

The UGV of Li & Zhu (2022) is the leader: it follows a planned trajectory from
(-2.0, -0.2) to (0.5, 1.6) (section 4) with pure pursuit (eq. 22) on the rear axle
and a feedforward + PI speed loop (eq. 23). The trajectory is two things, each in its
own module:

* :class:`Path` (:mod:`gcs.core.control.path`) -- the geometry: a smooth planar curve
  through waypoints, resampled densely and uniformly in arc length, with heading and
  curvature at every sample, the closest-point query (:meth:`Path.project`, along-track
  position and signed cross-track error) and pure pursuit's circle exit point.
* :class:`SpeedProfile` (:mod:`gcs.core.control.speed_profile`) -- the timing: v(s)
  within a top speed, the lateral acceleration on curves and the acceleration limit,
  from rest to rest, integrated exactly into s(t); :meth:`SpeedProfile.reference_at` is
  the reference the longitudinal error is measured against.

This module only re-exports them (the same objects, no wrapper), so the callers that
import the trajectory from here keep doing so. Pure core: no clocks, threads, sockets
or files.
"""

from __future__ import annotations

from gcs.core.control.path import DEFAULT_WAYPOINTS_M, Path, Projection, Smoothing
from gcs.core.control.speed_profile import Reference, SpeedProfile

__all__ = [
    "DEFAULT_WAYPOINTS_M",
    "Path",
    "Projection",
    "Reference",
    "Smoothing",
    "SpeedProfile",
]
