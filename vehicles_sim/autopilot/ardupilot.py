"""The ArduPilot flavour of the simulated autopilot: ArduCopter's modes, failsafes,
GUID_OPTIONS thrust handling and EKF origin, as a mixin of
:class:`~vehicles_sim.autopilot.commander.Autopilot`.

Why a module of its own: :mod:`~vehicles_sim.autopilot.commander` is the flight code
both flavours share (modes as navigation states, arming, the estimate, the step);
this module holds only what ArduCopter does differently, so neither flavour's rules
are read through the other's. The commander still chooses between them inline
(``self.flavour == "ardupilot"``) at the few places the rules differ, so a PX4 tick
pays no extra call; the state lives on the one autopilot object.

With a :class:`~vehicles_sim.autopilot.ardupilot_params.ArduPilotParams` table the same
flight code runs under ArduCopter's rules, reported as ArduCopter modes
(:meth:`ArduPilotFlavour.set_ardupilot_mode`, :attr:`ArduPilotFlavour.ardupilot_mode`):

- GUIDED (4; needs a position estimate) and GUIDED_NOGPS (20) take the setpoints;
  neither needs a setpoint stream to be entered (without one the vehicle holds), and
  arming in either is allowed. LAND (9), BRAKE (17, hold), LOITER (5, hold: no RC),
  RTL (6); manual modes are refused as on PX4. POSCTL/AUTO_LOITER/AUTO_LAND/DESCEND
  report as LOITER/BRAKE/LAND/LAND.
- SET_ATTITUDE_TARGET's thrust is a climb-rate demand (0.5 holds the height, 1 climbs
  at WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN) unless GUID_OPTIONS bit 3 makes it
  thrust (ArduCopter's GCS_Mavlink.cpp); the climb rate is flown by a vertical-speed
  loop on the estimate.
- Vision is used only once an EKF origin is set (SET_GPS_GLOBAL_ORIGIN:
  :meth:`ArduPilotFlavour.set_ekf_origin`) and with VISO_TYPE and EK3_SRC1_POSXY = 6.
- Failsafes: the GCS failsafe (FS_GCS_ENABLE's action once no heartbeat from
  SYSID_MYGCS for FS_GCS_TIMEOUT, after one was seen; on the ground it disarms);
  GUID_TIMEOUT: a position/velocity stream older than it stops and holds (an attitude
  stream is held after 0.1 s already, stricter than ArduCopter's level-and-hold after
  GUID_TIMEOUT: a stale tilt is not flown for seconds); position loss in a mode that
  needs it (GUIDED included) lands, as ArduCopter's EKF failsafe (FS_EKF_ACTION).
  PX4's COM_OF_LOSS_T offboard-loss failsafe does not exist in this flavour.
"""

from __future__ import annotations

import dataclasses
import math

from gcs.adapters.links import flavours as fl
from gcs.core.control.position import GRAVITY_MPS2
from vehicles_sim.autopilot import ardupilot_params as apm
from vehicles_sim.autopilot.state import AutopilotState
from vehicles_sim.autopilot.types import AttitudeSetpoint, Nav, Result, Severity, _Failsafe


# ArduCopter mode numbers (the one table both sides of the wire read).
_AP_NUMBERS = {name: number for number, name in fl.ARDUCOPTER_MODES.items()}
AP_GUIDED, AP_GUIDED_NOGPS = _AP_NUMBERS["GUIDED"], _AP_NUMBERS["GUIDED_NOGPS"]
AP_LAND, AP_BRAKE, AP_LOITER, AP_RTL = _AP_NUMBERS["LAND"], _AP_NUMBERS["BRAKE"], _AP_NUMBERS["LOITER"], _AP_NUMBERS["RTL"]
AP_STABILIZE = _AP_NUMBERS["STABILIZE"]
# ArduCopter mode the user may select -> the navigation state that flies it.
_AP_SELECT: dict[int, Nav] = {
    AP_GUIDED: Nav.OFFBOARD,
    AP_GUIDED_NOGPS: Nav.OFFBOARD,
    AP_LAND: Nav.AUTO_LAND,
    AP_BRAKE: Nav.AUTO_LOITER,
    AP_LOITER: Nav.POSCTL,
    _AP_NUMBERS["POSHOLD"]: Nav.POSCTL,
    AP_RTL: Nav.AUTO_RTL,
    _AP_NUMBERS["SMART_RTL"]: Nav.AUTO_RTL,
}
_AP_MANUAL = frozenset(_AP_NUMBERS[n] for n in ("STABILIZE", "ACRO", "ALT_HOLD", "SPORT", "DRIFT", "FLIP", "THROW"))
# Navigation state -> the ArduCopter mode it reports (OFFBOARD: the GUIDED variant chosen).
_AP_REPORT: dict[Nav, int] = {
    Nav.POSCTL: AP_LOITER,
    Nav.AUTO_TAKEOFF: AP_GUIDED,  # ArduCopter takes off in GUIDED (NAV_TAKEOFF)
    Nav.AUTO_LOITER: AP_BRAKE,
    Nav.AUTO_LAND: AP_LAND,
    Nav.AUTO_RTL: AP_RTL,
    Nav.OFFBOARD: AP_GUIDED,
    Nav.DESCEND: AP_LAND,
    Nav.TERMINATION: AP_STABILIZE,
}
# FS_GCS_ENABLE -> the navigation state of the GCS failsafe, and its words. SmartRTL,
# DO_LAND_START and Brake fall back as ArduCopter does without a path, mission or
# position hold to use: RTL, RTL, Land.
_FS_GCS_ACTIONS: dict[int, tuple[Nav, str]] = {
    apm.FS_GCS_RTL: (Nav.AUTO_RTL, "RTL"),
    2: (Nav.AUTO_RTL, "RTL"),
    apm.FS_GCS_SMARTRTL_RTL: (Nav.AUTO_RTL, "RTL"),
    apm.FS_GCS_SMARTRTL_LAND: (Nav.AUTO_LAND, "Land"),
    apm.FS_GCS_LAND: (Nav.AUTO_LAND, "Land"),
    apm.FS_GCS_AUTO_DO_LAND_START_RTL: (Nav.AUTO_RTL, "RTL"),
    apm.FS_GCS_BRAKE_LAND: (Nav.AUTO_LAND, "Land"),
}
_CLIMB_GAIN_PER_S = 2.0
"""ArduPilot climb-rate thrust: the vertical-speed loop gain (as DESCEND's)."""


