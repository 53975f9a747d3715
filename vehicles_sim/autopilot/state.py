"""The simulated autopilot's shared state, declared once for its flight-code pieces.

:class:`~vehicles_sim.autopilot.commander.Autopilot` is built from three pieces kept in
their own modules (:class:`~vehicles_sim.autopilot.ardupilot.ArduPilotFlavour`,
:class:`~vehicles_sim.autopilot.estimate.OnboardEstimate`,
:class:`~vehicles_sim.autopilot.control.FlightControl`) that read and write the
autopilot's state, which ``Autopilot.__init__`` sets. :class:`AutopilotState` declares
that state and the few ``Autopilot`` methods the pieces call, so that each piece
type-checks on its own and a compiled (mypyc) build lays the attributes out once.

The pieces form one inheritance chain, ``Autopilot -> FlightControl -> OnboardEstimate
-> ArduPilotFlavour -> AutopilotState``, rather than a list of mixins: mypyc compiles
single inheritance only. The method resolution order is the one the mixin list
``Autopilot(FlightControl, OnboardEstimate, ArduPilotFlavour)`` gave.

Declarations only: no values, no behaviour (the stubs are always overridden).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gcs.core.control.position import PositionPID, PositionReference
    from gcs.core.estimation import BodyEstimator
    from vehicles_sim.autopilot.px4_params import Params
    from vehicles_sim.autopilot.types import AttitudeSetpoint, Nav, PositionSetpoint, Result, Severity, _Failsafe

    Vec3 = tuple[float, float, float]


class AutopilotState:
    params: Params
    flavour: str
    t_s: float
    armed: bool
    estimator: BodyEstimator
    position_m: Vec3 | None
    velocity_mps: Vec3
    rpy_rad: Vec3
    position_valid: bool
    home_m: Vec3 | None
    position_target: PositionReference | None
    _pid: PositionPID
    _sp_kind: str | None
    _sp_t_s: float
    _att_sp: AttitudeSetpoint | None
    _pos_sp: PositionSetpoint | None
    _user_nav: Nav
    _failsafe: _Failsafe | None
    _landed: bool
    _baro_z: float | None
    _baro_vz: float
    _takeoff_height_m: float
    _rate_ref: list[float] | None
    _hold: list[float] | None
    vision_accepted: int
    vision_rejected: int
    _vision_t_s: float
    _vision_lost_reported: bool

    @property
    def nav(self) -> Nav:
        raise NotImplementedError  # Autopilot's

    def _event(self, severity: Severity, text: str) -> None:
        raise NotImplementedError  # Autopilot's

    def _mode_requirements(self, t_s: float, nav: Nav) -> str | None:
        raise NotImplementedError  # Autopilot's

    def disarm(self, t_s: float, *, force: bool = False, reason: str = "") -> Result:
        raise NotImplementedError  # Autopilot's
