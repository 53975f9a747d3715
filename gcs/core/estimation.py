"""Per-body fusion of motion-capture poses: filtered position, velocity, yaw and yaw rate.

An alpha-beta filter per axis (and on the unwrapped yaw), run at each sample's own
exposure time, so latency and jitter do not bend the velocity estimate; the estimate is
then predicted forward to the time the controllers need it. Samples whose innovation is
beyond a gate are outliers and dropped (a marker swap must not kick the UAV); a run of
them means the body really moved (or the filter is wrong) and re-initialises it.
A body with no accepted sample for ``stale_after_s`` is stale: the mission's failsafe
reads that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from gcs.core.frames import euler_from_quat, wrap_pi

# Consecutive gated samples after which the filter is re-initialised on the new data.
_REINIT_AFTER = 5


@dataclass(frozen=True, kw_only=True)
class EstimatorParams:
    position_gain: float
    """alpha: share of the position innovation taken per sample."""
    velocity_gain: float
    """beta: share of the innovation / dt taken into the velocity per sample."""
    gate_m: float
    stale_after_s: float


class BodyEstimate(NamedTuple):
    t_s: float
    """The time this estimate is predicted to."""
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yaw_rate_radps: float
    age_s: float
    """Time since the exposure of the newest accepted sample."""
    healthy: bool


class BodyEstimator:
    """Step signature: ``update(t_exposure_s, position_m, quaternion_wxyz) -> accepted``,
    then ``estimate(t_s) -> BodyEstimate``."""

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self._t: float | None = None
        self._x = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._yaw = 0.0  # unwrapped
        self._yaw_rate = 0.0
        self._roll = 0.0
        self._pitch = 0.0
        self._gated_run = 0
        self.accepted = 0
        self.rejected = 0
        self.reinitialised = 0

    @property
    def initialised(self) -> bool:
        return self._t is not None

    def _reset(self, t_s: float, position_m, roll: float, pitch: float, yaw: float) -> None:
        self._t = t_s
        self._x = list(position_m)
        self._v = [0.0, 0.0, 0.0]
        self._yaw = yaw
        self._yaw_rate = 0.0
        self._roll, self._pitch = roll, pitch
        self._gated_run = 0

    def update(
        self,
        t_exposure_s: float,
        position_m: tuple[float, float, float],
        quaternion_wxyz: tuple[float, float, float, float],
        *,
        tracking_valid: bool = True,
        arrival_s: float | None = None,
        seq: int | None = None,
    ) -> bool:
        """Fuse one sample; False when it was rejected (invalid, out of order, gated)."""
        if not tracking_valid or not all(map(math.isfinite, (*position_m, *quaternion_wxyz))):
            self.rejected += 1
            return False
        roll, pitch, yaw = euler_from_quat(quaternion_wxyz)
        if self._t is None:
            self._reset(t_exposure_s, position_m, roll, pitch, yaw)
            self.accepted += 1
            return True
        dt = t_exposure_s - self._t
        if dt <= 0.0:
            # Late or duplicated frame: the filter has already moved past it.
            self.rejected += 1
            return False
        xp = [self._x[i] + self._v[i] * dt for i in range(3)]
        r = [position_m[i] - xp[i] for i in range(3)]
        if math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) > self.params.gate_m:
            self._gated_run += 1
            self.rejected += 1
            if self._gated_run >= _REINIT_AFTER:
                self.reinitialised += 1
                self._reset(t_exposure_s, position_m, roll, pitch, yaw)
                return True
            return False
        self._gated_run = 0
        a, b = self.params.position_gain, self.params.velocity_gain
        for i in range(3):
            self._x[i] = xp[i] + a * r[i]
            self._v[i] += b * r[i] / dt
        yp = self._yaw + self._yaw_rate * dt
        ry = wrap_pi(yaw - yp)
        self._yaw = yp + a * ry
        self._yaw_rate += b * ry / dt
        self._roll, self._pitch = roll, pitch
        self._t = t_exposure_s
        self.accepted += 1
        return True

    def estimate(self, t_s: float) -> BodyEstimate:
        """The state predicted to ``t_s`` (constant velocity from the newest sample)."""
        if self._t is None:
            nan = math.nan
            return BodyEstimate(
                t_s=t_s,
                position_m=(nan, nan, nan),
                velocity_mps=(nan, nan, nan),
                roll_rad=nan,
                pitch_rad=nan,
                yaw_rad=nan,
                yaw_rate_radps=nan,
                age_s=math.inf,
                healthy=False,
            )
        age = t_s - self._t
        dt = max(0.0, age)
        x, v = self._x, self._v
        return BodyEstimate(
            t_s=t_s,
            position_m=(x[0] + v[0] * dt, x[1] + v[1] * dt, x[2] + v[2] * dt),
            velocity_mps=(v[0], v[1], v[2]),
            roll_rad=self._roll,
            pitch_rad=self._pitch,
            yaw_rad=wrap_pi(self._yaw + self._yaw_rate * dt),
            yaw_rate_radps=self._yaw_rate,
            age_s=age,
            healthy=age <= self.params.stale_after_s,
        )
