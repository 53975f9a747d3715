"""Quadrotor rigid-body model: Newton-Euler dynamics of Li & Zhu 2022, eq. 2-3.

Frames and conventions (the project's, see ``gcs/frames.py``):

- world ENU (x east, y north, z up), body FLU (x forward, y left, z up);
- quaternion ``(w, x, y, z)`` rotating body vectors into the world, i.e. the paper's
  ``R_b^e`` (ZYX order: yaw psi, then pitch theta, then roll phi);
- position is the centre of mass; body rates ``(p, q, r)`` are about the body axes.

Airframe: X configuration with PX4's quad-X numbering (motors 1, 2 CCW, 3, 4 CW; the
layout and the yaw reactions are drawn in :mod:`vehicles_sim.models.airframe`, which
holds the parameters, :func:`~vehicles_sim.models.airframe.allocation_matrix` and the
mixer). Each motor thrusts ``f_i = k_f w_i^2`` along body +z.

Equations (eq. 2 in full 6-DOF, with the moments of eq. 3)::

    m dv/dt   = -m g e_z + R(q) [0, 0, T] - D (v - v_wind)       (world frame)
    J dw/dt   = M - w x (J w) - w x [0, 0, J_r Omega_r]         (body frame)
    dq/dt     = 0.5 q (x) [0, w]
    dw_i/dt   = (clip(u_i) - w_i) / tau_motor                   (motor lag)

``D = diag(drag_coeff_Ns_per_m)`` acts on the air-relative velocity along the *world*
axes (with equal x/y coefficients this is yaw-invariant; for the small tilts of this
mission the body/world difference is negligible and the world form is cheaper).

Gyroscopic term. A CCW rotor's angular momentum is ``+J_r w_i`` along body z, a CW
rotor's is ``-J_r w_i``, so ``Omega_r = w_1 + w_2 - w_3 - w_4`` (signed sum, CCW
positive). Expanding ``-w x [0, 0, J_r Omega_r] = (-q J_r Omega_r, +p J_r Omega_r, 0)``
gives, for roll, ``(J_r / J_x)(-w_1 - w_2 + w_3 + w_4) q``: exactly eq. 3's
``(J_rz / J_x)(-w_1 + w_2 - w_3 + w_4) theta_dot`` once the paper's sequential numbering
(odd rotors CCW) is mapped onto PX4's (CCW rotors are 1 and 2 here); the pitch term
has the opposite sign, as in eq. 3. The reaction torque of rotor *acceleration*
(``J_r dw_i/dt`` about z) is neglected, as in eq. 3. Eq. 3 is written with Euler
rates; here the body rates are used, which is the exact form (equal near level).

Integration: one fixed RK4 step, inputs (motor command, wind) held over the step. The
motor lag is solved exactly (``w(t) = u + (w_0 - u) exp(-t / tau)``) and evaluated at
the RK4 stage times, so the lag is exact, unconditionally stable for any step, and
does not spoil RK4's fourth order.

Ground contact: the ground is ``z = 0`` and the vehicle rests with its centre of mass
at ``z = 0`` (no landing-gear height, for simplicity). On the ground and with net
vertical force ``<= 0`` the vehicle stays at rest (no penetration, zero velocity and
rates, roll/pitch held level, yaw kept; ground friction holds it against wind). It
lifts off when thrust exceeds weight. A descent into the ground is a perfectly
inelastic touchdown: position clamped to ``z = 0``, velocity and rates zeroed, the
airframe levelled (no bounce, no tip-over model) and ``landed`` becomes true.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from vehicles_sim.models.airframe import QuadrotorParams, allocation_matrix, mix

__all__ = [
    "Quadrotor",
    "QuadrotorParams",
    "QuadrotorState",
    "allocation_matrix",
    "mix",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Vec4 = tuple[float, float, float, float]

_SQRT1_2 = math.sqrt(0.5)
_isfinite = math.isfinite


@dataclass(frozen=True)
class QuadrotorState:
    """An immutable copy of the model's state (see the :class:`Quadrotor` attributes)."""

    position_m: Vec3
    velocity_mps: Vec3
    quaternion_wxyz: Quat
    rates_radps: Vec3
    motor_speeds_radps: Vec4
    rpy_rad: Vec3
    acceleration_mps2: Vec3
    specific_force_body_mps2: Vec3
    landed: bool


