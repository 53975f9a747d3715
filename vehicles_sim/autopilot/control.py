"""The simulated autopilot's flight control: what each navigation state flies.

PX4's mc_pos_control in spirit: the reference is shaped towards the mode's target within
speed and acceleration limits (MPC_*), a PID on position gives the attitude and thrust,
and offboard attitude setpoints are flown directly (integrated when they are body
rates). A mixin of :class:`~vehicles_sim.autopilot.commander.Autopilot`: it reads the
autopilot's estimate, parameters and hold point, and returns an attitude target.
"""

from __future__ import annotations

import math

from gcs.core.control.position import GRAVITY_MPS2, AttitudeTarget, PositionReference, attitude_from_accel
from gcs.core.frames import euler_from_quat, wrap_pi
from vehicles_sim.autopilot.estimate import OnboardEstimate
from vehicles_sim.autopilot.types import (
    _DESCEND_GAIN_PER_S,
    _HOLD_RADIUS_M,
    _SHAPE_ACCEL_MPS2,
    _SHAPE_GAIN_PER_S,
    ATTITUDE_SETPOINT_VALID_S,
    TAKEOFF_TRIGGER_M,
    Nav,
    Severity,
    _clip,
)

_BRAKE_GAIN_PER_S = 1.5
"""DESCEND without position: the horizontal deceleration per m/s of dead-reckoned speed."""
_BRAKE_ACCEL_MPS2 = 2.0
_BRAKE_TILT_RAD = 0.25


