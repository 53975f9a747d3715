"""PDC attitude law of the T-S fuzzy design (Li & Zhu 2022, eq. 13).

:class:`FuzzyAttitudeController` -- ``u = sum_j h_j K_j x`` on the attitude error, with
the memberships ``h_j`` of eq. 12 folded into a multilinear blend of the gains, fast
enough for a 500 Hz loop in a faster-than-real-time simulation.

Apart from the LMI design (:mod:`gcs.core.control.fuzzy_lmi`) because it is the online
half: it runs every attitude tick of the simulated autopilot, needs only a verified
:class:`~gcs.core.control.fuzzy_lmi.FuzzyDesign`, and never touches cvxpy.
``gcs.core.control.fuzzy`` re-exports it.

Pure core: no sockets, threads, files or clocks.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.core.control.fuzzy_lmi import FuzzyDesign
from gcs.core.control.fuzzy_model import N_INPUTS, N_PREMISES, N_RULES, N_STATES

__all__ = ["FuzzyAttitudeController"]

_PI = math.pi
_TAU = 2.0 * math.pi


class FuzzyAttitudeController:
    """PDC attitude law u = sum_j h_j(p, q, r) K_j x (Li & Zhu 2022, eq. 13).

    The error state is ``x = [roll - roll_d, pitch - pitch_d, wrap(yaw - yaw_d), p, q,
    r - yaw_rate_ref]`` with the yaw error wrapped to (-pi, pi]; the gains make
    ``A_i + B_i K_i`` stable, so u = K x (no minus sign).

    Because the h_j are multilinear in ``m_k = M_k^2`` (eq. 12), the blended gain is
    ``K(m) = sum_c (prod_{k in c} m_k) D_c`` over the 8 subsets c of the premises, with
    ``D_c`` the Moebius differences of the corner gains. Coefficients that are exactly
    zero (e.g. every c containing r when K_i = K_{i^4}, as synthesize() produces) are
    dropped, and the rest are held as flat float tuples: plain float arithmetic over a
    3x6 gain beats numpy's per-call overhead by a wide margin.
    """

    def __init__(self, design: FuzzyDesign) -> None:
        gains = np.asarray(design.gains, dtype=float)
        if gains.shape != (N_RULES, N_INPUTS, N_STATES) or not np.all(np.isfinite(gains)):
            raise ValueError(f"design gains must be finite (8, 3, 6), got shape {gains.shape}")
        self.design = design
        # In-place Moebius transform, one premise at a time: where K does not depend on a
        # premise the differences are of identical numbers, so the zeros are exact.
        diff = gains.copy()
        for k in range(N_PREMISES):
            for c in range(N_RULES):
                if c >> k & 1:
                    diff[c] = diff[c] - diff[c ^ (1 << k)]
        self._terms = tuple(
            (c, tuple(float(v) for v in diff[c].ravel()))
            for c in range(N_RULES)
            if np.any(diff[c] != 0.0)
        )
        self._half_inv_b = tuple(0.5 / b for b in design.model.rate_bounds_radps)

    def update(
        self,
        rpy_rad: tuple[float, float, float],
        rates_radps: tuple[float, float, float],
        rpy_ref_rad: tuple[float, float, float],
        yaw_rate_ref_radps: float = 0.0,
    ) -> tuple[float, float, float]:
        """Torques (tau_roll, tau_pitch, tau_yaw) N m for attitude (rad), body rates (rad/s)
        and reference attitude (rad) / yaw rate (rad/s).

        Any non-finite input gives (0.0, 0.0, 0.0): a NaN torque would poison the mixer
        and the integrator downstream, whereas zero torque leaves the mixer holding
        collective thrust only, and the caller counts these events. (Finite inputs so
        large that their sum overflows are treated the same way.)
        """
        roll, pitch, yaw = rpy_rad
        p, q, r = rates_radps
        roll_d, pitch_d, yaw_d = rpy_ref_rad
        if not math.isfinite(roll + pitch + yaw + p + q + r + roll_d + pitch_d + yaw_d + yaw_rate_ref_radps):
            return (0.0, 0.0, 0.0)
        e0 = roll - roll_d
        e1 = pitch - pitch_d
        e2 = yaw - yaw_d
        if e2 > _PI or e2 <= -_PI:
            e2 -= _TAU * math.floor((e2 + _PI) / _TAU)  # now in [-pi, pi)
            if e2 <= -_PI:
                e2 += _TAU
        e5 = r - yaw_rate_ref_radps

        hp, hq, hr = self._half_inv_b
        m1 = 0.5 + p * hp
        m1 = 0.0 if m1 < 0.0 else (1.0 if m1 > 1.0 else m1)
        m2 = 0.5 + q * hq
        m2 = 0.0 if m2 < 0.0 else (1.0 if m2 > 1.0 else m2)
        m3 = 0.5 + r * hr
        m3 = 0.0 if m3 < 0.0 else (1.0 if m3 > 1.0 else m3)
        m12 = m1 * m2
        weight = (1.0, m1, m2, m12, m3, m1 * m3, m2 * m3, m12 * m3)

        u0 = u1 = u2 = 0.0
        for c, d in self._terms:
            (k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, k12, k13, k14, k15, k16, k17) = d
            w = weight[c]
            u0 += w * (k0 * e0 + k1 * e1 + k2 * e2 + k3 * p + k4 * q + k5 * e5)
            u1 += w * (k6 * e0 + k7 * e1 + k8 * e2 + k9 * p + k10 * q + k11 * e5)
            u2 += w * (k12 * e0 + k13 * e1 + k14 * e2 + k15 * p + k16 * q + k17 * e5)
        return (u0, u1, u2)
