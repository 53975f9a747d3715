"""Typed, frozen configuration loaded from TOML (``config/default.toml`` is the reference).

Every key is declared here with its unit in the name and its valid range. Decoding is
strict: an unknown key, a missing key, a wrong type or an out-of-range value is a
:class:`ConfigError` naming the file, the key and the reason, raised before anything
starts. msgspec does the type and range checks (and reports the key path); the
cross-field checks live in ``__post_init__`` of the struct that owns the fields.

The package's modules, one responsibility each; every public name is importable from
``gcs.config`` as before:

- ``loader``: read, ``extends``, merge overrides, convert, :class:`ConfigError`; save.
- ``root``: :class:`Config`, the whole file, and the checks that span sections.
- ``scenario``: deployment, rates, realtime, trajectory, mission, safety, estimation.
- ``vehicles``: the UGV (plant, controllers, link), the UAVs' airframe and design, the team.
- ``world``: the mocap (simulated and real source), the wind, the simulator.
- ``network``: Zenoh (endpoints, security, TLS), MAVLink, the viewer.
- ``params``: :func:`params_from`, config section -> component parameters by name.
- ``_base``: the struct base and the constrained scalar types every section uses.
"""

from gcs.config._base import MavlinkUrl, Name, NonNeg, NonNegVec3, Pos, PosVec3, Prob, Vec2, Vec3
from gcs.config.loader import (
    DEFAULT_CONFIG_PATH,
    ConfigError,
    config_from_dict,
    config_to_dict,
    load_config,
    save_config,
)
from gcs.config.network import Mavlink, Viewer, Zenoh, ZenohSecurity, ZenohTls
from gcs.config.params import params_from
from gcs.config.root import Config
from gcs.config.scenario import Deployment, Estimation, Mission, Rates, Realtime, Safety, Trajectory
from gcs.config.vehicles import (
    Airframe,
    AttitudeDesign,
    Follower,
    PositionControl,
    Pursuit,
    SpeedControl,
    Team,
    Uav,
    Ugv,
    UgvMavlink,
    UgvRos2,
)
from gcs.config.world import MOCAP_SYSTEMS, Mocap, MocapSource, Sim, SimUav, SimUgv, Wind

__all__ = [
    "DEFAULT_CONFIG_PATH", "MOCAP_SYSTEMS",
    "Airframe", "AttitudeDesign", "Config", "ConfigError", "Deployment", "Estimation", "Follower", "Mavlink",
    "MavlinkUrl", "Mission", "Mocap", "MocapSource", "Name", "NonNeg", "NonNegVec3", "Pos", "PosVec3",
    "PositionControl", "Prob", "Pursuit", "Rates", "Realtime", "Safety", "Sim", "SimUav", "SimUgv", "SpeedControl", "Team",
    "Trajectory", "Uav", "Ugv", "UgvMavlink", "UgvRos2", "Vec2", "Vec3", "Viewer", "Wind", "Zenoh",
    "ZenohSecurity", "ZenohTls",
    "config_from_dict", "config_to_dict", "load_config", "params_from", "save_config",
]
