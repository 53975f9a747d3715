"""The scenario's sections: the deployment's name, the loop rates, the UGV's path, the
mission's phases, the safety envelope and the mocap fusion (``[deployment]``,
``[rates]``, ``[trajectory]``, ``[mission]``, ``[safety]``, ``[estimation]``).

Apart from the vehicles and the network: these say what the run does and when it must
stop, whatever flies it and however it is reached.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec

from gcs.config._base import _S, Name, NonNeg, Pos, Vec2, Vec3


class Deployment(_S):
    name: Name
    """Zenoh key prefix: tandem/<name>/..."""


class Rates(_S):
    gcs_hz: Annotated[float, msgspec.Meta(ge=10, le=1000)]
    """Timer rate of the GCS cycle. With gcs_trigger = "mocap" the cycle follows the
    frames, and when they stop a watchdog runs it every 1.5 / gcs_hz s."""
    gcs_trigger: Literal["mocap", "timer"]
    """mocap: a cycle runs as soon as a complete mocap frame has arrived (lowest
    latency, the loop runs at the mocap rate); timer: at gcs_hz on the clock."""
    attitude_hz: Annotated[float, msgspec.Meta(ge=100, le=2000)]
    physics_hz: Annotated[float, msgspec.Meta(ge=200, le=5000)]
    ugv_hz: Annotated[float, msgspec.Meta(ge=20, le=1000)]

    def __post_init__(self) -> None:
        if self.physics_hz < self.attitude_hz:
            raise ValueError("physics_hz must be >= attitude_hz (the plant steps at least as often as its controller)")
        for name in ("attitude_hz", "gcs_hz", "ugv_hz"):
            ratio = self.physics_hz / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9:
                raise ValueError(f"physics_hz must be a whole multiple of {name} (the simulation steps in whole physics steps)")


class Realtime(_S):
    priority: Annotated[int, msgspec.Meta(ge=0, le=49)]
    """SCHED_FIFO priority (``chrt -f``) of every process on a run's control path: the
    GCS, the mocap bridge, the router, and the simulated vehicles and mocap; 0 = the
    normal scheduler. Below 50, the priority of the kernel's interrupt threads on a
    PREEMPT_RT kernel: a loop above them can starve the network card it talks through.
    Needs root, CAP_SYS_NICE or an rtprio limit; without, a warning and the normal
    scheduler (:func:`gcs.processes.runtime.realtime`)."""
    cpu_dma_latency_us: Annotated[int, msgspec.Meta(ge=-1, le=1_000_000)]
    """The CPU wake-up latency (µs) the GCS asks of the host's idle states while its
    loop runs, through Linux's PM QoS file ``/dev/cpu_dma_latency``, as cyclictest does
    by default and tuned's latency-performance profile: an idle core then stays in a
    shallow state (0: polls) instead of a deep one whose exit every woken thread of the
    control path waits for. Released when the GCS stops (the kernel drops it when the
    file closes, also if the process dies). The price is power: idle cores stay awake
    for the run. -1 = leave the host's setting. Needs write access to the file (root);
    without, a warning and the host's setting."""


# Consecutive waypoints closer than this are one point (the path's heading is undefined).
_WAYPOINT_MIN_GAP_M = 1.0e-3


class Trajectory(_S):
    waypoints_m: list[Vec2]
    speed_max_mps: Annotated[float, msgspec.Meta(gt=0, le=3)]
    accel_max_mps2: Annotated[float, msgspec.Meta(gt=0, le=5)]
    lateral_accel_max_mps2: Annotated[float, msgspec.Meta(gt=0, le=5)]
    spacing_m: Annotated[float, msgspec.Meta(gt=0, le=0.2)]

    def __post_init__(self) -> None:
        if len(self.waypoints_m) < 2:
            raise ValueError("waypoints_m needs at least 2 points")
        for i, (x, y) in enumerate(self.waypoints_m):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"waypoints_m[{i}] = {[x, y]} is not finite")
        for i in range(1, len(self.waypoints_m)):
            (x0, y0), (x1, y1) = self.waypoints_m[i - 1], self.waypoints_m[i]
            if math.hypot(x1 - x0, y1 - y0) < _WAYPOINT_MIN_GAP_M:
                raise ValueError(
                    f"waypoints_m[{i}] = {[x1, y1]} repeats waypoints_m[{i - 1}] (closer than "
                    f"{_WAYPOINT_MIN_GAP_M * 1e3:g} mm): the path has no direction there"
                )


class Mission(_S):
    auto_start: bool
    """Start as soon as preflight passes; false: wait for the operator's Start."""
    hover_s: NonNeg
    """Hover time above the start before joining the formation."""
    join_s: Pos
    """Time to blend from the hover point into the formation reference."""
    settle_s: NonNeg
    """Time held in formation before the UGV starts."""
    stop_hold_s: NonNeg
    """Hover after the UGV stops, before landing."""
    timeout_s: Pos
    landing_timeout_s: Pos
    """A landing not done after this is given up: each UAV is handed to its own
    autopilot's landing and the mission ends aborted."""


class Safety(_S):
    """The envelope the GCS watches: leaving it aborts the mission into the safe state
    (UGV at rest, every airborne UAV landed in place)."""

    uav_max_error_m: Pos
    """A UAV farther than this from its reference (hover, join, formation) is a breach."""
    uav_max_altitude_m: Pos
    ugv_max_path_error_m: Pos
    """The UGV's distance from its planned path, in the cooperative phase."""
    ugv_max_speed_mps: Pos
    lab_min_m: Vec3
    """The lab's volume (world ENU): a tracked body outside it is a breach."""
    lab_max_m: Vec3

    def __post_init__(self) -> None:
        if any(lo >= hi for lo, hi in zip(self.lab_min_m, self.lab_max_m)):
            raise ValueError("lab_min_m must be below lab_max_m on every axis")


class Estimation(_S):
    position_gain: Annotated[float, msgspec.Meta(gt=0, le=1)]
    """alpha of the alpha-beta filter per mocap sample."""
    velocity_gain: Annotated[float, msgspec.Meta(gt=0, le=1)]
    """beta of the alpha-beta filter per mocap sample."""
    gate_m: Pos
    """Innovations larger than this are outliers and dropped."""
    stale_after_s: Pos
    """A body whose newest accepted sample ARRIVED longer ago than this is stale."""
    control_stale_s: Pos
    """A UAV's pose older than this (by arrival) is not flown on: the GCS stops its
    setpoints (the autopilot holds) rather than close the loop on a prediction."""
    max_clock_skew_s: NonNeg
    """A pose stamped further than this after its own arrival is rejected (future)."""
    max_latency_s: Pos
    """A pose stamped further than this before its own arrival is rejected (late)."""
    max_speed_mps: Pos
    """Fastest any tracked body moves; a pose implying more is rejected, never adopted."""
    reinit_samples: Annotated[int, msgspec.Meta(ge=2, le=100)]
    """Consecutive mutually consistent poses needed to re-initialise a body's filter."""
    reject_failsafe_count: Annotated[int, msgspec.Meta(ge=1, le=100_000)]
    """This many implausible poses of a body within reject_window_s: failsafe."""
    reject_window_s: Pos

