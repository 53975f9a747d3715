"""The one steering law between a car-like UGV's (speed, steering angle) and the (speed,
yaw rate) that ROS 2 ``Twist`` and a MAVLink rover's velocity + yaw-rate setpoint carry.

Pure core (no sockets): the GCS's UGV links encode with it, the simulated car decodes with it.

Bicycle model (eq. 1 of the paper, rear axle): yaw rate ω = v tan(δ) / L, with v the
speed, δ the steering angle and L the wheelbase; ENU, ω positive counter-clockwise.
The inverse δ = atan(L ω / v) is undefined at rest: there the car keeps the steering it
holds (a yaw rate cannot be asked of a car that does not move).
"""

from __future__ import annotations

import math

MIN_SPEED_FOR_STEER_MPS = 1e-3
"""Below this speed a yaw rate says nothing about the steering angle."""


def yaw_rate_from_steer(speed_mps: float, steer_rad: float, wheelbase_m: float) -> float:
    """ω = v tan(δ) / L (eq. 1), rad/s, ENU (counter-clockwise positive)."""
    return speed_mps * math.tan(steer_rad) / wheelbase_m


def steer_from_yaw_rate(speed_mps: float, yaw_rate_radps: float, wheelbase_m: float, held_steer_rad: float) -> float:
    """δ = atan(L ω / v), the inverse of :func:`yaw_rate_from_steer` for v ≠ 0; at rest
    (|v| < :data:`MIN_SPEED_FOR_STEER_MPS`) ``held_steer_rad``. Reversing (v < 0) keeps
    the sign convention: the same δ gives the opposite ω."""
    if abs(speed_mps) < MIN_SPEED_FOR_STEER_MPS:
        return held_steer_rad
    return math.atan(wheelbase_m * yaw_rate_radps / speed_mps)


def within_limits(speed_mps: float, steer_rad: float, speed_max_mps: float,
                  steer_limit_rad: float) -> tuple[float, float] | None:
    """The drive command the car may be sent: speed and steering clipped to the car's
    limits (tan() grows without bound near pi/2, so the steering limit bounds it first),
    or None for a non-finite one (NaN never reaches an actuator; the car's own deadman
    stops it). Every UGV link sends through this one rule."""
    if not (math.isfinite(speed_mps) and math.isfinite(steer_rad)):
        return None
    return (min(max(speed_mps, -speed_max_mps), speed_max_mps),
            min(max(steer_rad, -steer_limit_rad), steer_limit_rad))
