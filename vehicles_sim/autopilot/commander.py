"""PX4-like autopilot logic of the simulated UAV: modes, arming, offboard rules,
failsafes, the onboard estimator and the position controller.

Pure: no sockets, threads or clock reads. Time comes in as ``t_s`` (seconds on the
caller's monotonic clock) and every input is a method call:

- sensors, at the attitude rate: :meth:`Autopilot.update` with the IMU attitude and
  rates (model truth plus noise), a barometric height and the landing-gear contact,
  returning the four motor speed commands;
- external vision (VISION_POSITION_ESTIMATE, ODOMETRY, ATT_POS_MOCAP): :meth:`vision`;
- offboard setpoints: :meth:`attitude_setpoint`, :meth:`position_setpoint`;
- commands: :meth:`arm`, :meth:`disarm`, :meth:`set_mode`, :meth:`takeoff`, :meth:`land`,
  each returning a MAVLink ``MAV_RESULT`` value (:class:`Result`).

Everything is in the project's frames (world ENU, body FLU, quaternions ``wxyz``); the
MAVLink node converts NED/FRD at its boundary with :mod:`gcs.core.frames`. Setpoint fields
that a client marked "ignore" arrive as ``None``.

What it implements of PX4 (commander, navigator, mc_pos_control, EKF2 with vision):

- Navigation states reported as PX4 custom modes: POSCTL (holds position: this vehicle
  has no RC, so the sticks are centred), AUTO_TAKEOFF (to ``MIS_TAKEOFF_ALT`` at
  ``MPC_TKO_SPEED``, then AUTO_LOITER), AUTO_LOITER (hold), AUTO_LAND (``MPC_LAND_SPEED``),
  AUTO_RTL (home at the current height, then land), OFFBOARD; DESCEND (no position:
  level, descend on the barometer) is reported as AUTO_LAND, as PX4 does. Manual-input
  modes (MANUAL, STABILIZED, ACRO, ALTCTL) are refused: there is no manual control.
- Offboard: entering OFFBOARD or arming in it needs a setpoint younger than 0.5 s; the
  newest setpoint's kind (attitude or position) is what flies. Setpoints older than
  ``COM_OF_LOSS_T`` in OFFBOARD: failsafe — hold (AUTO_LOITER) for ``COM_FAIL_ACT_T``,
  then the ``COM_OBL_RC_ACT`` action; the stream coming back during the hold cancels it.
- Position-dependent modes need a vision-aided estimate younger than 0.5 s; losing it
  in flight is a failsafe to DESCEND. Failsafes show as ``MAV_STATE_CRITICAL`` and end
  when the user switches mode (accepted) or on disarm.
- Arming: refused in flight and in modes whose requirements fail (no fresh offboard
  setpoint, no position); ``force`` (21196) skips the checks. Disarming in flight needs
  ``force``. Auto-disarm ``COM_DISARM_LAND`` after landing, ``COM_DISARM_PRFLT`` after
  arming without a take-off.
- Land detector: the landing-gear contact (the model's ground contact), a deliberate
  simplification of PX4's thrust/velocity land detector.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from gcs.core.control.fuzzy import FuzzyAttitudeController
from gcs.core.control.position import GRAVITY_MPS2, AttitudeTarget, PositionPID, PositionPIDParams, PositionReference
from gcs.core.estimation import BodyEstimator, EstimatorParams
from gcs.core.frames import euler_from_quat, quat_normalize, wrap_pi
from vehicles_sim.autopilot import px4_params
from vehicles_sim.models.quadrotor import QuadrotorParams, mix
from vehicles_sim.autopilot.px4_params import Params

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
OptVec3 = tuple[float | None, float | None, float | None]

OFFBOARD_SETPOINT_TIMEOUT_S = 0.5
"""PX4 leaves OFFBOARD (and refuses to enter it or arm in it) without a setpoint this recent."""
ATTITUDE_SETPOINT_VALID_S = 0.1
"""An attitude setpoint is flown this long at most: a stale one (the GCS stalled or
died mid-stream) is not held until COM_OF_LOSS_T - its thrust may be a descent's -
but replaced by a hold here (on vision; level on the barometer without it) until the
stream resumes or the offboard-loss failsafe takes over."""
VISION_TIMEOUT_S = 0.5
"""A position estimate whose newest vision sample is older than this is invalid."""
TAKEOFF_TRIGGER_M = 0.2
"""On the ground, a position target this far above the vehicle means 'take off'."""
FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces (PX4, ArduPilot)."""
_VISION_STAMP_WINDOW_S = 1.0
"""A vision time stamp within this of our clock is taken as on our clock (same host)."""
_HOLD_RADIUS_M = 0.1
"""RTL: horizontal distance to home at which the landing starts."""
BATTERY_CELLS = 4
_CELL_V_EMPTY, _CELL_V_FULL = 3.6, 4.05  # PX4's BAT1_V_EMPTY / BAT1_V_CHARGED defaults
_DESCEND_GAIN_PER_S = 2.0
"""DESCEND: vertical-speed loop gain on the barometric climb rate."""
_SHAPE_GAIN_PER_S = (1.5, 1.5, 2.0)
"""Reference shaping: the position P gain per axis (PX4's MPC_XY_P / MPC_Z_P role)."""
_SHAPE_ACCEL_MPS2 = (1.5, 1.5, 2.0)
"""Reference shaping: acceleration limits, half the outer loop's so it keeps margin."""


