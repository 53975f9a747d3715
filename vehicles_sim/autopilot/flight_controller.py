"""Onboard control of the simulated UAV: arming, modes, the fuzzy attitude loop, the mixer.

This is the part of a PX4-like autopilot that the paper puts onboard: the T-S fuzzy
robust attitude controller (eq. 13, gains from eq. 20) tracking the attitude and thrust
setpoints the workstation streams (SET_ATTITUDE_TARGET's content), and the mixer that
turns thrust and torques into motor speeds. It is pure: the MAVLink node and the
in-process simulation both call it.
"""

from __future__ import annotations

import math

from gcs.core.control.fuzzy import FuzzyAttitudeController
from gcs.core.control.position import AttitudeTarget
from vehicles_sim.models.quadrotor import QuadrotorParams, mix

# PX4 leaves OFFBOARD (and refuses to enter it) without a setpoint this recent.
OFFBOARD_SETPOINT_TIMEOUT_S = 0.5
# PX4's COM_OF_LOSS_T default: setpoints older than this are a lost stream.
LOSS_TIMEOUT_S = 1.0
# Thrust, as a share of hover thrust, of the level descent when the stream is lost.
_DESCEND_THRUST_FRACTION = 0.9


class FlightController:
    """Step signature: ``update(t_s, *, rpy_rad, rates_radps) -> motor commands (rad/s)``
    at the attitude rate."""

    def __init__(self, *, airframe: QuadrotorParams, attitude: FuzzyAttitudeController) -> None:
        self.airframe = airframe
        self.attitude = attitude
        self.armed = False
        self.mode = "POSCTL"
        self._target: AttitudeTarget | None = None
        self._target_t_s = -math.inf
        self.nonfinite_setpoints = 0
        self.max_thrust_N = 4.0 * airframe.thrust_coeff_N_per_radps2 * airframe.motor_speed_max_radps**2
        self._hover = airframe.mass_kg * airframe.gravity_mps2 / self.max_thrust_N
        self._stopped = (0.0, 0.0, 0.0, 0.0)

    @property
    def offboard(self) -> bool:
        return self.mode == "OFFBOARD"

    def setpoint_fresh(self, t_s: float) -> bool:
        return t_s - self._target_t_s <= OFFBOARD_SETPOINT_TIMEOUT_S

    def set_attitude_target(self, t_s: float, target: AttitudeTarget) -> bool:
        """Take a setpoint; a non-finite one is dropped and counted (the last one holds)."""
        if not all(
            map(math.isfinite, (target.roll_rad, target.pitch_rad, target.yaw_rad, target.thrust, target.yaw_rate_radps))
        ):
            self.nonfinite_setpoints += 1
            return False
        self._target = target
        self._target_t_s = t_s
        return True

    def set_mode(self, t_s: float, mode: str) -> bool:
        if mode == "OFFBOARD" and not self.setpoint_fresh(t_s):
            return False
        self.mode = mode
        return True

    def arm(self, t_s: float) -> bool:
        if self.offboard and not self.setpoint_fresh(t_s):
            return False
        self.armed = True
        return True

    def disarm(self, t_s: float) -> bool:
        self.armed = False
        return True

    def update(
        self, t_s: float, *, rpy_rad: tuple[float, float, float], rates_radps: tuple[float, float, float]
    ) -> tuple[float, float, float, float]:
        if not self.armed:
            return self._stopped
        tgt = self._target
        lost = self.offboard and tgt is not None and t_s - self._target_t_s > LOSS_TIMEOUT_S
        if tgt is None or not (self.offboard or self.mode == "AUTO_LAND"):
            # Armed with nothing to track: idle on the ground (thrust floor of the mixer).
            return mix(self.airframe, 0.0, (0.0, 0.0, 0.0))
        if self.mode == "AUTO_LAND" or lost:
            # The stream stopped (or the GCS handed the vehicle over): without a position
            # estimate in this in-process model, level out and sink gently, as PX4's
            # descend failsafe does. The distributed autopilot has the full PX4 logic.
            tgt = AttitudeTarget(roll_rad=0.0, pitch_rad=0.0, yaw_rad=rpy_rad[2], thrust=_DESCEND_THRUST_FRACTION * self._hover)
        return self.control(rpy_rad=rpy_rad, rates_radps=rates_radps, target=tgt)

    def control(
        self,
        *,
        rpy_rad: tuple[float, float, float],
        rates_radps: tuple[float, float, float],
        target: AttitudeTarget,
    ) -> tuple[float, float, float, float]:
        """One step of the attitude loop and mixer on a given target, whatever the mode
        (the autopilot's position and failsafe modes call this directly)."""
        tgt = target
        tau = self.attitude.update(
            rpy_rad,
            rates_radps,
            (tgt.roll_rad, tgt.pitch_rad, tgt.yaw_rad),
            tgt.yaw_rate_radps,
        )
        thrust = min(max(tgt.thrust, 0.0), 1.0) * self.max_thrust_N
        if thrust <= 0.0:
            # Thrust zero means "motors at idle" (PX4): no torque authority wanted on the ground.
            tau = (0.0, 0.0, 0.0)
        return mix(self.airframe, thrust, tau)
