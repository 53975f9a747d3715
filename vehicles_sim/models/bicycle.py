"""Simulated QCar-like UGV: kinematic bicycle on the rear axle (Li & Zhu 2022, eq. 1).

Eq. 1, with the rear-axle midpoint (x_r, y_r), heading psi, speed V and front-wheel
angle delta:

    x_r' = V cos(psi),   y_r' = V sin(psi),   psi' = V tan(delta) / l.

Two actuators sit in front of it, so the controllers have something realistic to
fight:

* steering: first-order lag (time constant steer_time_constant_s) towards the clipped
  command, with a slew-rate limit, and the mechanical angle limit;
* drive: first-order lag towards drive_gain x command (a steady-state speed below the
  command, as a real drive with friction and back-EMF: the PI's integral has work
  to do), with an acceleration limit and a rolling-friction deceleration that stops
  the car but never pushes it back through zero.

Integration: each step holds the step-average speed and steering angle constant and
moves the rear axle along the exact arc they define (heading change V tan(delta) dt /
l, chord V dt sinc(dpsi / 2) at the mid-step heading). That is exact for constant
inputs, has no heading drift on circles, and degrades smoothly to a straight line as
delta -> 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Bicycle", "BicycleParams", "BicycleState"]

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, kw_only=True)
class BicycleParams:
    """Plant parameters; defaults approximate a Quanser QCar (1:10 scale car)."""

    wheelbase_m: float = 0.256
    """l in eq. 1."""
    steer_limit_rad: float = 0.5
    """Mechanical front-wheel angle limit."""
    steer_rate_limit_radps: float = 3.0
    """Steering servo slew-rate limit."""
    steer_time_constant_s: float = 0.05
    """Steering servo first-order lag."""
    speed_max_mps: float = 1.5
    """Speed commands are clipped to +-this."""
    drive_time_constant_s: float = 0.15
    """Drive first-order lag from command to speed."""
    drive_gain: float = 0.9
    """Steady-state speed per commanded speed (< 1: friction, back-EMF)."""
    rolling_friction_mps2: float = 0.05
    """Constant deceleration opposing motion (stops at zero, never reverses)."""
    accel_max_mps2: float = 3.0
    """Magnitude limit of the drive's acceleration."""

    def __post_init__(self) -> None:
        positive = (
            "wheelbase_m", "steer_rate_limit_radps", "steer_time_constant_s", "speed_max_mps",
            "drive_time_constant_s", "drive_gain", "accel_max_mps2",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"BicycleParams.{name} must be a positive finite number, got {value!r}")
        if not (0.0 < self.steer_limit_rad < math.pi / 2):
            raise ValueError(f"BicycleParams.steer_limit_rad must be in (0, pi/2), got {self.steer_limit_rad!r}")
        if not (math.isfinite(self.rolling_friction_mps2) and self.rolling_friction_mps2 >= 0.0):
            raise ValueError(f"BicycleParams.rolling_friction_mps2 must be >= 0, got {self.rolling_friction_mps2!r}")


@dataclass(frozen=True, slots=True)
class BicycleState:
    """A copy of the plant state (see :meth:`Bicycle.snapshot`)."""

    x_m: float
    """Rear-axle midpoint, world x."""
    y_m: float
    """Rear-axle midpoint, world y."""
    yaw_rad: float
    """Heading, counter-clockwise from +x, in (-pi, pi]."""
    speed_mps: float
    """Signed speed along the heading."""
    steer_rad: float
    """Actual front-wheel angle, positive left."""
    yaw_rate_radps: float
    """V tan(delta) / l at the end of the step (eq. 1)."""


def _wrap(angle_rad: float) -> float:
    a = math.remainder(angle_rad, _TWO_PI)
    return math.pi if a == -math.pi else a