class Quadrotor:
    """6-DOF quadrotor with motor lag, drag, wind and ground contact (eq. 2-3).

    State attributes (read them freely; they are cheap):

    - ``position_m``: centre of mass, world ENU, m.
    - ``velocity_mps``: world ENU, m/s.
    - ``quaternion_wxyz``: unit quaternion rotating body FLU into world ENU.
    - ``rates_radps``: body angular rates (p, q, r) about FLU axes, rad/s.
    - ``motor_speeds_radps``: motors 1-4 (PX4 numbering, see the module docstring).
    - ``rpy_rad()``: ZYX Euler angles (roll, pitch, yaw), rad.
    - ``acceleration_mps2``: *total* (kinematic) acceleration dv/dt, world ENU, m/s^2,
      at the current state and last inputs (zero at rest on the ground).
    - ``specific_force_body_mps2``: what an ideal accelerometer reads, body FLU
      (``R^T (dv/dt + g e_z)``; +g up at rest or in hover).
    - ``angular_acceleration_radps2``: body dw/dt at the current state, rad/s^2.
    - ``landed``: true while resting on the ground.
    - ``nonfinite_inputs``: count of non-finite motor-command or wind components
      replaced (by motor_speed_min_radps, or zero wind) so far.
    """

    __slots__ = (
        "params",
        "landed",
        "nonfinite_inputs",
        "_px", "_py", "_pz",
        "_vx", "_vy", "_vz",
        "_qw", "_qx", "_qy", "_qz",
        "_wx", "_wy", "_wz",
        "_m1", "_m2", "_m3", "_m4",
        "_wind",
        "_k", "_jdiff",
        "_lag_dt", "_lag_half",
    )

    def __init__(
        self,
        params: QuadrotorParams,
        *,
        position_m: Sequence[float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        velocity_mps: Sequence[float] = (0.0, 0.0, 0.0),
        rates_radps: Sequence[float] = (0.0, 0.0, 0.0),
        motor_speeds_radps: Sequence[float] | None = None,
    ) -> None:
        """Start at a pose. At ``z <= 0`` the vehicle starts landed (at rest, level, at
        ``z = 0``, roll/pitch/velocity/rates ignored). ``motor_speeds_radps`` defaults to
        idle on the ground and to the hover speed in the air (a trimmed start)."""
        self.params = params
        self.nonfinite_inputs = 0
        jx, jy, jz = params.inertia_kgm2
        dx, dy, dz = params.drag_coeff_Ns_per_m
        # Constants unpacked once into a tuple so step() reads them as locals.
        self._k = (
            params.thrust_coeff_N_per_radps2,
            params.arm_length_m * _SQRT1_2,
            params.torque_coeff_m,
            params.rotor_inertia_kgm2,
            1.0 / params.mass_kg,
            params.gravity_mps2,
            dx, dy, dz,
            jx, jy, jz,
            params.motor_speed_min_radps,
            params.motor_speed_max_radps,
            params.mass_kg * params.gravity_mps2,
        )
        self._jdiff = (jy - jz, jz - jx, jx - jy)  # eq. 3's gyroscopic coefficients
        self._lag_dt = -1.0
        self._lag_half = 0.0
        self._wind: Vec3 = (0.0, 0.0, 0.0)

        x, y, z = (float(c) for c in position_m)
        self._px, self._py = x, y
        self.landed = z <= 0.0
        if self.landed:
            self._pz = 0.0
            self._set_rest(float(yaw_rad))
        else:
            self._pz = z
            cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
            cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
            cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
            self._qw = cr * cp * cy + sr * sp * sy
            self._qx = sr * cp * cy - cr * sp * sy
            self._qy = cr * sp * cy + sr * cp * sy
            self._qz = cr * cp * sy - sr * sp * cy
            self._vx, self._vy, self._vz = (float(c) for c in velocity_mps)
            self._wx, self._wy, self._wz = (float(c) for c in rates_radps)
        if motor_speeds_radps is None:
            w0 = params.motor_speed_min_radps if self.landed else params.hover_motor_speed_radps
            speeds: tuple[float, ...] = (w0, w0, w0, w0)
        else:
            lo, hi = params.motor_speed_min_radps, params.motor_speed_max_radps
            speeds = tuple(min(max(float(w), lo), hi) for w in motor_speeds_radps)
            if len(speeds) != 4:
                raise ValueError("motor_speeds_radps needs 4 values")
        self._m1, self._m2, self._m3, self._m4 = speeds

    # ------------------------------------------------------------------ state access

    @property
    def position_m(self) -> Vec3:
        return (self._px, self._py, self._pz)

    @property
    def velocity_mps(self) -> Vec3:
        return (self._vx, self._vy, self._vz)

    @property
    def quaternion_wxyz(self) -> Quat:
        return (self._qw, self._qx, self._qy, self._qz)

    @property
    def rates_radps(self) -> Vec3:
        return (self._wx, self._wy, self._wz)

    @property
    def motor_speeds_radps(self) -> Vec4:
        return (self._m1, self._m2, self._m3, self._m4)

    def rpy_rad(self) -> Vec3:
        """ZYX Euler angles (roll phi, pitch theta, yaw psi) in rad."""
        w, x, y, z = self._qw, self._qx, self._qy, self._qz
        sinp = 2.0 * (w * y - z * x)
        sinp = 1.0 if sinp > 1.0 else (-1.0 if sinp < -1.0 else sinp)
        return (
            math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
            math.asin(sinp),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
        )

    def _derivatives(self) -> tuple[Vec3, Vec3]:
        """(dv/dt world, dw/dt body) at the current state, motor speeds and last wind."""
        if self.landed:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        thrust, tx, ty, tz, hr = self._motor_wrench(self._m1, self._m2, self._m3, self._m4)
        d = _rigid_body_derivative(
            self._k, self._vx, self._vy, self._vz, self._qw, self._qx, self._qy, self._qz,
            self._wx, self._wy, self._wz, thrust, tx, ty, tz, hr, *self._wind,
        )
        return (d[0], d[1], d[2]), (d[7], d[8], d[9])

    @property
    def acceleration_mps2(self) -> Vec3:
        """Total acceleration dv/dt (world ENU, m/s^2), not the specific force."""
        return self._derivatives()[0]

    @property
    def angular_acceleration_radps2(self) -> Vec3:
        """Body angular acceleration dw/dt (FLU, rad/s^2)."""
        return self._derivatives()[1]

    @property
    def specific_force_body_mps2(self) -> Vec3:
        """Ideal accelerometer reading in body FLU: R^T (dv/dt + g e_z)."""
        ax, ay, az = self.acceleration_mps2
        az += self.params.gravity_mps2
        w, x, y, z = self._qw, self._qx, self._qy, self._qz
        # R^T a, with R the body-to-world rotation of q.
        return (
            (1.0 - 2.0 * (y * y + z * z)) * ax + 2.0 * (x * y + w * z) * ay + 2.0 * (x * z - w * y) * az,
            2.0 * (x * y - w * z) * ax + (1.0 - 2.0 * (x * x + z * z)) * ay + 2.0 * (y * z + w * x) * az,
            2.0 * (x * z + w * y) * ax + 2.0 * (y * z - w * x) * ay + (1.0 - 2.0 * (x * x + y * y)) * az,
        )

    def snapshot(self) -> QuadrotorState:
        """Immutable copy of the whole state."""
        return QuadrotorState(
            position_m=self.position_m,
            velocity_mps=self.velocity_mps,
            quaternion_wxyz=self.quaternion_wxyz,
            rates_radps=self.rates_radps,
            motor_speeds_radps=self.motor_speeds_radps,
            rpy_rad=self.rpy_rad(),
            acceleration_mps2=self.acceleration_mps2,
            specific_force_body_mps2=self.specific_force_body_mps2,
            landed=self.landed,
        )

    # ------------------------------------------------------------------ dynamics

    def _motor_wrench(
        self, w1: float, w2: float, w3: float, w4: float
    ) -> tuple[float, float, float, float, float]:
        """(T, tau_x, tau_y, tau_z, J_r Omega_r) of four rotor speeds (allocation_matrix)."""
        kf, d, km, jr = self._k[0], self._k[1], self._k[2], self._k[3]
        f1, f2, f3, f4 = kf * w1 * w1, kf * w2 * w2, kf * w3 * w3, kf * w4 * w4
        return (
            f1 + f2 + f3 + f4,
            d * (-f1 + f2 + f3 - f4),
            d * (-f1 + f2 - f3 + f4),
            km * (-f1 - f2 + f3 + f4),
            jr * (w1 + w2 - w3 - w4),
        )

    def _set_rest(self, yaw_rad: float) -> None:
        """At rest on the ground: level, zero velocity and rates, yaw kept."""
        self._vx = self._vy = self._vz = 0.0
        self._wx = self._wy = self._wz = 0.0
        self._qw, self._qx, self._qy, self._qz = math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)

    def step(
        self,
        dt_s: float,
        motor_cmd_radps: Sequence[float],
        wind_mps: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Advance one fixed RK4 step of ``dt_s`` seconds, holding the motor speed
        commands (rad/s, motors 1-4, clipped to the motor range; non-finite -> idle) and
        the wind, i.e. the air's velocity (world ENU, m/s: (3, 0, 0) blows towards +x)."""
        if not (dt_s > 0.0 and _isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        k = self._k
        w_min, w_max = k[12], k[13]

        # Commands: non-finite -> idle (never propagate NaN), then clip to the motor range.
        u1, u2, u3, u4 = motor_cmd_radps
        ex, ey, ez = wind_mps
        if _isfinite(u1 + u2 + u3 + u4 + ex + ey + ez):
            # Every input finite (the sum of any non-finite one is not): clip only.
            u1 = w_min if u1 < w_min else (w_max if u1 > w_max else float(u1))
            u2 = w_min if u2 < w_min else (w_max if u2 > w_max else float(u2))
            u3 = w_min if u3 < w_min else (w_max if u3 > w_max else float(u3))
            u4 = w_min if u4 < w_min else (w_max if u4 > w_max else float(u4))
        else:
            u1, u2, u3, u4, ex, ey, ez = self._sanitise(w_min, w_max, u1, u2, u3, u4, ex, ey, ez)
        self._wind = (ex, ey, ez)

        # Exact motor lag at the RK4 stage times t, t + h/2, t + h.
        if dt_s != self._lag_dt:
            tau = self.params.motor_time_constant_s
            self._lag_half = math.exp(-0.5 * dt_s / tau) if tau > 0.0 else 0.0
            self._lag_dt = dt_s
        a_half = self._lag_half
        a_full = a_half * a_half
        m1, m2, m3, m4 = self._m1, self._m2, self._m3, self._m4
        e1, e2, e3, e4 = m1 - u1, m2 - u2, m3 - u3, m4 - u4
        n1, n2, n3, n4 = u1 + e1 * a_full, u2 + e2 * a_full, u3 + e3 * a_full, u4 + e4 * a_full
        self._m1, self._m2, self._m3, self._m4 = n1, n2, n3, n4

        kf, d, km, jr, inv_m, g, dx, dy, dz, jx, jy, jz = k[:12]
        jyz, jzx, jxy = self._jdiff
        f1, f2, f3, f4 = kf * m1 * m1, kf * m2 * m2, kf * m3 * m3, kf * m4 * m4
        t0 = f1 + f2 + f3 + f4
        tx0 = d * (-f1 + f2 + f3 - f4)
        ty0 = d * (-f1 + f2 - f3 + f4)
        tz0 = km * (-f1 - f2 + f3 + f4)
        h0 = jr * (m1 + m2 - m3 - m4)
        f1, f2, f3, f4 = kf * n1 * n1, kf * n2 * n2, kf * n3 * n3, kf * n4 * n4
        t2 = f1 + f2 + f3 + f4
        tx2 = d * (-f1 + f2 + f3 - f4)
        ty2 = d * (-f1 + f2 - f3 + f4)
        tz2 = km * (-f1 - f2 + f3 + f4)
        h2 = jr * (n1 + n2 - n3 - n4)
        if self.landed:
            # Thrust is convex in the lag's exp(-t/tau), so its max over the step is at
            # an end; if even that cannot beat weight (less any updraft drag), stay put.
            if max(t0, t2) - k[14] + dz * ez <= 0.0:
                return
        b1, b2, b3, b4 = u1 + e1 * a_half, u2 + e2 * a_half, u3 + e3 * a_half, u4 + e4 * a_half
        f1, f2, f3, f4 = kf * b1 * b1, kf * b2 * b2, kf * b3 * b3, kf * b4 * b4
        t1 = f1 + f2 + f3 + f4
        tx1 = d * (-f1 + f2 + f3 - f4)
        ty1 = d * (-f1 + f2 - f3 + f4)
        tz1 = km * (-f1 - f2 + f3 + f4)
        h1 = jr * (b1 + b2 - b3 - b4)

        # RK4 on (p, v, q, w); position's derivative is the stage velocity. The wrench
        # (allocation_matrix) and eq. 2-3 (_rigid_body_derivative) are written out
        # inline at each stage: the calls and their tuples were half the step's cost.
        # Same operations in the same order, so the same bits.
        hh = 0.5 * dt_s
        vx, vy, vz = self._vx, self._vy, self._vz
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        p, q, r = self._wx, self._wy, self._wz
        a1vx = (2.0 * (qx * qz + qw * qy) * t0 - dx * (vx - ex)) * inv_m
        a1vy = (2.0 * (qy * qz - qw * qx) * t0 - dy * (vy - ey)) * inv_m
        a1vz = ((1.0 - 2.0 * (qx * qx + qy * qy)) * t0 - dz * (vz - ez)) * inv_m - g
        a1qw = 0.5 * (-qx * p - qy * q - qz * r)
        a1qx = 0.5 * (qw * p + qy * r - qz * q)
        a1qy = 0.5 * (qw * q - qx * r + qz * p)
        a1qz = 0.5 * (qw * r + qx * q - qy * p)
        a1p = (tx0 + jyz * q * r - q * h0) / jx
        a1q = (ty0 + jzx * r * p + p * h0) / jy
        a1r = (tz0 + jxy * p * q) / jz
        sv1x, sv1y, sv1z = vx + hh * a1vx, vy + hh * a1vy, vz + hh * a1vz
        s1w, s1x, s1y, s1z = qw + hh * a1qw, qx + hh * a1qx, qy + hh * a1qy, qz + hh * a1qz
        s1p, s1q, s1r = p + hh * a1p, q + hh * a1q, r + hh * a1r
        a2vx = (2.0 * (s1x * s1z + s1w * s1y) * t1 - dx * (sv1x - ex)) * inv_m
        a2vy = (2.0 * (s1y * s1z - s1w * s1x) * t1 - dy * (sv1y - ey)) * inv_m
        a2vz = ((1.0 - 2.0 * (s1x * s1x + s1y * s1y)) * t1 - dz * (sv1z - ez)) * inv_m - g
        a2qw = 0.5 * (-s1x * s1p - s1y * s1q - s1z * s1r)
        a2qx = 0.5 * (s1w * s1p + s1y * s1r - s1z * s1q)
        a2qy = 0.5 * (s1w * s1q - s1x * s1r + s1z * s1p)
        a2qz = 0.5 * (s1w * s1r + s1x * s1q - s1y * s1p)
        a2p = (tx1 + jyz * s1q * s1r - s1q * h1) / jx
        a2q = (ty1 + jzx * s1r * s1p + s1p * h1) / jy
        a2r = (tz1 + jxy * s1p * s1q) / jz
        sv2x, sv2y, sv2z = vx + hh * a2vx, vy + hh * a2vy, vz + hh * a2vz
        s2w, s2x, s2y, s2z = qw + hh * a2qw, qx + hh * a2qx, qy + hh * a2qy, qz + hh * a2qz
        s2p, s2q, s2r = p + hh * a2p, q + hh * a2q, r + hh * a2r
        a3vx = (2.0 * (s2x * s2z + s2w * s2y) * t1 - dx * (sv2x - ex)) * inv_m
        a3vy = (2.0 * (s2y * s2z - s2w * s2x) * t1 - dy * (sv2y - ey)) * inv_m
        a3vz = ((1.0 - 2.0 * (s2x * s2x + s2y * s2y)) * t1 - dz * (sv2z - ez)) * inv_m - g
        a3qw = 0.5 * (-s2x * s2p - s2y * s2q - s2z * s2r)
        a3qx = 0.5 * (s2w * s2p + s2y * s2r - s2z * s2q)
        a3qy = 0.5 * (s2w * s2q - s2x * s2r + s2z * s2p)
        a3qz = 0.5 * (s2w * s2r + s2x * s2q - s2y * s2p)
        a3p = (tx1 + jyz * s2q * s2r - s2q * h1) / jx
        a3q = (ty1 + jzx * s2r * s2p + s2p * h1) / jy
        a3r = (tz1 + jxy * s2p * s2q) / jz
        sv3x, sv3y, sv3z = vx + dt_s * a3vx, vy + dt_s * a3vy, vz + dt_s * a3vz
        s3w, s3x, s3y, s3z = qw + dt_s * a3qw, qx + dt_s * a3qx, qy + dt_s * a3qy, qz + dt_s * a3qz
        s3p, s3q, s3r = p + dt_s * a3p, q + dt_s * a3q, r + dt_s * a3r
        a4vx = (2.0 * (s3x * s3z + s3w * s3y) * t2 - dx * (sv3x - ex)) * inv_m
        a4vy = (2.0 * (s3y * s3z - s3w * s3x) * t2 - dy * (sv3y - ey)) * inv_m
        a4vz = ((1.0 - 2.0 * (s3x * s3x + s3y * s3y)) * t2 - dz * (sv3z - ez)) * inv_m - g
        a4qw = 0.5 * (-s3x * s3p - s3y * s3q - s3z * s3r)
        a4qx = 0.5 * (s3w * s3p + s3y * s3r - s3z * s3q)
        a4qy = 0.5 * (s3w * s3q - s3x * s3r + s3z * s3p)
        a4qz = 0.5 * (s3w * s3r + s3x * s3q - s3y * s3p)
        a4p = (tx2 + jyz * s3q * s3r - s3q * h2) / jx
        a4q = (ty2 + jzx * s3r * s3p + s3p * h2) / jy
        a4r = (tz2 + jxy * s3p * s3q) / jz


        h6 = dt_s / 6.0
        pz = self._pz + h6 * (vz + 2.0 * (sv1z + sv2z) + sv3z)
        if pz <= 0.0:
            # Touchdown (or a lift-off attempt that does not clear the ground): perfectly
            # inelastic contact, the airframe comes to rest level with its yaw kept.
            yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            self._px += h6 * (vx + 2.0 * (sv1x + sv2x) + sv3x)
            self._py += h6 * (vy + 2.0 * (sv1y + sv2y) + sv3y)
            self._pz = 0.0
            self._set_rest(yaw)
            self.landed = True
            return
        self.landed = False
        self._px += h6 * (vx + 2.0 * (sv1x + sv2x) + sv3x)
        self._py += h6 * (vy + 2.0 * (sv1y + sv2y) + sv3y)
        self._pz = pz
        self._vx = vx + h6 * (a1vx + 2.0 * (a2vx + a3vx) + a4vx)
        self._vy = vy + h6 * (a1vy + 2.0 * (a2vy + a3vy) + a4vy)
        self._vz = vz + h6 * (a1vz + 2.0 * (a2vz + a3vz) + a4vz)
        qw += h6 * (a1qw + 2.0 * (a2qw + a3qw) + a4qw)
        qx += h6 * (a1qx + 2.0 * (a2qx + a3qx) + a4qx)
        qy += h6 * (a1qy + 2.0 * (a2qy + a3qy) + a4qy)
        qz += h6 * (a1qz + 2.0 * (a2qz + a3qz) + a4qz)
        # RK4 does not preserve |q| = 1; project back (does not change the order).
        inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self._qw, self._qx, self._qy, self._qz = qw * inv, qx * inv, qy * inv, qz * inv
        self._wx = p + h6 * (a1p + 2.0 * (a2p + a3p) + a4p)
        self._wy = q + h6 * (a1q + 2.0 * (a2q + a3q) + a4q)
        self._wz = r + h6 * (a1r + 2.0 * (a2r + a3r) + a4r)


    def _sanitise(self, w_min, w_max, u1, u2, u3, u4, ex, ey, ez):
        """Non-finite commands -> idle, non-finite wind -> 0 (counted), then the clip."""
        bad = 0
        us = []
        for u in (u1, u2, u3, u4):  # a cold path: a loop, not step()'s unrolled clip
            if _isfinite(u):
                us.append(w_min if u < w_min else (w_max if u > w_max else float(u)))
            else:
                us.append(w_min)
                bad += 1
        u1, u2, u3, u4 = us
        if not (_isfinite(ex) and _isfinite(ey) and _isfinite(ez)):
            bad += (not _isfinite(ex)) + (not _isfinite(ey)) + (not _isfinite(ez))
            ex = ex if _isfinite(ex) else 0.0
            ey = ey if _isfinite(ey) else 0.0
            ez = ez if _isfinite(ez) else 0.0
        if bad:
            self.nonfinite_inputs += bad
        return u1, u2, u3, u4, ex, ey, ez


def _rigid_body_derivative(
    k: tuple[float, ...],
    vx: float, vy: float, vz: float,
    qw: float, qx: float, qy: float, qz: float,
    p: float, q: float, r: float,
    thrust: float, tx: float, ty: float, tz: float, hr: float,
    ex: float, ey: float, ez: float,
) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """(dv/dt, dq/dt, dw/dt) of eq. 2-3: world acceleration, quaternion rate, body
    angular acceleration, for thrust T, body torques, rotor momentum hr = J_r Omega_r
    and wind (ex, ey, ez)."""
    inv_m, g, dx, dy, dz, jx, jy, jz = k[4], k[5], k[6], k[7], k[8], k[9], k[10], k[11]
    # Thrust acts along body z: the third column of R(q) (the paper's T R_b^e).
    return (
        (2.0 * (qx * qz + qw * qy) * thrust - dx * (vx - ex)) * inv_m,
        (2.0 * (qy * qz - qw * qx) * thrust - dy * (vy - ey)) * inv_m,
        ((1.0 - 2.0 * (qx * qx + qy * qy)) * thrust - dz * (vz - ez)) * inv_m - g,
        # dq/dt = 0.5 q (x) [0, p, q, r]
        0.5 * (-qx * p - qy * q - qz * r),
        0.5 * (qw * p + qy * r - qz * q),
        0.5 * (qw * q - qx * r + qz * p),
        0.5 * (qw * r + qx * q - qy * p),
        # J dw/dt = M - w x J w - w x [0, 0, J_r Omega_r]
        (tx + (jy - jz) * q * r - q * hr) / jx,
        (ty + (jz - jx) * r * p + p * hr) / jy,
        (tz + (jx - jy) * p * q) / jz,
    )
