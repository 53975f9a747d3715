"""Longitudinal speed control of the UGV (Li & Zhu 2022, section 3.2, eq. 23).

Feedforward plus PI on the speed error (eq. 23):

    U_G = K_f V_d + K_p e_v + K_i integral(e_v dt),    e_v = V_d - V.

The feedforward carries the nominal command (K_f ~ 1 for a drive whose speed
follows its command); the PI removes what the feedforward gets wrong (drive gain
below one, rolling friction, slope).

Anti-windup is by conditional integration (clamping): the integrator does not
accumulate on a tick where the output would be saturated and the error pushes it
further into that saturation. It keeps integrating whenever the error would pull the
output back inside, so once the error changes sign the output leaves saturation
within a tick or two instead of after the time it takes to unwind an integral
that grew during the whole saturation.

Extension (documented, not in the paper): the paper's Fig. 9 measures the
*longitudinal* error, the reference arc length minus the car's. A pure speed loop
only drives the speed error to zero and lets an along-track lag persist; adding a
bounded correction to the speed set-point,

    V_d = v_ref + clip(k_s (s_ref - s), +-max_correction),

turns that error into a first-order decay with time constant 1/k_s
(:func:`along_track_speed`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SpeedPI", "SpeedPIParams", "along_track_speed"]


@dataclass(frozen=True, kw_only=True)
class SpeedPIParams:
    """Gains and limits of :class:`SpeedPI` (eq. 23) and of the along-track correction."""

    kf: float = 1.0
    """K_f, feedforward gain on the desired speed (dimensionless)."""
    kp: float = 0.8
    """K_p, proportional gain on e_v (command m/s per m/s of error)."""
    ki: float = 4.0
    """K_i, integral gain on e_v (command m/s per m of accumulated error, 1/s)."""
    u_min_mps: float = 0.0
    """Lower command limit (0: this mission never reverses)."""
    u_max_mps: float = 1.5
    """Upper command limit (the drive's top speed)."""
    k_s_per_s: float = 2.0
    """Along-track correction gain k_s in V_d = v_ref + k_s (s_ref - s)."""
    along_track_max_mps: float = 0.3
    """Bound of the along-track correction k_s (s_ref - s)."""

    def __post_init__(self) -> None:
        for name in ("kf", "kp", "ki", "u_min_mps", "u_max_mps", "k_s_per_s", "along_track_max_mps"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"SpeedPIParams.{name} must be finite, got {getattr(self, name)!r}")
        for name in ("kp", "ki", "k_s_per_s", "along_track_max_mps"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"SpeedPIParams.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.u_min_mps < self.u_max_mps:
            raise ValueError(f"SpeedPIParams needs u_min_mps < u_max_mps, got {self.u_min_mps} and {self.u_max_mps}")


def along_track_speed(
    v_ref_mps: float,
    s_ref_m: float,
    s_m: float,
    *,
    k_s_per_s: float,
    max_correction_mps: float,
) -> float:
    """Speed set-point with the bounded along-track correction, never below zero.

    V_d = v_ref + clip(k_s (s_ref - s), +-max_correction), then max(V_d, 0): being ahead
    of the reference slows the car down to a stop, not into reverse. Non-finite
    positions give v_ref unchanged (no correction is better than a NaN one).
    """
    correction = k_s_per_s * (s_ref_m - s_m)
    if not math.isfinite(correction):
        correction = 0.0
    elif correction > max_correction_mps:
        correction = max_correction_mps
    elif correction < -max_correction_mps:
        correction = -max_correction_mps
    v = v_ref_mps + correction
    return v if v > 0.0 else 0.0


class SpeedPI:
    """Feedforward + PI speed controller with conditional-integration anti-windup (eq. 23)."""

    __slots__ = ("_p", "_integral_m")

    def __init__(self, params: SpeedPIParams) -> None:
        self._p = params
        self._integral_m = 0.0

    @property
    def params(self) -> SpeedPIParams:
        return self._p

    @property
    def integral_m(self) -> float:
        """The integral of e_v dt accumulated so far (metres of speed error)."""
        return self._integral_m

    def reset(self) -> None:
        """Empty the integrator (at a mission start, after a stop)."""
        self._integral_m = 0.0

    def update(self, dt_s: float, *, v_desired_mps: float, v_measured_mps: float) -> float:
        """Speed command U_G for this tick, clipped to [u_min_mps, u_max_mps].

        Non-finite inputs hold the integrator and return 0.0 (stop), since there is
        no error to act on and a NaN must never reach the drive. A negative dt_s is a
        programming error and raises ValueError.
        """
        if not (math.isfinite(dt_s) and math.isfinite(v_desired_mps) and math.isfinite(v_measured_mps)):
            return 0.0
        if dt_s < 0.0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        p = self._p
        e = v_desired_mps - v_measured_mps
        base = p.kf * v_desired_mps + p.kp * e
        trial = self._integral_m + e * dt_s
        u = base + p.ki * trial
        if (u > p.u_max_mps and e > 0.0) or (u < p.u_min_mps and e < 0.0):
            u = base + p.ki * self._integral_m  # saturated and pushing further: hold
        else:
            self._integral_m = trial
        if u > p.u_max_mps:
            return p.u_max_mps
        if u < p.u_min_mps:
            return p.u_min_mps
        return u
