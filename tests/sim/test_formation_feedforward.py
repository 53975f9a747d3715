"""Formation feed-forward on a turning leader (issue 11): an S-shaped lap at 0.5 m/s with
a second follower 0.6 m to the side of the UGV in offset mode."""

import numpy as np
import pytest

import gcs.core.station as station_mod
from gcs.config import load_config
from vehicles_sim.inprocess import simulate
from helpers import needs_pure_python

FOLLOWERS = [
    {"name": "uav1", "sysid": 1, "mavlink": "udp:127.0.0.1:14580", "mode": "eq5", "distance_m": 0.3,
     "offset_m": [0.0, 0.0], "height_m": 1.0, "start_m": [-2.3, -0.2]},
    {"name": "uav2", "sysid": 2, "mavlink": "udp:127.0.0.1:14581", "mode": "offset", "distance_m": 0.0,
     "offset_m": [0.0, 0.6], "height_m": 1.3, "start_m": [-2.0, 0.4]},
]
S_LAP = {
    "team": {"followers": FOLLOWERS},
    "trajectory": {"waypoints_m": [[-2.0, -0.2], [-1.2, 0.5], [-0.4, -0.2], [0.4, -0.9], [1.2, -0.2]],
                   "speed_max_mps": 0.5},
}


def x_rms_m(res) -> float:
    ex = np.asarray(res.accumulator.series.uav["uav2"]["ex"])
    return float(np.sqrt(np.mean(ex**2)))


@needs_pure_python("patches Station._leader_yaw_accel")
@pytest.mark.parametrize("seed", [None, 2])
def test_leader_yaw_acceleration_feed_forward_cuts_the_offset_followers_x_error(seed, monkeypatch):
    cfg = load_config(overrides=S_LAP)
    res = simulate(cfg, seed=seed)
    assert res.completed, res.metrics["failsafes"]
    with_alpha = x_rms_m(res)
    # The same run with the alpha z x r term removed (the station's planned yaw
    # acceleration forced to zero), i.e. the feed-forward as it was before issue 11.
    monkeypatch.setattr(station_mod.Station, "_leader_yaw_accel", lambda self, t_s, dt_s=0.02: 0.0)
    without = x_rms_m(simulate(cfg, seed=seed))
    # Measured x rms: 2.89 -> 2.62 cm (default seed), 3.05 -> 2.78 cm (seed 2); x max
    # 7.8 -> 7.0 cm on the default seed. What remains is mostly the UGV's own yaw wobble
    # under pure pursuit, which the plan-based alpha does not contain.
    assert with_alpha < 0.95 * without, (with_alpha, without)
    assert res.metrics["followers"]["uav2"]["x_max_m"] < 0.08
