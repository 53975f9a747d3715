"""T-S fuzzy model of the quadrotor attitude subsystem (Li & Zhu 2022, sec. 3.1, eq. 6-12).

:class:`TSFuzzyModel`: 8 linear vertex systems ``x_dot = A_i x + B_i u`` (eq. 11) blended
by the memberships ``h_i`` of the body rates (eq. 8-12), and the rule/premise encoding
(``N_RULES`` etc.) both the LMI design and the PDC law index by.

Apart from the design (:mod:`gcs.core.control.fuzzy_lmi`) and the law
(:mod:`gcs.core.control.fuzzy_pdc`) because it is the plant description both read: the
offline synthesis poses its LMIs on :meth:`TSFuzzyModel.vertices`, the online law blends
with the same memberships; neither belongs to the other. ``gcs.core.control.fuzzy``
re-exports it.

Pure core: no sockets, threads, files or clocks. Rule indices are 0-based everywhere.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

def _rebuild(cls, fields: dict):
    return cls(**fields)


def _reduce_frozen(obj) -> tuple:
    """Pickle a frozen dataclass by its init fields: a compiled (mypyc) frozen
    dataclass cannot be unpickled attribute by attribute (sweep workers get designs)."""
    return _rebuild, (type(obj), {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init})


__all__ = ["N_INPUTS", "N_PREMISES", "N_RULES", "N_STATES", "TSFuzzyModel"]

N_STATES = 6
N_INPUTS = 3
N_PREMISES = 3
N_RULES = 2**N_PREMISES


def _three_positive(name: str, values: Sequence[float]) -> tuple[float, float, float]:
    if len(values) != 3:
        raise ValueError(f"{name} needs 3 values, got {len(values)}")
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) and v > 0.0 for v in out):
        raise ValueError(f"{name} must be finite and > 0, got {out}")
    return out  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class TSFuzzyModel:
    """T-S fuzzy model of the quadrotor attitude subsystem (Li & Zhu 2022, eq. 6-12).

    State ``x = [phi, theta, psi, p, q, r]`` (rad, rad/s), input
    ``u = [tau_roll, tau_pitch, tau_yaw]`` (N m). Like the paper (small-angle manoeuvre,
    no gyroscopic moment) the body rates stand in for the Euler rates. The premise
    variables are the body rates, ``mu_1 = p, mu_2 = q, mu_3 = r`` (eq. 8), each in the
    symmetric range ``[-b_i, +b_i]`` (eq. 9), giving 2**3 = 8 rules.

    Rule ``i`` (0-based) takes ``mu_k`` at its Max if bit ``k-1`` of ``i`` is set, else at
    its Min: this is the paper's ``mu_1i`` row and its products ``h_1 .. h_8`` with
    ``M^1 = (Max - mu)/(Max - Min)`` (1 at Min) and ``M^2 = (mu - Min)/(Max - Min)``.

    The nonlinear terms of eq. 6 are factored as

    - ``phi_ddot   = ((Jy - Jz)/Jx * q) * r``  -> ``A_i[3, 5]``,
    - ``theta_ddot = ((Jz - Jx)/Jy * p) * r``  -> ``A_i[4, 5]``,
    - ``psi_ddot   = ((Jx - Jy)/Jz * p) * q``  -> ``A_i[5, 4]``,

    and ``B = [0; diag(1/Jx, 1/Jy, 1/Jz)]`` for every rule.

    Typos of the paper corrected here:

    - eq. 10's text makes rule 1 all-Max, but ``h_1 = M^1 M^1 M^1`` is 1 at all-Min; we
      follow the ``h`` products (rule 0 is all-Min, rule 7 all-Max).
    - the ``mu_3i`` row has 7 entries for 8 rules; the pattern of the ``h`` products
      (Min x 4, then Max x 4: bit 2 of the 0-based rule) is meant, as for the ``mu_2i``
      row (Min, Min, Max, Max, Min, Min, Max, Max) and the ``mu_1i`` row (alternating).
    - ``A_i4``'s last row puts ``(Jx - Jy)/Jz * mu_1`` in the ``p`` column, which would give
      ``psi_ddot = a p**2``; eq. 6 has ``a p q``, so the coefficient goes in the ``q`` column.

    - eq. 18 prints the disk region's ``L_11`` with a + sign. The disk ``|s + q| < r`` is
      ``[[-r, q + s], [q + s*, -r]] < 0``, so ``L_11 = L_22 = -r``; with +r the top-left
      block ``+r Q`` is positive and the LMI could never hold with Q > 0. Eq. 19's diagonal
      blocks ``-r Q`` follow the corrected sign (:func:`gcs.core.control.fuzzy_lmi._lmi_blocks`).
    - the gain bound of the LMI design is not in the paper as a bound on ``K_i``; see
      :func:`gcs.core.control.fuzzy_lmi.synthesize` for the Schur form used (``||K_i||^2 <= kappa``).

    With this factorisation ``mu_3 = r`` does not enter any ``A_i`` (rules ``i`` and
    ``i ^ 4`` share their vertex system); the 8 rules are kept as in the paper.
    """

    inertia_kgm2: Sequence[float]  # a 3-tuple after __post_init__ (checked there)
    """Principal moments of inertia (Jx, Jy, Jz), kg m^2."""
    rate_bounds_radps: Sequence[float]  # a 3-tuple after __post_init__
    """Premise bounds b_i: p, q, r are assumed in [-b_i, +b_i], rad/s (eq. 9)."""

    def __reduce__(self) -> tuple:
        return _reduce_frozen(self)

    def __post_init__(self) -> None:
        object.__setattr__(self, "inertia_kgm2", _three_positive("inertia_kgm2", self.inertia_kgm2))
        object.__setattr__(
            self, "rate_bounds_radps", _three_positive("rate_bounds_radps", self.rate_bounds_radps)
        )

    @classmethod
    def from_inertia(
        cls,
        *,
        inertia_kgm2: Sequence[float],
        rate_bounds_radps: Sequence[float],
    ) -> TSFuzzyModel:
        """Model for inertia (Jx, Jy, Jz) kg m^2 and symmetric rate bounds (b_p, b_q, b_r) rad/s."""
        return cls(inertia_kgm2=tuple(inertia_kgm2), rate_bounds_radps=tuple(rate_bounds_radps))

    def rule_premises(self, rule: int) -> tuple[float, float, float]:
        """The premise corner (p, q, r) of a rule (0-based), per the bit encoding above."""
        if not 0 <= rule < N_RULES:
            raise ValueError(f"rule must be in 0..{N_RULES - 1}, got {rule}")
        return tuple(  # type: ignore[return-value]
            b if (rule >> k) & 1 else -b for k, b in enumerate(self.rate_bounds_radps)
        )

    def system_at(self, p: float, q: float, r: float) -> tuple[np.ndarray, np.ndarray]:
        """The linear system (A: (6, 6), B: (6, 3)) of eq. 6 frozen at body rates (p, q, r)
        rad/s, factored as the vertices are; (0, 0, 0) is the centre of the premise box,
        where the rate couplings vanish (the single-gain baseline's design point)."""
        jx, jy, jz = self.inertia_kgm2
        a_mat = np.zeros((N_STATES, N_STATES))
        a_mat[0:3, 3:6] = np.eye(3)
        a_mat[3, 5] = (jy - jz) / jx * q
        a_mat[4, 5] = (jz - jx) / jy * p
        a_mat[5, 4] = (jx - jy) / jz * p
        b_mat = np.zeros((N_STATES, N_INPUTS))
        b_mat[3:6, :] = np.diag([1.0 / jx, 1.0 / jy, 1.0 / jz])
        return a_mat, b_mat

    def vertices(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertex systems (A: (8, 6, 6), B: (8, 6, 3)) of eq. 11-12."""
        jx, jy, jz = self.inertia_kgm2
        a_mat = np.zeros((N_RULES, N_STATES, N_STATES))
        a_mat[:, 0:3, 3:6] = np.eye(3)
        for i in range(N_RULES):
            p, q, _r = self.rule_premises(i)
            a_mat[i, 3, 5] = (jy - jz) / jx * q
            a_mat[i, 4, 5] = (jz - jx) / jy * p
            a_mat[i, 5, 4] = (jx - jy) / jz * p
        b_one = np.zeros((N_STATES, N_INPUTS))
        b_one[3:6, :] = np.diag([1.0 / jx, 1.0 / jy, 1.0 / jz])
        return a_mat, np.broadcast_to(b_one, (N_RULES, N_STATES, N_INPUTS)).copy()

    def memberships(self, p: float, q: float, r: float) -> np.ndarray:
        """Rule weights h_0..h_7 (eq. 12) at body rates (p, q, r) rad/s.

        Each premise is clipped into its bounds first, so the weights are always a convex
        combination (all >= 0, sum 1) -- outside the bounds the nearest face is used.
        """
        m_max = []
        for mu, b in zip((p, q, r), self.rate_bounds_radps):
            m_max.append(min(max((float(mu) + b) / (2.0 * b), 0.0), 1.0))  # M^2
        h = np.ones(N_RULES)
        for i in range(N_RULES):
            for k in range(N_PREMISES):
                h[i] *= m_max[k] if (i >> k) & 1 else 1.0 - m_max[k]
        return h
