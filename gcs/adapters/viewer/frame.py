"""The one snapshot of the team the GCS hands the viewer per cycle."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class ViewerFrame:
    """One snapshot of the team for the viewer; the GCS builds a new one per cycle.

    A plain data carrier: ENU metres, radians, seconds unless a name says otherwise.
    The viewer thread reads it after :meth:`Viewer.update` returns, so the caller must
    not mutate the dicts it put in (build fresh ones each cycle).
    """

    t_s: float
    """Mission clock (s); charts and trails are sampled by it. A clock that goes back
    (a new run) clears the history."""
    phase: str
    """Mission phase name, e.g. ``'cooperative'`` (gcs.core.mission.Phase values)."""
    ugv: tuple[float, float, float] | None = None
    """UGV rear-axle point and heading ``(x_m, y_m, yaw_rad)``; None: not tracked."""
    uavs: Mapping[str, tuple[Vec3, Quat]] = field(default_factory=dict)
    """UAV name -> (position ``(x, y, z)`` m, attitude quaternion ``wxyz``), filtered."""
    raw_mocap: Mapping[str, Vec3] = field(default_factory=dict)
    """Mocap body -> last raw sample position (m), before filtering."""
    formation: Mapping[str, Vec3 | None] = field(default_factory=dict)
    """UAV name -> formation reference position (m, eq. 5); None outside the formation."""
    lookahead: Vec2 | None = None
    """Pure-pursuit target point (m, eq. 22); None when the UGV is not tracking."""
    errors: Mapping[str, Any] = field(default_factory=dict)
    """``'ugv_lateral_m'``, ``'ugv_longitudinal_m'`` (m) and per UAV name
    ``{'x_m', 'y_m', 'z_m', 'yaw_deg'}``; NaN outside the cooperative phase."""
    health: Mapping[str, Any] = field(default_factory=dict)
    """``'mocap'``: body -> ``{'rate_hz', 'age_ms'}``; ``'mavlink'``: UAV name ->
    ``{'heartbeat_age_s', 'link_quality' (0..1), 'mode' (str), 'armed' (bool)}``;
    ``'ugv_alive'``: bool; ``'loop'``: ``{'cycle_p99_us', 'jitter_p99_us'}``."""
    metrics: Mapping[str, Any] = field(default_factory=dict)
    """Running summary, ``{'ugv': {...}, 'uav': {...}}`` with the keys of
    ``tandem.metrics.v1``'s groups (units in the key names)."""
