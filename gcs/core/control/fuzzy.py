"""T-S fuzzy attitude model, LMI gain synthesis and PDC attitude law (Li & Zhu 2022, sec. 3.1).

Three pieces, in the paper's order, each in its own module and re-exported here (the
same objects, no wrapper), so callers import the fuzzy attitude loop from one place:

- :class:`TSFuzzyModel` (:mod:`gcs.core.control.fuzzy_model`) -- the Takagi-Sugeno model
  of the attitude subsystem (eq. 6-12): 8 linear vertex systems ``x_dot = A_i x + B_i u``
  blended by the memberships ``h_i`` of the body rates.
- :func:`synthesize` (:mod:`gcs.core.control.fuzzy_lmi`) -- PDC gains ``K_i = Y_i Q^-1``
  from the LMIs of Theorem 2 (eq. 17, quadratic stability), Theorem 3 (eq. 19, poles in
  a disk) or Theorem 4 (eq. 20, both), solved with cvxpy + Clarabel and then verified
  with numpy independently of the solver (:func:`verify_design`); the single-gain
  baseline :func:`synthesize_single`.
- :class:`FuzzyAttitudeController` (:mod:`gcs.core.control.fuzzy_pdc`) -- the PDC law
  ``u = sum_j h_j K_j x`` (eq. 13) on the attitude error, for a 500 Hz loop.

What this module holds itself is the design from config: :func:`design_for` maps a
config's airframe and ``[uav.attitude]`` to one of the two syntheses, cached
(:func:`attitude_design`) so the GCS, the simulated autopilot and a sweep's runs share
one solve per airframe.

Pure core: no sockets, threads, files or clocks. Rule indices are 0-based everywhere.
"""

from __future__ import annotations

import functools

from gcs.core.control.fuzzy_lmi import (
    FuzzyDesign,
    InfeasibleDesign,
    Verification,
    gains_document,
    synthesize,
    synthesize_single,
    verify_design,
)
from gcs.core.control.fuzzy_model import TSFuzzyModel
from gcs.core.control.fuzzy_pdc import FuzzyAttitudeController

__all__ = [
    "FuzzyAttitudeController",
    "FuzzyDesign",
    "InfeasibleDesign",
    "TSFuzzyModel",
    "Verification",
    "attitude_design",
    "design_for",
    "gains_document",
    "synthesize",
    "synthesize_single",
    "verify_design",
]


@functools.lru_cache(maxsize=8)
def attitude_design(inertia_kgm2: tuple[float, float, float], att) -> FuzzyDesign:
    """The LMI design for an airframe (cached: the same inputs give the same gains):
    ``att.design`` "fuzzy" is :func:`synthesize`, "single" the baseline :func:`synthesize_single`."""
    model = TSFuzzyModel.from_inertia(inertia_kgm2=inertia_kgm2, rate_bounds_radps=att.rate_bounds_radps)
    return (synthesize_single if att.design == "single" else synthesize)(
        model,
        theorem=att.theorem,
        disk_q=att.disk_q,
        disk_r=att.disk_r,
        gain_bound=att.gain_bound,
        margin=att.lmi_margin,
    )


def design_for(cfg) -> FuzzyDesign:
    """The design of ``cfg``'s airframe and ``[uav.attitude]`` (a :class:`gcs.config.Config`)."""
    return attitude_design(tuple(cfg.uav.airframe.inertia_kgm2), cfg.uav.attitude)