class FlightControl(OnboardEstimate):
    _att_cache: tuple | None = None
    """(setpoint, MPC_TILTMAX_AIR, roll, pitch, yaw): the attitude a quaternion setpoint
    flies, kept while the same setpoint is flown (ticks outnumber setpoints 2:1)."""

    def _enter(self, nav: Nav) -> None:
        """State captured when a navigation state begins: the hold point is where the
        vehicle is (PX4 brakes and holds), take-off adds the take-off height to it."""
        here = self.position_m
        self._hold = list(here) if here is not None else None
        self._hold_yaw = self.rpy_rad[2]
        if nav == Nav.AUTO_TAKEOFF and self._hold is not None:
            self._hold[2] += self._takeoff_height_m
        self._rtl_landing = False
        self._rate_ref = None

    def _idle(self) -> None:
        """On the ground with nothing asking to climb: motors at idle, no integration;
        the reference restarts from the estimate when control resumes."""
        self._pid.reset()
        self._ref_active = False

    def _control(self, nav: Nav, dt: float) -> AttitudeTarget | None:
        p = self.params
        if nav == Nav.TERMINATION:
            return None
        if nav == Nav.OFFBOARD and self._sp_kind == "attitude":
            if self.t_s - self._sp_t_s <= ATTITUDE_SETPOINT_VALID_S:
                self._stale_hold = False
                return self._attitude_offboard(dt)
            if not self.position_valid:
                return self._descend(climb_mps=0.0)
            if not self._stale_hold:
                # The stream went stale: brake and hold where the vehicle is now.
                self._stale_hold = True
                self._hold = list(self.position_m)  # type: ignore[arg-type]  # valid: set
                self._hold_yaw = self.rpy_rad[2]
                self._ref_active = False
            nav = Nav.AUTO_LOITER
        if nav == Nav.DESCEND or self.position_m is None:
            return self._descend()
        if not self._ref_active:
            self._ref_pos = list(self.position_m)
            self._ref_vel = [0.0, 0.0, 0.0]
            self._ref_yaw = self.rpy_rad[2]
            self._ref_active = True
        if self._hold is None:
            self._hold = list(self.position_m)
        vxy, vup, vdn = p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        nan = math.nan
        target = [nan, nan, nan]
        vel_ff = [nan, nan, nan]
        acc_ff = [0.0, 0.0, 0.0]
        yaw_t: float | None = None
        yaw_rate = 0.0
        hold = self._hold
        if nav == Nav.OFFBOARD:
            sp = self._pos_sp
            assert sp is not None
            for i in range(3):
                if sp.position_m[i] is not None:
                    target[i] = sp.position_m[i]  # type: ignore[assignment]
                if sp.velocity_mps[i] is not None:
                    vel_ff[i] = sp.velocity_mps[i]  # type: ignore[assignment]
                if sp.accel_mps2[i] is not None:
                    acc_ff[i] = sp.accel_mps2[i]  # type: ignore[assignment]
            yaw_t = sp.yaw_rad
            yaw_rate = sp.yaw_rate_radps or 0.0
        elif nav in (Nav.POSCTL, Nav.AUTO_LOITER):
            target = list(hold)
            yaw_t = self._hold_yaw
        elif nav == Nav.AUTO_TAKEOFF:
            target = list(hold)
            yaw_t = self._hold_yaw
            vup = p["MPC_TKO_SPEED"]
            # The shaped reference nears its target exponentially: within 2 cm is there
            # (1e-6 took ~7 s for a 1 m climb that was flown in ~2 s).
            if not self._landed and self._ref_pos[2] >= hold[2] - 0.02 and self.position_m[2] > hold[2] - 0.1:
                self._user_nav = Nav.AUTO_LOITER
                self._event(Severity.INFO, "Takeoff complete, holding")
        elif nav == Nav.AUTO_LAND or (nav == Nav.AUTO_RTL and self._rtl_landing):
            target = [hold[0], hold[1], nan]
            vel_ff[2] = -p["MPC_LAND_SPEED"]
            yaw_t = self._hold_yaw
        elif nav == Nav.AUTO_RTL:
            home = self.home_m if self.home_m is not None else hold
            target = [home[0], home[1], hold[2]]
            yaw_t = self._hold_yaw
            if math.hypot(self.position_m[0] - home[0], self.position_m[1] - home[1]) < _HOLD_RADIUS_M:
                self._rtl_landing = True
                self._hold = [home[0], home[1], hold[2]]

        descending = nav == Nav.AUTO_LAND or (nav == Nav.AUTO_RTL and self._rtl_landing)
        if self._landed:
            up = (math.isfinite(target[2]) and target[2] > self.position_m[2] + TAKEOFF_TRIGGER_M) or (
                math.isfinite(vel_ff[2]) and vel_ff[2] > 0.3 and not math.isfinite(target[2]))
            if descending or not up:
                self._idle()
                self.position_target = None
                return None
        self._shape(dt, target, vel_ff, vxy, vup, vdn)
        if yaw_t is not None:
            self._ref_yaw = yaw_t
        else:
            self._ref_yaw = wrap_pi(self._ref_yaw + yaw_rate * dt)
        ref = PositionReference(
            position_m=(self._ref_pos[0], self._ref_pos[1], self._ref_pos[2]),
            velocity_mps=(self._ref_vel[0], self._ref_vel[1], self._ref_vel[2]),
            accel_mps2=(acc_ff[0], acc_ff[1], acc_ff[2]),
            yaw_rad=self._ref_yaw,
            yaw_rate_radps=yaw_rate if yaw_t is None else 0.0,
        )
        self.position_target = ref
        out = self._pid.update(dt, position_m=self.position_m, velocity_mps=self.velocity_mps,
                               yaw_rad=self.rpy_rad[2], reference=ref, integrate=dt > 0.0)
        thrust = _clip(out.thrust, p["MPC_THR_MIN"], max(p["MPC_THR_MIN"], p["MPC_THR_MAX"]))
        return out._replace(thrust=thrust)

    def _shape(self, dt: float, target: list[float], vel_ff: list[float], vxy: float, vup: float, vdn: float) -> None:
        """Move the reference towards the target as PX4's position P loop moves its
        velocity setpoint: v = v_ff + K (target - ref), within the speed limits
        (MPC_*_VEL_MAX), the acceleration limits and the braking distance; an axis with
        only a velocity integrates it; an axis with neither brakes and holds."""
        est = self.position_m
        assert est is not None
        rp, rv = self._ref_pos, self._ref_vel
        v_des = [0.0, 0.0, 0.0]
        for i in range(3):
            ff = vel_ff[i] if math.isfinite(vel_ff[i]) else 0.0
            if math.isfinite(target[i]):
                e = target[i] - rp[i]
                a = _SHAPE_ACCEL_MPS2[i]
                v_des[i] = ff + math.copysign(min(_SHAPE_GAIN_PER_S[i] * abs(e), math.sqrt(2.0 * a * abs(e))), e)
            else:
                v_des[i] = ff
        h = math.hypot(v_des[0], v_des[1])
        if h > vxy:
            v_des[0] *= vxy / h
            v_des[1] *= vxy / h
        v_des[2] = _clip(v_des[2], -vdn, vup)
        dvx, dvy = v_des[0] - rv[0], v_des[1] - rv[1]
        dh = math.hypot(dvx, dvy)
        lim = _SHAPE_ACCEL_MPS2[0] * dt
        if dh > lim:
            dvx, dvy = dvx * lim / dh, dvy * lim / dh
        rv[0] += dvx
        rv[1] += dvy
        rv[2] += _clip(v_des[2] - rv[2], -_SHAPE_ACCEL_MPS2[2] * dt, _SHAPE_ACCEL_MPS2[2] * dt)
        for i in range(3):
            rp[i] += rv[i] * dt
            # Never let the reference run away from the vehicle (a velocity setpoint it
            # cannot follow would wind the position loop up).
            lead = rp[i] - est[i]
            if abs(lead) > 1.0:
                rp[i] = est[i] + math.copysign(1.0, lead)

    def _attitude_offboard(self, dt: float) -> AttitudeTarget | None:
        sp = self._att_sp
        assert sp is not None
        if sp.thrust is not None:
            self._thrust_hold = _clip(sp.thrust, 0.0, 1.0)
        thrust = self._thrust_hold
        rates = sp.body_rates_radps
        yaw_rate = rates[2] if rates[2] is not None else 0.0
        tilt_deg = self.params["MPC_TILTMAX_AIR"]
        if sp.quaternion_wxyz is not None:
            c = self._att_cache
            if c is not None and c[0] is sp and c[1] == tilt_deg:
                roll, pitch, yaw = c[2], c[3], c[4]
            else:
                roll, pitch, yaw = euler_from_quat(sp.quaternion_wxyz)
                roll, pitch = self._tilt_clip(roll, pitch, math.radians(tilt_deg))
                self._att_cache = (sp, tilt_deg, roll, pitch, yaw)
        else:
            # Body-rate setpoint: the fuzzy law takes an attitude reference, so the rates
            # are integrated into one (ZYX kinematics), starting from the attitude now.
            if self._rate_ref is None:
                self._rate_ref = list(self.rpy_rad)
            r = self._rate_ref
            p = rates[0] or 0.0
            q = rates[1] or 0.0
            w = yaw_rate
            cphi, sphi = math.cos(r[0]), math.sin(r[0])
            cth = max(math.cos(r[1]), 1e-3)
            r[0] += (p + math.tan(r[1]) * (q * sphi + w * cphi)) * dt
            r[1] += (q * cphi - w * sphi) * dt
            r[2] = wrap_pi(r[2] + (q * sphi + w * cphi) / cth * dt)
            roll, pitch, yaw = r
            roll, pitch = self._tilt_clip(roll, pitch, math.radians(tilt_deg))
            r[0], r[1] = roll, pitch
        self.position_target = None
        self._ref_active = False
        if self._landed and thrust <= 0.0:
            self._idle()
        return AttitudeTarget(roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, thrust=thrust, yaw_rate_radps=yaw_rate)

    @staticmethod
    def _tilt_clip(roll: float, pitch: float, tilt_max: float) -> tuple[float, float]:
        """Roll and pitch scaled down to the tilt limit (the angle of body z from the
        vertical: cos(tilt) = cos(roll) cos(pitch))."""
        tilt = math.acos(_clip(math.cos(roll) * math.cos(pitch), -1.0, 1.0))
        if tilt > tilt_max:
            s = tilt_max / tilt
            return roll * s, pitch * s
        return roll, pitch

    def _descend(self, climb_mps: float | None = None) -> AttitudeTarget | None:
        """No position: level, hold heading, descend at MPC_LAND_SPEED (or climb at
        ``climb_mps``: 0 holds the height) on the barometer."""
        self.position_target = None
        if self._landed:
            self._idle()
            return None
        hover = self.params["MPC_THR_HOVER"]
        vz = -self.params["MPC_LAND_SPEED"] if climb_mps is None else climb_mps
        az = _DESCEND_GAIN_PER_S * (vz - self._baro_vz)
        az = _clip(az, -0.5 * GRAVITY_MPS2, 0.5 * GRAVITY_MPS2)
        thrust = _clip(hover * (GRAVITY_MPS2 + az) / GRAVITY_MPS2, self.params["MPC_THR_MIN"], 1.0)
        # Brake the dead-reckoned horizontal motion (level once it is spent): without
        # this a UAV that lost its position while following the car slid on ~1.3 m.
        vx, vy = self.velocity_mps[0], self.velocity_mps[1]
        ax = _clip(-_BRAKE_GAIN_PER_S * vx, -_BRAKE_ACCEL_MPS2, _BRAKE_ACCEL_MPS2)
        ay = _clip(-_BRAKE_GAIN_PER_S * vy, -_BRAKE_ACCEL_MPS2, _BRAKE_ACCEL_MPS2)
        roll, pitch, _ = attitude_from_accel(
            (ax, ay, 0.0), self.rpy_rad[2], tilt_max_rad=_BRAKE_TILT_RAD, hover_thrust=hover
        )
        return AttitudeTarget(roll_rad=roll, pitch_rad=pitch, yaw_rad=self._hold_yaw, thrust=thrust)
