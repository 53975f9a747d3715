"""Model parameters of the simulated vehicles (and their attitude design), from the typed config.

The models' parameter structs from the typed config, by field name
(:func:`gcs.config.params_from`), shared by the in-process simulation and the vehicle
processes. The attitude design from config is :func:`gcs.core.control.fuzzy.design_for`.
"""

from __future__ import annotations

from gcs.config import Airframe, Config, params_from
from vehicles_sim.models.bicycle import BicycleParams
from vehicles_sim.models.mocap import MocapParams
from vehicles_sim.models.quadrotor import QuadrotorParams
from vehicles_sim.models.wind import WindParams


def quadrotor_params(airframe: Airframe, *, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> QuadrotorParams:
    """The plant; the scales are the model mismatch a robustness run applies to it."""
    return params_from(
        airframe,
        QuadrotorParams,
        mass_kg=airframe.mass_kg * mass_scale,
        inertia_kgm2=tuple(j * inertia_scale for j in airframe.inertia_kgm2),
    )


def bicycle_params(cfg: Config) -> BicycleParams:
    return params_from(cfg.ugv, BicycleParams)


def mocap_params(cfg: Config) -> MocapParams:
    return params_from(cfg.mocap, MocapParams)


def wind_params(cfg: Config) -> WindParams:
    return params_from(cfg.wind, WindParams)