class ArduPilotFlavour(AutopilotState):
    """ArduCopter's rules on :class:`~vehicles_sim.autopilot.commander.Autopilot`: it
    reads and writes the autopilot's mode, setpoint, estimate and failsafe state."""

    def _init_ardupilot(self) -> None:
        """The ArduPilot flavour's own state (set in every flavour: it is read only in this one)."""
        self._guided_mode = AP_GUIDED
        """The GUIDED variant the user chose (ArduCopter number) while in OFFBOARD."""
        self._gcs_hb_t_s: float | None = None
        """Last heartbeat of SYSID_MYGCS (None: never seen, no GCS failsafe)."""
        self.ekf_origin: tuple[int, int, int] | None = None
        """(lat 1e-7 deg, lon 1e-7 deg, alt mm) from SET_GPS_GLOBAL_ORIGIN."""
        self._climb_mps: float | None = None
        """The climb rate a climb-rate SET_ATTITUDE_TARGET asked for (ArduPilot), or None."""
        self._origin_wait_reported = False

    @property
    def ardupilot_mode(self) -> int:
        """HEARTBEAT.custom_mode in ArduPilot flavour: the ArduCopter mode number."""
        nav = self.nav
        if nav == Nav.OFFBOARD:
            return self._guided_mode
        return _AP_REPORT[nav]

    # ------------------------------------------------------------------ commands

    def set_ardupilot_mode(self, t_s: float, number: int) -> Result:
        """MAV_CMD_DO_SET_MODE (or SET_MODE) with an ArduCopter custom mode number."""
        nav = _AP_SELECT.get(number)
        if nav is None:
            if number in _AP_MANUAL:
                self._event(Severity.CRITICAL, "Mode change failed: no manual control input")
                return Result.TEMPORARILY_REJECTED
            return Result.DENIED
        previous = self._guided_mode
        if nav == Nav.OFFBOARD:
            self._guided_mode = number
        if nav == self._user_nav and self._failsafe is None and self._guided_mode == previous:
            return Result.ACCEPTED
        why = self._mode_requirements(t_s, nav)
        if why is not None:
            self._guided_mode = previous
            self._event(Severity.CRITICAL, f"Mode change to {fl.ARDUCOPTER_MODES[number]} failed: {why}")
            return Result.TEMPORARILY_REJECTED
        self._user_nav = nav
        if self._failsafe is not None:
            self._event(Severity.INFO, "Failsafe cleared: user took over")
            self._failsafe = None
        return Result.ACCEPTED

    def set_ekf_origin(self, t_s: float, lat_e7: int, lon_e7: int, alt_mm: int) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: the EKF origin (ArduPilot keeps the first one)."""
        if self.ekf_origin is not None:
            return False
        self.ekf_origin = (int(lat_e7), int(lon_e7), int(alt_mm))
        self._event(Severity.INFO, "EKF3 origin set")
        return True

    def gcs_heartbeat(self, t_s: float) -> None:
        """A heartbeat of the GCS (SYSID_MYGCS) arrived: the GCS failsafe's input."""
        self._gcs_hb_t_s = t_s

    # ------------------------------------------------------------------ inputs

    def _vision_before_origin(self) -> None:
        """A vision sample before SET_GPS_GLOBAL_ORIGIN: ArduPilot's EKF3 does not fuse
        ExternalNav before it has an origin (counted as rejected, said once)."""
        self.vision_rejected += 1
        if not self._origin_wait_reported:
            self._origin_wait_reported = True
            self._event(Severity.WARNING, "EKF3 waiting for origin: vision ignored (SET_GPS_GLOBAL_ORIGIN)")

    def _guided_thrust(self, sp: AttitudeSetpoint) -> AttitudeSetpoint:
        """SET_ATTITUDE_TARGET's thrust under GUID_OPTIONS: a climb rate (flown by the
        vertical-speed loop, the setpoint's thrust dropped) unless bit 3 makes it thrust."""
        if int(self.params["GUID_OPTIONS"]) & apm.GUID_OPTIONS_THRUST_AS_THRUST:
            return sp
        assert sp.thrust is not None  # attitude_setpoint calls it only with a thrust
        self._climb_mps = self._climb_rate_of(sp.thrust)
        return dataclasses.replace(sp, thrust=None)  # the thrust is flown from the climb rate

    def _guided_requirements(self) -> str | None:
        """Why GUIDED cannot be entered now, or None: it holds without setpoints; only it
        (not GUIDED_NOGPS) needs a position."""
        if self._guided_mode == AP_GUIDED and not self.position_valid:
            return "GUIDED needs a position estimate"
        return None

    # ------------------------------------------------------------------ the step

    def _climb_rate_of(self, thrust: float) -> float:
        """ArduCopter's SET_ATTITUDE_TARGET thrust as a climb rate (m/s, up): 0.5 holds,
        above climbs at up to WPNAV_SPEED_UP, below descends at up to WPNAV_SPEED_DN."""
        t = min(max(thrust, 0.0), 1.0)
        if t > 0.5:
            return (t - 0.5) * 2.0 * self.params["MPC_Z_VEL_MAX_UP"]
        return -(0.5 - t) * 2.0 * self.params["MPC_Z_VEL_MAX_DN"]

    def _ardupilot_flown(self, t_s: float, dt: float) -> Nav:
        """What flies now in ArduPilot flavour: the reported state, except that GUIDED
        with no setpoint yet, or a position/velocity stream older than GUID_TIMEOUT,
        holds where it is (ArduCopter's guided stop); a climb-rate attitude setpoint
        gets its thrust from the vertical-speed loop here."""
        nav = self.nav
        if nav != Nav.OFFBOARD:
            return nav
        if self._sp_kind is None:
            return Nav.AUTO_LOITER
        if self._sp_kind == "position" and t_s - self._sp_t_s > self.params["GUID_TIMEOUT"]:
            return Nav.AUTO_LOITER
        if self._sp_kind == "attitude" and self._climb_mps is not None:
            self._thrust_hold = self._climb_thrust()
        return nav

    def _climb_thrust(self) -> float:
        """Collective thrust for the climb rate asked: hover thrust plus a vertical-speed
        loop, tilt-compensated; idle on the ground unless it asks to climb."""
        climb_mps = self._climb_mps
        assert climb_mps is not None  # a climb-rate setpoint is being flown
        if self._landed and climb_mps <= 0.0:
            return 0.0
        vz = self.velocity_mps[2] if self.position_valid else self._baro_vz
        az = _CLIMB_GAIN_PER_S * (climb_mps - vz)
        az = min(max(az, -0.5 * GRAVITY_MPS2), 0.5 * GRAVITY_MPS2)
        roll, pitch, _ = self.rpy_rad
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        hover = self.params["MPC_THR_HOVER"]
        return min(max(hover * (GRAVITY_MPS2 + az) / GRAVITY_MPS2 / tilt, self.params["MPC_THR_MIN"]), 1.0)

    def _gcs_failsafe(self, t_s: float) -> None:
        """ArduCopter's GCS failsafe: FS_GCS_ENABLE's action once SYSID_MYGCS has been
        silent FS_GCS_TIMEOUT (only after it was heard once); on the ground it disarms.
        The heartbeat coming back clears the failsafe, leaving the mode it chose."""
        p = self.params
        if int(p["FS_GCS_ENABLE"]) == apm.FS_GCS_DISABLED or self._gcs_hb_t_s is None:
            return
        lost = t_s - self._gcs_hb_t_s > p["FS_GCS_TIMEOUT"]
        fs = self._failsafe
        if fs is not None and fs.kind == "gcs_loss":
            if not lost:
                self._user_nav = fs.nav  # ArduCopter stays in the failsafe's mode
                self._failsafe = None
                self._event(Severity.INFO, "GCS Failsafe Cleared")
            return
        if not lost or fs is not None:
            return
        if self._landed:
            self._event(Severity.CRITICAL, "GCS Failsafe - Disarming")
            self.disarm(t_s, force=True, reason="GCS failsafe on the ground")
            return
        if self.nav in (Nav.AUTO_LAND, Nav.DESCEND):
            return  # already landing: ArduCopter lets it continue
        nav, text = _FS_GCS_ACTIONS.get(int(p["FS_GCS_ENABLE"]), (Nav.AUTO_LAND, "Land"))
        self._failsafe = _Failsafe("gcs_loss", t_s, nav, acting=True)
        self._event(Severity.CRITICAL, f"GCS Failsafe: {text}")
