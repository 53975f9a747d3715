"""The whole file as one struct: every section, and the checks that span sections
(the mocap bridge's bodies against the team, its vision path against ``[mavlink]``).

Apart from the sections (which never import each other) so that a cross-section rule
has one home; the loader converts a file into :class:`Config`.
"""

from __future__ import annotations

from gcs.config._base import _S
from gcs.config.network import Mavlink, Viewer, Zenoh
from gcs.config.scenario import Deployment, Estimation, Mission, Rates, Realtime, Safety, Trajectory
from gcs.config.vehicles import Team, Uav, Ugv
from gcs.config.world import Mocap, Sim, Wind


class Config(_S):
    deployment: Deployment
    rates: Rates
    realtime: Realtime
    trajectory: Trajectory
    ugv: Ugv
    uav: Uav
    team: Team
    mission: Mission
    safety: Safety
    estimation: Estimation
    mocap: Mocap
    wind: Wind
    sim: Sim
    zenoh: Zenoh
    mavlink: Mavlink
    viewer: Viewer

    def __post_init__(self) -> None:
        src = self.mocap.source
        if src.backend == "motioncapture":
            vehicles = [self.ugv.name, *(f.name for f in self.team.followers)]
            missing = [v for v in vehicles if v not in src.bodies]
            unknown = sorted(set(src.bodies) - set(vehicles))
            if missing or unknown:
                raise ValueError(f"`mocap.source.bodies`: must map exactly the vehicles {vehicles} to rigid bodies"
                                 + (f"; missing {missing}" if missing else "") + (f"; unknown {unknown}" if unknown else ""))
            if self.mavlink.vision_path == "direct":
                raise ValueError("`mocap.source.backend`: \"motioncapture\" needs mavlink.vision_path = \"gcs\" "
                                 "(the bridge sends no VISION_POSITION_ESTIMATE to the autopilots)")