class Result(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(IntEnum):
    """MAV_SEVERITY of the STATUSTEXT events."""

    CRITICAL = 2
    WARNING = 4
    NOTICE = 5
    INFO = 6


# PX4 custom main modes (px4_custom_mode.h) and AUTO sub modes.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

# MAV_MODE_FLAG bits.
FLAG_CUSTOM_MODE = 1
FLAG_AUTO = 4
FLAG_GUIDED = 8
FLAG_STABILIZE = 16
FLAG_MANUAL_INPUT = 64
FLAG_SAFETY_ARMED = 128
_AUTO_FLAGS = FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE

# MAV_STATE.
STATE_STANDBY, STATE_ACTIVE, STATE_CRITICAL = 3, 4, 5


class Nav(IntEnum):
    """Navigation state (PX4's nav_state): what the vehicle is doing now."""

    POSCTL = 0
    AUTO_TAKEOFF = 1
    AUTO_LOITER = 2
    AUTO_LAND = 3
    AUTO_RTL = 4
    OFFBOARD = 5
    DESCEND = 6
    TERMINATION = 7


# nav state -> (main mode, sub mode, base mode flags) as PX4's HEARTBEAT reports them.
_REPORT: dict[Nav, tuple[int, int, int]] = {
    Nav.POSCTL: (MAIN_POSCTL, 0, FLAG_MANUAL_INPUT | FLAG_STABILIZE | FLAG_GUIDED),
    Nav.AUTO_TAKEOFF: (MAIN_AUTO, SUB_TAKEOFF, _AUTO_FLAGS),
    Nav.AUTO_LOITER: (MAIN_AUTO, SUB_LOITER, _AUTO_FLAGS),
    Nav.AUTO_LAND: (MAIN_AUTO, SUB_LAND, _AUTO_FLAGS),
    Nav.AUTO_RTL: (MAIN_AUTO, SUB_RTL, _AUTO_FLAGS),
    Nav.OFFBOARD: (MAIN_OFFBOARD, 0, _AUTO_FLAGS),
    Nav.DESCEND: (MAIN_AUTO, SUB_LAND, _AUTO_FLAGS),
    Nav.TERMINATION: (MAIN_MANUAL, 0, FLAG_MANUAL_INPUT),
}
_NEEDS_POSITION = frozenset({Nav.POSCTL, Nav.AUTO_TAKEOFF, Nav.AUTO_LOITER, Nav.AUTO_LAND, Nav.AUTO_RTL})


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET in ENU/FLU; None where the client's type_mask says ignore."""

    quaternion_wxyz: Quat | None
    body_rates_radps: OptVec3 = (None, None, None)
    """FLU body rates; with an attitude only the yaw rate is used (feed-forward)."""
    thrust: float | None = None
    """Normalised collective thrust 0..1 (clipped)."""


@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED in ENU, per axis; None where ignored."""

    position_m: OptVec3 = (None, None, None)
    velocity_mps: OptVec3 = (None, None, None)
    accel_mps2: OptVec3 = (None, None, None)
    yaw_rad: float | None = None
    yaw_rate_radps: float | None = None


@dataclass(slots=True)
class _Failsafe:
    kind: str
    """'offboard_loss' or 'position_loss'."""
    t_start_s: float
    nav: Nav
    acting: bool
    """False during the COM_FAIL_ACT_T hold, True once the action runs."""


@dataclass(frozen=True, slots=True)
class Battery:
    remaining: float
    """0..1."""
    voltage_v: float
    current_a: float
    consumed_mah: float


def _finite_or_none(v: float | None) -> bool:
    return v is None or math.isfinite(v)


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class Autopilot:
    """Step signature: ``update(t_s, *, rpy_rad, rates_radps, baro_alt_m, ground_contact)
    -> motor speed commands (rad/s, motors 1-4)`` at the attitude rate."""

    def __init__(
        self,
        *,
        airframe: QuadrotorParams,
        attitude: FuzzyAttitudeController,
        position: PositionPIDParams,
        estimation: EstimatorParams,
        params: Params,
        t_s: float,
    ) -> None:
        self.params = params
        self.airframe = airframe
        self.attitude = attitude
        self.max_thrust_N = 4.0 * airframe.thrust_coeff_N_per_radps2 * airframe.motor_speed_max_radps**2
        self._pid_base = position
        self._pid = PositionPID(position)
        self._params_seen = -1
        self.estimator = BodyEstimator(estimation)
        self.armed = False
        self.t_s = t_s
        self._boot_s = t_s
        self._user_nav = Nav.POSCTL
        self._failsafe: _Failsafe | None = None
        self._nav_prev: Nav | None = None
        self._armed_t_s = -math.inf
        self._taken_off = False
        self._landed = True
        self._landed_since_s = t_s
        # Offboard setpoints.
        self._sp_kind: str | None = None
        self._sp_t_s = -math.inf
        self._att_sp: AttitudeSetpoint | None = None
        self._pos_sp: PositionSetpoint | None = None
        self._thrust_hold = 0.0
        self._rate_ref: list[float] | None = None
        # Position control reference (ENU) and hold point.
        self._ref_pos = [0.0, 0.0, 0.0]
        self._ref_vel = [0.0, 0.0, 0.0]
        self._ref_yaw = 0.0
        self._ref_active = False
        self._hold: list[float] | None = None
        self._hold_yaw = 0.0
        self._takeoff_height_m = 0.0
        self._rtl_landing = False
        self._stale_hold = False
        # Sensors and estimate.
        self.rpy_rad: Vec3 = (0.0, 0.0, 0.0)
        self.rates_radps: Vec3 = (0.0, 0.0, 0.0)
        self._baro_z: float | None = None
        self._baro_vz = 0.0
        self._baro_t = t_s
        self.position_m: Vec3 | None = None
        """Onboard local position (ENU): vision-aided; held (z from the barometer) when
        vision is lost; None before the first vision sample."""
        self.velocity_mps: Vec3 = (0.0, 0.0, 0.0)
        self.position_valid = False
        self.home_m: Vec3 | None = None
        self.home_yaw_rad = 0.0
        # Outputs for telemetry.
        self.attitude_target: AttitudeTarget | None = None
        self.position_target: PositionReference | None = None
        self.thrust = 0.0
        self._battery_remaining = 1.0
        self._consumed_mah = 0.0
        self._current_a = 0.0
        self.events: list[tuple[int, str]] = []
        """(MAV_SEVERITY, text) for STATUSTEXT; the node drains it."""
        self.setpoints_rejected = 0
        self.vision_rejected = 0
        self.vision_accepted = 0
        self._vision_lost_reported = False

    # ------------------------------------------------------------------ state, reports

    @property
    def nav(self) -> Nav:
        return self._failsafe.nav if self._failsafe is not None else self._user_nav

    @property
    def failsafe(self) -> str | None:
        """The active failsafe ('offboard_loss', 'position_loss') or None."""
        return self._failsafe.kind if self._failsafe is not None else None

    @property
    def custom_mode(self) -> tuple[int, int]:
        main, sub, _ = _REPORT[self.nav]
        return main, sub

    @property
    def base_mode(self) -> int:
        flags = FLAG_CUSTOM_MODE | _REPORT[self.nav][2]
        if self.armed:
            flags |= FLAG_SAFETY_ARMED
        return flags

    @property
    def system_status(self) -> int:
        if self._failsafe is not None:
            return STATE_CRITICAL
        return STATE_ACTIVE if self.armed else STATE_STANDBY

    @property
    def landed(self) -> bool:
        return self._landed

    @property
    def landed_state(self) -> LandedState:
        if self._landed:
            return LandedState.ON_GROUND
        nav = self.nav
        if nav == Nav.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if nav in (Nav.AUTO_LAND, Nav.DESCEND) or (nav == Nav.AUTO_RTL and self._rtl_landing):
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def battery(self) -> Battery:
        r = self._battery_remaining
        v = BATTERY_CELLS * (_CELL_V_EMPTY + (_CELL_V_FULL - _CELL_V_EMPTY) * r)
        return Battery(remaining=r, voltage_v=v, current_a=self._current_a, consumed_mah=self._consumed_mah)

    def offboard_setpoint_fresh(self, t_s: float) -> bool:
        return t_s - self._sp_t_s <= OFFBOARD_SETPOINT_TIMEOUT_S

    def _event(self, severity: Severity, text: str) -> None:
        self.events.append((int(severity), text))
        del self.events[:-32]

    # ------------------------------------------------------------------ inputs

    def vision(
        self, t_s: float, *, stamp_s: float | None, position_m: Sequence[float], quaternion_wxyz: Sequence[float]
    ) -> bool:
        """One external-vision pose (ENU position, ENU/FLU attitude). ``stamp_s`` is the
        sample's own time stamp if it has one: used when it is on our clock (within a
        second of ``t_s``, as for every tandem process on one host), otherwise the
        sample is taken as measured ``EKF2_EV_DELAY`` before its arrival."""
        if int(self.params["EKF2_EV_CTRL"]) & 0b11 == 0:
            self.vision_rejected += 1
            return False
        if stamp_s is not None and math.isfinite(stamp_s) and abs(stamp_s - t_s) < _VISION_STAMP_WINDOW_S:
            t_exp = stamp_s
        else:
            t_exp = t_s - self.params["EKF2_EV_DELAY"] * 1e-3
        try:
            q = quat_normalize(quaternion_wxyz)
        except ValueError:
            self.vision_rejected += 1
            return False
        ok = self.estimator.update(t_exp, (float(position_m[0]), float(position_m[1]), float(position_m[2])), q)
        if ok:
            self.vision_accepted += 1
        else:
            self.vision_rejected += 1
        return ok

    def attitude_setpoint(self, t_s: float, sp: AttitudeSetpoint) -> bool:
        """Take a SET_ATTITUDE_TARGET; a non-finite used field rejects it (counted)."""
        rates = sp.body_rates_radps
        if not (all(map(_finite_or_none, rates)) and _finite_or_none(sp.thrust)):
            self.setpoints_rejected += 1
            return False
        if sp.quaternion_wxyz is not None:
            try:
                q = quat_normalize(sp.quaternion_wxyz)
            except ValueError:
                self.setpoints_rejected += 1
                return False
            sp = dataclasses.replace(sp, quaternion_wxyz=q)
        elif all(r is None for r in rates):
            if sp.thrust is None:
                self.setpoints_rejected += 1  # everything ignored: nothing to fly
                return False
        if self._sp_kind != "attitude" or sp.quaternion_wxyz is not None:
            self._rate_ref = None
        self._att_sp = sp
        self._sp_kind = "attitude"
        self._sp_t_s = t_s
        return True

    def position_setpoint(self, t_s: float, sp: PositionSetpoint) -> bool:
        """Take a SET_POSITION_TARGET_LOCAL_NED; a non-finite used field rejects it."""
        fields = (*sp.position_m, *sp.velocity_mps, *sp.accel_mps2, sp.yaw_rad, sp.yaw_rate_radps)
        if not all(map(_finite_or_none, fields)) or all(v is None for v in fields):
            self.setpoints_rejected += 1
            return False
        if self._sp_kind != "position":
            self._ref_active = False
        self._pos_sp = sp
        self._sp_kind = "position"
        self._sp_t_s = t_s
        return True

    # ------------------------------------------------------------------ commands

    def _mode_requirements(self, t_s: float, nav: Nav) -> str | None:
        """Why ``nav`` cannot be entered now, or None."""
        if nav == Nav.OFFBOARD:
            if not self.offboard_setpoint_fresh(t_s):
                return "no offboard setpoints"
            if self._offboard_needs_position() and not self.position_valid:
                return "offboard position setpoints need a local position estimate"
            return None
        if nav in _NEEDS_POSITION and not self.position_valid:
            return "no local position estimate"
        return None

    def _offboard_needs_position(self) -> bool:
        if self._sp_kind != "position" or self._pos_sp is None:
            return False
        sp = self._pos_sp
        return any(v is not None for v in (*sp.position_m, *sp.velocity_mps))

    def set_mode(self, t_s: float, main: int, sub: int = 0) -> Result:
        """MAV_CMD_DO_SET_MODE with PX4 custom main and sub mode."""
        if main == MAIN_POSCTL:
            nav = Nav.POSCTL
        elif main == MAIN_OFFBOARD:
            nav = Nav.OFFBOARD
        elif main == MAIN_AUTO:
            by_sub = {SUB_TAKEOFF: Nav.AUTO_TAKEOFF, SUB_LOITER: Nav.AUTO_LOITER, SUB_LAND: Nav.AUTO_LAND, SUB_RTL: Nav.AUTO_RTL}
            if sub == SUB_MISSION:
                self._event(Severity.CRITICAL, "Mode switch rejected: no valid mission")
                return Result.TEMPORARILY_REJECTED
            if sub not in by_sub:
                return Result.DENIED
            nav = by_sub[sub]
        elif main in (MAIN_MANUAL, MAIN_ALTCTL, MAIN_ACRO, MAIN_STABILIZED):
            self._event(Severity.CRITICAL, "Mode switch rejected: no manual control input")
            return Result.TEMPORARILY_REJECTED
        else:
            return Result.DENIED
        if nav == self._user_nav and self._failsafe is None:
            return Result.ACCEPTED  # idempotent
        why = self._mode_requirements(t_s, nav)
        if why is not None:
            self._event(Severity.CRITICAL, f"Mode switch rejected: {why}")
            return Result.TEMPORARILY_REJECTED
        if nav == Nav.AUTO_TAKEOFF:
            self._takeoff_height_m = self.params["MIS_TAKEOFF_ALT"]
        self._user_nav = nav
        if self._failsafe is not None:
            self._event(Severity.INFO, "Failsafe cleared: user took over")
            self._failsafe = None
        return Result.ACCEPTED

    def arming_blocker(self, t_s: float) -> str | None:
        """Why arming would be refused now (PX4's pre-arm checks that apply here), or None."""
        if not self._landed:
            return "not landed"
        if self._user_nav == Nav.AUTO_RTL:
            return "not possible in Return mode"
        return self._mode_requirements(t_s, self._user_nav)

    def arm(self, t_s: float, *, force: bool = False) -> Result:
        if self.armed:
            return Result.ACCEPTED
        if not force:
            why = self.arming_blocker(t_s)
            if why is not None:
                self._event(Severity.CRITICAL, f"Arming denied: {why}")
                return Result.TEMPORARILY_REJECTED
        self.armed = True
        self._armed_t_s = t_s
        self._nav_prev = None
        self._taken_off = False
        self._pid.reset()
        self._ref_active = False
        self._hold = None
        if self.position_valid and self.position_m is not None:
            self.home_m = self.position_m
            self.home_yaw_rad = self.rpy_rad[2]
        self._event(Severity.INFO, "Armed" + (" (forced)" if force else ""))
        return Result.ACCEPTED

    def disarm(self, t_s: float, *, force: bool = False, reason: str = "") -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not force and not self._landed:
            self._event(Severity.CRITICAL, "Disarming denied: not landed")
            return Result.TEMPORARILY_REJECTED
        self.armed = False
        self._failsafe = None
        self._event(Severity.INFO, "Disarmed" + (f" ({reason})" if reason else " (forced)" if force else ""))
        return Result.ACCEPTED

    def takeoff(self, t_s: float, height_m: float | None = None) -> Result:
        """MAV_CMD_NAV_TAKEOFF: AUTO_TAKEOFF to ``height_m`` above the current position
        (``MIS_TAKEOFF_ALT`` when None). Arming is separate, as on PX4."""
        if self.nav == Nav.AUTO_TAKEOFF and self._failsafe is None:
            return Result.ACCEPTED
        why = self._mode_requirements(t_s, Nav.AUTO_TAKEOFF)
        if why is not None:
            self._event(Severity.CRITICAL, f"Takeoff rejected: {why}")
            return Result.TEMPORARILY_REJECTED
        h = self.params["MIS_TAKEOFF_ALT"] if height_m is None or not math.isfinite(height_m) else height_m
        self._takeoff_height_m = max(0.5, float(h))
        self._user_nav = Nav.AUTO_TAKEOFF
        self._nav_prev = None  # re-enter even if already taking off
        self._failsafe = None
        return Result.ACCEPTED

    def land(self, t_s: float) -> Result:
        """MAV_CMD_NAV_LAND: AUTO_LAND here (DESCEND without a position estimate)."""
        if self.nav == Nav.AUTO_LAND and self._failsafe is None:
            return Result.ACCEPTED
        self._user_nav = Nav.AUTO_LAND
        self._failsafe = None
        return Result.ACCEPTED

    # ------------------------------------------------------------------ the step

    def update(
        self,
        t_s: float,
        *,
        rpy_rad: Vec3,
        rates_radps: Vec3,
        baro_alt_m: float,
        ground_contact: bool,
    ) -> tuple[float, float, float, float]:
        dt = t_s - self.t_s
        if not dt > 0.0:
            dt = 0.0
        self.t_s = t_s
        self.rpy_rad = rpy_rad
        self.rates_radps = rates_radps
        self._update_params()
        self._update_estimate(t_s, dt, baro_alt_m)
        self._update_landed(t_s, ground_contact)
        self._update_battery(dt)
        self._supervise(t_s)
        if not self.armed:
            self.thrust = 0.0
            self.attitude_target = None
            return (0.0, 0.0, 0.0, 0.0)
        nav = self.nav
        if nav != self._nav_prev:
            self._enter(nav)
            self._nav_prev = nav
        target = self._control(nav, dt)
        if target is None:
            self.thrust = 0.0
            self.attitude_target = None
            return self._fly(rpy_rad, rates_radps, AttitudeTarget(roll_rad=0.0, pitch_rad=0.0, yaw_rad=rpy_rad[2], thrust=0.0))
        self.attitude_target = target
        self.thrust = target.thrust
        return self._fly(rpy_rad, rates_radps, target)

    def _fly(self, rpy_rad: Vec3, rates_radps: Vec3, target: AttitudeTarget) -> tuple[float, float, float, float]:
        """The onboard attitude loop and mixer: the T-S fuzzy PDC law (eq. 13, gains from
        eq. 20) tracks the target attitude; the collective thrust is the target's share
        of the motors' maximum."""
        tau = self.attitude.update(
            rpy_rad, rates_radps, (target.roll_rad, target.pitch_rad, target.yaw_rad), target.yaw_rate_radps
        )
        thrust = min(max(target.thrust, 0.0), 1.0) * self.max_thrust_N
        if thrust <= 0.0:
            # Thrust zero means "motors at idle" (PX4): no torque authority wanted on the ground.
            tau = (0.0, 0.0, 0.0)
        return mix(self.airframe, thrust, tau)

    def _update_params(self) -> None:
        if self.params.changes == self._params_seen:
            return
        self._params_seen = self.params.changes
        tilt = min(self._pid_base.tilt_max_rad, math.radians(self.params["MPC_TILTMAX_AIR"]))
        self._pid.params = dataclasses.replace(
            self._pid_base, tilt_max_rad=tilt, hover_thrust=self.params["MPC_THR_HOVER"]
        )

    def _update_estimate(self, t_s: float, dt: float, baro_alt_m: float) -> None:
        if math.isfinite(baro_alt_m):
            if self._baro_z is None:
                self._baro_z = baro_alt_m
            elif dt > 0.0:
                zp = self._baro_z + self._baro_vz * dt
                r = baro_alt_m - zp
                # alpha-beta filter: climb rate for DESCEND, smoothed height for dead reckoning
                self._baro_z = zp + 0.05 * r
                self._baro_vz += 0.002 * r / dt
        est = self.estimator.estimate(t_s) if self.estimator.initialised else None
        valid = est is not None and est.age_s <= VISION_TIMEOUT_S and int(self.params["EKF2_EV_CTRL"]) & 0b11 != 0
        if valid:
            self.position_m = est.position_m
            self.velocity_mps = est.velocity_mps
            if self.home_m is None and self._landed and not self.armed:
                self.home_m = est.position_m
                self.home_yaw_rad = self.rpy_rad[2]
            if self._vision_lost_reported:
                self._event(Severity.INFO, "Vision position estimate recovered")
                self._vision_lost_reported = False
        elif self.position_m is not None:
            # Dead reckoning without vision: hold x, y; height from the barometer.
            z = self._baro_z if self._baro_z is not None else self.position_m[2]
            self.position_m = (self.position_m[0], self.position_m[1], z)
            self.velocity_mps = (0.0, 0.0, self._baro_vz)
            if self.position_valid and not self._vision_lost_reported:
                self._event(Severity.CRITICAL, "Vision position estimate lost")
                self._vision_lost_reported = True
        self.position_valid = valid

    def _update_landed(self, t_s: float, contact: bool) -> None:
        if contact and not self._landed:
            self._landed_since_s = t_s
        self._landed = contact
        if self.armed and not contact:
            self._taken_off = True
        if self.armed and contact:
            delay = self.params["COM_DISARM_LAND"] if self._taken_off else self.params["COM_DISARM_PRFLT"]
            since = max(self._landed_since_s, self._armed_t_s)
            if delay > 0.0 and t_s - since >= delay:
                self.disarm(t_s, reason="auto-disarm: landed" if self._taken_off else "auto-disarm: no take-off")

    def _update_battery(self, dt: float) -> None:
        if self.armed:
            drain = self.params["SIM_BAT_DRAIN"]
            floor = self.params["SIM_BAT_MIN_PCT"] * 0.01
            self._battery_remaining = max(floor, self._battery_remaining - dt / drain)
            self._current_a = 0.5 + 20.0 * max(self.thrust, 0.0) ** 1.5
        else:
            self._current_a = 0.3
        self._consumed_mah += self._current_a * dt / 3.6

    def _supervise(self, t_s: float) -> None:
        """Failsafes (offboard loss, position loss) and mode completions."""
        if not self.armed:
            return
        fs = self._failsafe
        in_offboard = self._user_nav == Nav.OFFBOARD
        lost = t_s - self._sp_t_s > self.params["COM_OF_LOSS_T"]
        if in_offboard and fs is None and lost:
            self._event(Severity.CRITICAL, "Failsafe: no offboard signal, holding")
            self._failsafe = fs = _Failsafe("offboard_loss", t_s, Nav.AUTO_LOITER, acting=False)
            if self.params["COM_FAIL_ACT_T"] <= 0.0:
                self._offboard_loss_action(fs)
        elif fs is not None and fs.kind == "offboard_loss" and not fs.acting:
            if not lost and in_offboard:
                self._event(Severity.INFO, "Offboard signal regained")
                self._failsafe = fs = None
            elif t_s - fs.t_start_s >= self.params["COM_FAIL_ACT_T"]:
                self._offboard_loss_action(fs)
        nav = self.nav
        needs_pos = nav in _NEEDS_POSITION or (nav == Nav.OFFBOARD and self._sp_kind == "position"
                                               and self._offboard_needs_position())
        if needs_pos and not self.position_valid and not (self._landed and not self._taken_off):
            self._event(Severity.CRITICAL, "Failsafe: no local position, descending")
            self._failsafe = _Failsafe("position_loss", t_s, Nav.DESCEND, acting=True)
        if self._failsafe is not None and self._failsafe.nav == Nav.TERMINATION:
            self.disarm(t_s, force=True, reason="flight termination")

    def _offboard_loss_action(self, fs: _Failsafe) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        fs.acting = True
        if act == px4_params.OBL_LAND:
            fs.nav = Nav.AUTO_LAND
            text = "landing"
        elif act == px4_params.OBL_RETURN:
            fs.nav = Nav.AUTO_RTL
            text = "returning"
        elif act == px4_params.OBL_TERMINATE:
            fs.nav = Nav.TERMINATION
            text = "terminating"
        elif act == px4_params.OBL_DISARM:
            fs.nav = Nav.TERMINATION
            text = "disarming"
        elif act == px4_params.OBL_HOLD:
            fs.nav = Nav.AUTO_LOITER
            text = "holding"
        else:
            # Position / Altitude / Manual need RC sticks: without RC they hold (centred sticks).
            fs.nav = Nav.POSCTL
            text = "position mode"
        self._event(Severity.CRITICAL, f"Failsafe action: {text}")

    # ------------------------------------------------------------------ control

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
                self._hold = list(self.position_m)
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
            if not self._landed and self._ref_pos[2] >= hold[2] - 1e-6 and self.position_m[2] > hold[2] - 0.1:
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
        tilt_max = math.radians(self.params["MPC_TILTMAX_AIR"])
        if sp.thrust is not None:
            self._thrust_hold = _clip(sp.thrust, 0.0, 1.0)
        thrust = self._thrust_hold
        rates = sp.body_rates_radps
        yaw_rate = rates[2] if rates[2] is not None else 0.0
        if sp.quaternion_wxyz is not None:
            roll, pitch, yaw = euler_from_quat(sp.quaternion_wxyz)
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
        # Clip the tilt (angle of body z from vertical, cos = cos(roll) cos(pitch)).
        tilt = math.acos(_clip(math.cos(roll) * math.cos(pitch), -1.0, 1.0))
        if tilt > tilt_max:
            s = tilt_max / tilt
            roll, pitch = roll * s, pitch * s
            if self._rate_ref is not None:
                self._rate_ref[0], self._rate_ref[1] = roll, pitch
        self.position_target = None
        self._ref_active = False
        if self._landed and thrust <= 0.0:
            self._idle()
        return AttitudeTarget(roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, thrust=thrust, yaw_rate_radps=yaw_rate)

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
        return AttitudeTarget(roll_rad=0.0, pitch_rad=0.0, yaw_rad=self._hold_yaw, thrust=thrust)
