"""Model parameters of the simulated vehicles (and their attitude design), from the typed config.

The one place where config sections become the models' own parameter structs, shared
by the in-process simulation and the vehicle processes.
"""

from __future__ import annotations

import functools

from gcs.config import Airframe, AttitudeDesign, Config
from gcs.control.fuzzy import FuzzyDesign, TSFuzzyModel, synthesize
from vehicles_sim.models.bicycle import BicycleParams
from vehicles_sim.models.mocap import MocapParams
from vehicles_sim.models.quadrotor import QuadrotorParams
from vehicles_sim.models.wind import WindParams


def quadrotor_params(airframe: Airframe, *, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> QuadrotorParams:
    a = airframe
    return QuadrotorParams(
        mass_kg=a.mass_kg * mass_scale,
        inertia_kgm2=tuple(j * inertia_scale for j in a.inertia_kgm2),  # type: ignore[arg-type]
        arm_length_m=a.arm_length_m,
        thrust_coeff_N_per_radps2=a.thrust_coeff_N_per_radps2,
        torque_coeff_m=a.torque_coeff_m,
        rotor_inertia_kgm2=a.rotor_inertia_kgm2,
        motor_time_constant_s=a.motor_time_constant_s,
        motor_speed_min_radps=a.motor_speed_min_radps,
        motor_speed_max_radps=a.motor_speed_max_radps,
        drag_coeff_Ns_per_m=a.drag_coeff_Ns_per_m,
    )


def bicycle_params(cfg: Config) -> BicycleParams:
    u = cfg.ugv
    return BicycleParams(
        wheelbase_m=u.wheelbase_m,
        steer_limit_rad=u.steer_limit_rad,
        steer_rate_limit_radps=u.steer_rate_limit_radps,
        steer_time_constant_s=u.steer_time_constant_s,
        speed_max_mps=u.speed_max_mps,
        drive_time_constant_s=u.drive_time_constant_s,
        drive_gain=u.drive_gain,
        rolling_friction_mps2=u.rolling_friction_mps2,
        accel_max_mps2=u.accel_max_mps2,
    )


def mocap_params(cfg: Config) -> MocapParams:
    m = cfg.mocap
    return MocapParams(
        rate_hz=m.rate_hz,
        position_noise_m=m.position_noise_m,
        attitude_noise_rad=m.attitude_noise_rad,
        latency_s=m.latency_s,
        jitter_s=m.jitter_s,
        dropout_probability=m.dropout_probability,
        outlier_probability=m.outlier_probability,
        outlier_m=m.outlier_m,
    )


def wind_params(cfg: Config) -> WindParams:
    w = cfg.wind
    return WindParams(mean_mps=w.mean_mps, gust_std_mps=w.gust_std_mps, gust_time_constant_s=w.gust_time_constant_s)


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
