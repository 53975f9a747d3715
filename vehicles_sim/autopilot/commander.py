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

The ArduPilot flavour (ArduCopter's modes, GUID_OPTIONS thrust, the EKF origin, the GCS
and GUID_TIMEOUT failsafes) is :mod:`vehicles_sim.autopilot.ardupilot`, a mixin of this
class; the few places where the flavours' rules differ choose inline on ``flavour``.
The class is assembled from mixins, one per PX4 module: this one (commander,
navigator), :mod:`~vehicles_sim.autopilot.estimate` (EKF2 with vision) and
:mod:`~vehicles_sim.autopilot.control` (mc_pos_control). They are chained as single
bases over the state :mod:`~vehicles_sim.autopilot.state` declares (mypyc compiles single
inheritance only), in the order a mixin list would give.
"""

from __future__ import annotations

import dataclasses
import math

from gcs.core.control.fuzzy import FuzzyAttitudeController
from gcs.core.control.position import AttitudeTarget, PositionPID, PositionPIDParams, PositionReference
from gcs.core.estimation import BodyEstimator, EstimatorParams
from gcs.core.frames import quat_normalize
from vehicles_sim.autopilot import px4_params
from vehicles_sim.autopilot.ardupilot import AP_GUIDED
from vehicles_sim.autopilot.ardupilot import AP_RTL  # noqa: F401 (re-exported: the nodes read commander.AP_RTL)
from vehicles_sim.autopilot.control import FlightControl
from vehicles_sim.autopilot.px4_params import Params
from vehicles_sim.autopilot.types import (  # the vocabulary; re-exported for the nodes
    AttitudeSetpoint,
    BATTERY_CELLS,
    Battery,
    FLAG_CUSTOM_MODE,
    FLAG_SAFETY_ARMED,
    LandedState,
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STABILIZED,
    Nav,
    OFFBOARD_SETPOINT_TIMEOUT_S,
    PositionSetpoint,
    Result,
    STATE_ACTIVE,
    STATE_CRITICAL,
    STATE_STANDBY,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_RTL,
    SUB_TAKEOFF,
    Severity,
    Vec3,
    _NEEDS_POSITION,
    _REPORT,
    _CELL_V_EMPTY,
    _CELL_V_FULL,
    _Failsafe,
    _finite_or_none,
)
from vehicles_sim.models.airframe import QuadrotorParams, mix


# COM_OBL_RC_ACT -> the navigation state the offboard-loss failsafe takes, and its words.
_OBL_ACTIONS: dict[int, tuple[Nav, str]] = {
    px4_params.OBL_LAND: (Nav.AUTO_LAND, "landing"),
    px4_params.OBL_RETURN: (Nav.AUTO_RTL, "returning"),
    px4_params.OBL_TERMINATE: (Nav.TERMINATION, "terminating"),
    px4_params.OBL_DISARM: (Nav.TERMINATION, "disarming"),
    px4_params.OBL_HOLD: (Nav.AUTO_LOITER, "holding"),
}



class Autopilot(FlightControl):  # -> OnboardEstimate -> ArduPilotFlavour (autopilot/state.py)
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
        self._vision_t_s = -math.inf
        self._vision_lost_reported = False
        # ArduPilot flavour.
        self.flavour: str = getattr(params, "flavour", "px4")
        self._init_ardupilot()
    # ------------------------------------------------------------------ state, reports

    @property
    def nav(self) -> Nav:
        return self._failsafe.nav if self._failsafe is not None else self._user_nav

    @property
    def failsafe(self) -> str | None:
        """The active failsafe ('offboard_loss', 'position_loss'; ArduPilot: 'gcs_loss') or None."""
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
            sp = AttitudeSetpoint(q, sp.body_rates_radps, sp.thrust)  # replace() costs 5x, per setpoint
        elif all(r is None for r in rates):
            if sp.thrust is None:
                self.setpoints_rejected += 1  # everything ignored: nothing to fly
                return False
        if self._sp_kind != "attitude" or sp.quaternion_wxyz is not None:
            self._rate_ref = None
        self._climb_mps = None
        if self.flavour == "ardupilot" and sp.thrust is not None:
            sp = self._guided_thrust(sp)  # GUID_OPTIONS: climb rate or thrust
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
        if nav == Nav.OFFBOARD and self.flavour == "ardupilot":
            return self._guided_requirements()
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
        nav = self.nav if self.flavour == "px4" else self._ardupilot_flown(t_s, dt)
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
        if self.flavour == "ardupilot":
            self._gcs_failsafe(t_s)
            lost = False  # no PX4 offboard-loss failsafe in this flavour (GUID_TIMEOUT holds)
        else:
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
        if self.flavour == "ardupilot" and nav == Nav.OFFBOARD and self._guided_mode == AP_GUIDED:
            needs_pos = True  # ArduCopter's EKF failsafe: GUIDED needs its position
        if needs_pos and not self.position_valid and not (self._landed and not self._taken_off):
            self._event(Severity.CRITICAL, "Failsafe: no local position, descending")
            self._failsafe = _Failsafe("position_loss", t_s, Nav.DESCEND, acting=True)
        if self._failsafe is not None and self._failsafe.nav == Nav.TERMINATION:
            self.disarm(t_s, force=True, reason="flight termination")

    def _offboard_loss_action(self, fs: _Failsafe) -> None:
        fs.acting = True
        # Position / Altitude / Manual need RC sticks: without RC they hold (centred sticks).
        fs.nav, text = _OBL_ACTIONS.get(int(self.params["COM_OBL_RC_ACT"]), (Nav.POSCTL, "position mode"))
        self._event(Severity.CRITICAL, f"Failsafe action: {text}")
