"""The simulated autopilot's onboard estimate: external vision, the barometer, and
inertial dead reckoning between fixes (EKF2 with vision, in spirit).

A mixin of :class:`~vehicles_sim.autopilot.commander.Autopilot`, apart from it as PX4
keeps ``ekf2`` apart from ``commander``: it turns sensor samples into the local
position the modes and failsafes read (``position_m``, ``velocity_mps``,
``position_valid``), and decides nothing about modes itself. The vision-aided fix is
:class:`~gcs.core.estimation.BodyEstimator` (the GCS's own estimator); this module
adds what an autopilot does around it: the ``EKF2_EV_CTRL`` / ``EKF2_EV_DELAY`` rules,
the freshness windows, the barometric height and the dead reckoning. The ArduPilot
flavour's one difference (no vision before an EKF origin) is a call into
:mod:`vehicles_sim.autopilot.ardupilot`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from gcs.core.control.position import GRAVITY_MPS2
from gcs.core.frames import quat_normalize
from vehicles_sim.autopilot.ardupilot import ArduPilotFlavour
from vehicles_sim.autopilot.types import VISION_TIMEOUT_S, Severity, _VISION_FRESH_S, _VISION_STAMP_WINDOW_S


class OnboardEstimate(ArduPilotFlavour):
    """Vision in (:meth:`vision`), the estimate out, updated once a tick by
    :meth:`_update_estimate`; state on the autopilot object."""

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
        if self.flavour == "ardupilot" and self.ekf_origin is None:
            self._vision_before_origin()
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
            self._vision_t_s = t_s
        else:
            self.vision_rejected += 1
        return ok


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
        if valid and t_s - self._vision_t_s <= _VISION_FRESH_S:
            assert est is not None  # valid
            self.position_m = est.position_m
            self.velocity_mps = est.velocity_mps
            if self.home_m is None and self._landed and not self.armed:
                self.home_m = est.position_m
                self.home_yaw_rad = self.rpy_rad[2]
            if self._vision_lost_reported:
                self._event(Severity.INFO, "Vision position estimate recovered")
                self._vision_lost_reported = False
        elif self.position_m is not None:
            # Between vision fixes that stopped coming, inertial dead reckoning (EKF2's in
            # spirit): the horizontal velocity integrates the acceleration the attitude
            # implies (thrust holding the height: a_xy = g * b_z,xy / b_z,z). A
            # constant-velocity prediction would let a hold brake a motion that is no
            # longer there (and fly the vehicle backwards). Height from vision while it
            # is valid, then from the barometer. Past VISION_TIMEOUT_S it is no fix:
            # position modes become unavailable, but DESCEND still brakes on it.
            vx, vy = self.velocity_mps[0], self.velocity_mps[1]
            if self.armed and not self._landed and dt > 0.0:
                roll, pitch, yaw = self.rpy_rad
                cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
                cy, sy = math.cos(yaw), math.sin(yaw)
                bz = max(cp * cr, 0.5)
                vx += GRAVITY_MPS2 * (cy * sp * cr + sy * sr) / bz * dt
                vy += GRAVITY_MPS2 * (sy * sp * cr - cy * sr) / bz * dt
            elif self._landed:
                vx = vy = 0.0
            if valid:
                assert est is not None
                z, vz = est.position_m[2], est.velocity_mps[2]
            else:
                z = self._baro_z if self._baro_z is not None else self.position_m[2]
                vz = self._baro_vz
            self.position_m = (self.position_m[0] + vx * dt, self.position_m[1] + vy * dt, z)
            self.velocity_mps = (vx, vy, vz)
            if not valid and self.position_valid and not self._vision_lost_reported:
                self._event(Severity.CRITICAL, "Vision position estimate lost")
                self._vision_lost_reported = True
        self.position_valid = valid

