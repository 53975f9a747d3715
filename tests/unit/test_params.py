"""Config sections map onto the models' parameters by name: none may fall back silently."""

import dataclasses

import msgspec
import pytest

from gcs.config import load_config
from vehicles_sim.models.bicycle import BicycleParams
from vehicles_sim.models.mocap import MocapParams
from vehicles_sim.models.quadrotor import QuadrotorParams
from vehicles_sim.models.wind import WindParams
from vehicles_sim.params import bicycle_params, quadrotor_params

CFG = load_config()


@pytest.mark.parametrize(
    ("section", "cls", "model_only"),
    [
        (CFG.uav.airframe, QuadrotorParams, {"gravity_mps2"}),
        (CFG.ugv, BicycleParams, set()),
        (CFG.mocap, MocapParams, set()),
        (CFG.wind, WindParams, set()),
    ],
)
def test_every_model_parameter_comes_from_the_config(section, cls, model_only):
    config_keys = set(msgspec.structs.asdict(section))
    missing = {f.name for f in dataclasses.fields(cls) if f.init} - config_keys - model_only
    assert not missing, f"{cls.__name__} would use its own defaults for {missing}"


def test_values_and_scales_carried():
    q = quadrotor_params(CFG.uav.airframe, mass_scale=1.2, inertia_scale=0.8)
    assert q.mass_kg == pytest.approx(1.2 * CFG.uav.airframe.mass_kg)
    assert q.inertia_kgm2 == pytest.approx(tuple(0.8 * j for j in CFG.uav.airframe.inertia_kgm2))
    assert bicycle_params(CFG).accel_max_mps2 == CFG.ugv.accel_max_mps2
