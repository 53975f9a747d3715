"""Model parameters of the simulated vehicles (and their attitude design), from the typed config.

The one place where config sections become the models' own parameter structs, shared
by the in-process simulation and the vehicle processes.
"""

from __future__ import annotations

import dataclasses
import functools

import msgspec

from gcs.config import Airframe, AttitudeDesign, Config
from gcs.core.control.fuzzy import FuzzyDesign, TSFuzzyModel, synthesize
from vehicles_sim.models.bicycle import BicycleParams
from vehicles_sim.models.mocap import MocapParams
from vehicles_sim.models.quadrotor import QuadrotorParams
from vehicles_sim.models.wind import WindParams


def _take(section, cls, **changes):
    """``cls`` (a model's parameter dataclass) from the config section's fields of the
    same names: the config names its keys as the models name their parameters, so the
    mapping is by name, not a list to keep in step. ``changes`` override."""
    names = {f.name for f in dataclasses.fields(cls)}
    values = {k: v for k, v in msgspec.structs.asdict(section).items() if k in names}
    return cls(**{**values, **changes})


def quadrotor_params(airframe: Airframe, *, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> QuadrotorParams:
    """The plant; the scales are the model mismatch a robustness run applies to it."""
    return _take(
        airframe,
        QuadrotorParams,
        mass_kg=airframe.mass_kg * mass_scale,
        inertia_kgm2=tuple(j * inertia_scale for j in airframe.inertia_kgm2),
    )


def bicycle_params(cfg: Config) -> BicycleParams:
    return _take(cfg.ugv, BicycleParams)


def mocap_params(cfg: Config) -> MocapParams:
    return _take(cfg.mocap, MocapParams)


def wind_params(cfg: Config) -> WindParams:
    return _take(cfg.wind, WindParams)


@functools.lru_cache(maxsize=8)
def attitude_design(inertia_kgm2: tuple[float, float, float], att: AttitudeDesign) -> FuzzyDesign:
    """The LMI design for an airframe (cached: the same inputs give the same gains)."""
    model = TSFuzzyModel.from_inertia(inertia_kgm2=inertia_kgm2, rate_bounds_radps=att.rate_bounds_radps)
    return synthesize(
        model,
        theorem=att.theorem,
        disk_q=att.disk_q,
        disk_r=att.disk_r,
        gain_bound=att.gain_bound,
        margin=att.lmi_margin,
    )


def design_for(cfg: Config) -> FuzzyDesign:
    return attitude_design(tuple(cfg.uav.airframe.inertia_kgm2), cfg.uav.attitude)