class Bicycle:
    """The UGV plant: actuators plus eq. 1, advanced by :meth:`step`.

    The state is read from plain attributes (x_m, y_m, yaw_rad, speed_mps, steer_rad,
    yaw_rate_radps); treat them as read-only.
    """

    __slots__ = (
        "params", "x_m", "y_m", "yaw_rad", "speed_mps", "steer_rad", "yaw_rate_radps",
        "_steer_cmd_rad", "_a_steer_tau", "_a_drive_tau", "_a_dt",
    )  # fmt: skip

    def __init__(self, params: BicycleParams, *, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0) -> None:
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(yaw_rad)):
            raise ValueError(f"initial pose must be finite, got ({x_m!r}, {y_m!r}, {yaw_rad!r})")
        self.params = params
        self.x_m = float(x_m)
        self.y_m = float(y_m)
        self.yaw_rad = _wrap(float(yaw_rad))
        self.speed_mps = 0.0
        self.steer_rad = 0.0
        self.yaw_rate_radps = 0.0
        self._steer_cmd_rad = 0.0
        # exp(-dt/tau) for the last dt: a loop runs at a fixed rate, so this saves two
        # exp() per step.
        self._a_dt = -1.0
        self._a_steer_tau = 0.0
        self._a_drive_tau = 0.0

    def snapshot(self) -> BicycleState:
        """An immutable copy of the current state."""
        return BicycleState(self.x_m, self.y_m, self.yaw_rad, self.speed_mps, self.steer_rad, self.yaw_rate_radps)

    def step(self, dt_s: float, *, speed_cmd_mps: float, steer_cmd_rad: float) -> None:
        """Advance dt_s with the given commands.

        Commands are clipped to the limits. A non-finite speed command means 0 (the
        drive coasts down); a non-finite steering command holds the last valid one.
        dt_s must be finite and >= 0 (ValueError otherwise).
        """
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        if dt_s == 0.0:
            return
        p = self.params
        if dt_s != self._a_dt:
            self._a_dt = dt_s
            self._a_steer_tau = math.exp(-dt_s / p.steer_time_constant_s)
            self._a_drive_tau = math.exp(-dt_s / p.drive_time_constant_s)

        # Steering: exact first-order response over the step, then the slew limit.
        if math.isfinite(steer_cmd_rad):
            lim = p.steer_limit_rad
            self._steer_cmd_rad = lim if steer_cmd_rad > lim else (-lim if steer_cmd_rad < -lim else steer_cmd_rad)
        d0 = self.steer_rad
        cmd = self._steer_cmd_rad
        dd = (cmd - d0) * (1.0 - self._a_steer_tau)
        max_dd = p.steer_rate_limit_radps * dt_s
        dd = max_dd if dd > max_dd else (-max_dd if dd < -max_dd else dd)
        d1 = d0 + dd

        # Drive: lag towards gain x command, acceleration limit, then friction.
        u = speed_cmd_mps if math.isfinite(speed_cmd_mps) else 0.0
        vmax = p.speed_max_mps
        u = vmax if u > vmax else (-vmax if u < -vmax else u)
        v0 = self.speed_mps
        dv = (p.drive_gain * u - v0) * (1.0 - self._a_drive_tau)
        max_dv = p.accel_max_mps2 * dt_s
        dv = max_dv if dv > max_dv else (-max_dv if dv < -max_dv else dv)
        v1 = v0 + dv
        f = p.rolling_friction_mps2 * dt_s
        if v1 > 0.0:
            v1 = v1 - f if v1 > f else 0.0
        elif v1 < 0.0:
            v1 = v1 + f if v1 < -f else 0.0

        # Eq. 1 along the exact arc of the step-average speed and steering.
        l = p.wheelbase_m
        dist = 0.5 * (v0 + v1) * dt_s
        dpsi = dist * math.tan(0.5 * (d0 + d1)) / l
        half = 0.5 * dpsi
        chord = dist * (math.sin(half) / half if abs(half) > 1e-6 else 1.0 - half * half / 6.0)
        heading = self.yaw_rad + half
        self.x_m += chord * math.cos(heading)
        self.y_m += chord * math.sin(heading)
        self.yaw_rad = _wrap(self.yaw_rad + dpsi)
        self.speed_mps = v1
        self.steer_rad = d1
        self.yaw_rate_radps = v1 * math.tan(d1) / l


BODY_HEIGHT_M = 0.15
"""Height of the UGV's mocap rigid body (roof markers) above the ground, m."""
