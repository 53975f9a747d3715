"""UAV outer loop: PID on position -> desired acceleration -> roll, pitch, thrust.

Section 3.1 of the paper puts a PID on the position subsystem (linearised about hover)
over the fuzzy attitude loop. Here the PID gives a desired acceleration

    a_d = a_ff + K_p (x_ref - x) + K_i int (x_ref - x) dt + K_d (v_ref - v)

which, with gravity, is the specific force the rotors must produce. Its direction sets
roll and pitch for the yaw that is sent with them (the reference yaw: the autopilot
tracks the whole attitude (roll, pitch, yaw_ref), so roll and pitch computed for the
measured yaw would tilt the thrust toward a direction rotated by the yaw error), by
inverting eq. 3's translational rows; its size sets the collective thrust, normalised
as PX4 does: thrust = hover_thrust |f| / g.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True, kw_only=True)
class PositionPIDParams:
    kp_xy_per_s2: float
    ki_xy_per_s3: float
    kd_xy_per_s: float
    kp_z_per_s2: float
    ki_z_per_s3: float
    kd_z_per_s: float
    integral_limit_mps2: float
    accel_max_xy_mps2: float
    accel_max_z_mps2: float
    tilt_max_rad: float
    hover_thrust: float
    """Normalised collective thrust that hovers (PX4's MPC_THR_HOVER)."""


class PositionReference(NamedTuple):
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    yaw_rate_radps: float = 0.0


class AttitudeTarget(NamedTuple):
    """What the outer loop asks of the attitude loop (SET_ATTITUDE_TARGET's content)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float
    """Normalised collective thrust, 0..1."""
    yaw_rate_radps: float = 0.0


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def attitude_from_accel(
    accel_mps2: tuple[float, float, float],
    yaw_rad: float,
    *,
    tilt_max_rad: float,
    hover_thrust: float,
) -> tuple[float, float, float]:
    """Roll, pitch (ZYX, for heading ``yaw_rad``) and normalised thrust that produce
    the world acceleration ``accel_mps2`` (ENU), tilt limited.

    The body z axis must point along f = a + g e_z. In the yaw-rotated frame eq. 3
    gives f / |f| = (cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta)).
    """
    fx, fy = accel_mps2[0], accel_mps2[1]
    fz = accel_mps2[2] + GRAVITY_MPS2
    # Never ask for thrust downwards: keep at least a tenth of g upwards.
    if fz < 0.1 * GRAVITY_MPS2:
        fz = 0.1 * GRAVITY_MPS2
    h = math.hypot(fx, fy)
    h_max = fz * math.tan(tilt_max_rad)
    if h > h_max:
        # Keep the vertical: altitude first, as PX4 does when tilt saturates.
        fx *= h_max / h
        fy *= h_max / h
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fxb = c * fx + s * fy
    fyb = -s * fx + c * fy
    pitch = math.atan2(fxb, fz)
    roll = math.atan2(-fyb, math.hypot(fxb, fz))
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    thrust = _clip(hover_thrust * norm / GRAVITY_MPS2, 0.0, 1.0)
    return roll, pitch, thrust


class PositionPID:
    """Position PID with a clamped integrator (anti-windup) and acceleration limits.

    Step signature: ``update(dt_s, *, position_m, velocity_mps, yaw_rad, reference)``
    -> :class:`AttitudeTarget`. Roll and pitch are for ``reference.yaw_rad``, the yaw
    the target carries; the measured ``yaw_rad`` is only the fallback yaw of the level
    target sent when an input is not finite.
    """

    def __init__(self, params: PositionPIDParams) -> None:
        self.params = params
        self._integral = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self._integral = [0.0, 0.0, 0.0]

    @property
    def integral_mps2(self) -> tuple[float, float, float]:
        return tuple(self._integral)  # type: ignore[return-value]

    def update(
        self,
        dt_s: float,
        *,
        position_m: tuple[float, float, float],
        velocity_mps: tuple[float, float, float],
        yaw_rad: float,
        reference: PositionReference,
        integrate: bool = True,
    ) -> AttitudeTarget:
        p = self.params
        kxy, kz = p.kp_xy_per_s2, p.kp_z_per_s2
        ixy, iz = p.ki_xy_per_s3, p.ki_z_per_s3
        dxy, dz = p.kd_xy_per_s, p.kd_z_per_s
        lim = p.integral_limit_mps2
        rx, ry, rz = reference.position_m
        ex, ey, ez = rx - position_m[0], ry - position_m[1], rz - position_m[2]
        gx, gy, gz = self._integral
        if integrate:
            # The axes written out (a loop over 3-tuples cost more than its arithmetic).
            gx = _clip(gx + ixy * ex * dt_s, -lim, lim)
            gy = _clip(gy + ixy * ey * dt_s, -lim, lim)
            gz = _clip(gz + iz * ez * dt_s, -lim, lim)
            self._integral = [gx, gy, gz]
        fx, fy, fz = reference.accel_mps2
        wx, wy, wz = reference.velocity_mps
        ax = fx + kxy * ex + gx + dxy * (wx - velocity_mps[0])
        ay = fy + kxy * ey + gy + dxy * (wy - velocity_mps[1])
        az = fz + kz * ez + gz + dz * (wz - velocity_mps[2])
        h = math.hypot(ax, ay)
        if h > p.accel_max_xy_mps2:
            ax *= p.accel_max_xy_mps2 / h
            ay *= p.accel_max_xy_mps2 / h
        az = _clip(az, -p.accel_max_z_mps2, p.accel_max_z_mps2)
        roll, pitch, thrust = attitude_from_accel(
            (ax, ay, az), reference.yaw_rad, tilt_max_rad=p.tilt_max_rad, hover_thrust=p.hover_thrust
        )
        if not math.isfinite(roll + pitch + thrust + reference.yaw_rad + reference.yaw_rate_radps) and not all(
                map(math.isfinite, (roll, pitch, thrust, reference.yaw_rad, reference.yaw_rate_radps))):
            # A non-finite estimate or reference must not reach the motors: level out at
            # hover thrust (the caller's failsafe decides what next) and forget the integral
            # the bad input may have poisoned.
            self.reset()
            yaw = yaw_rad if math.isfinite(yaw_rad) else 0.0
            return AttitudeTarget(roll_rad=0.0, pitch_rad=0.0, yaw_rad=yaw, thrust=p.hover_thrust)
        # Positional (roll, pitch, yaw, thrust, yaw rate): built every cycle per UAV.
        return AttitudeTarget(roll, pitch, reference.yaw_rad, thrust, reference.yaw_rate_radps)
