"""The paper's experiment in one process: completes, within bounds, deterministic."""

import json
import subprocess
import sys

import pytest

from gcs.config import load_config
from gcs.core.metrics import PAPER_BOUNDS as PAPER
from vehicles_sim.inprocess import simulate
from helpers import needs_pure_python


def assert_within_paper(metrics, scale=1.0):
    for (group, key), bound in PAPER.items():
        assert metrics[group][key] <= bound * scale, f"{group}.{key} = {metrics[group][key]:.4f} > {bound * scale}"


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    return simulate(load_config(), out_dir=out), out


def test_default_scenario_completes_within_paper_bounds(default_run):
    res, _ = default_run
    m = res.metrics
    assert res.completed, res.events[-3:]
    assert m["schema"] == "tandem.metrics.v1"
    assert m["completed"] is True and m["failsafes"] == []
    assert_within_paper(m)
    # The cooperative phase really happened and the UGV got to the end of its path.
    phases = [e["to"] for e in res.events if e["kind"] == "phase"]
    assert phases == ["arming", "takeoff", "hover", "join", "cooperative", "stop", "landing", "done"]
    s = res.accumulator.series
    end = res.station.path.point_at(res.station.path.length_m)
    assert abs(s.ugv_xy[-1][0] - end[0]) < 0.05 and abs(s.ugv_xy[-1][1] - end[1]) < 0.05
    # The UAV flew at the commanded 1 m during the cooperative phase.
    z = [p[2] for p in s.uav["uav1"]["xyz"]]
    assert min(z) > 0.9 and max(z) < 1.1


def test_run_folder(default_run):
    res, out = default_run
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["ugv"] == pytest.approx(res.metrics["ugv"])
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert [e["to"] for e in events if e["kind"] == "phase"][-1] == "done"
    assert (out / "report.png").stat().st_size > 20_000
    assert (out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (out / "telemetry.jsonl").read_text().splitlines()
    assert len(rows) > 1000 and json.loads(rows[-1])["phase"] == "done"


def test_same_seed_same_metrics_other_seed_differs(default_run):
    res, _ = default_run
    again = simulate(load_config())
    strip = lambda m: {k: v for k, v in m.items() if k not in ("wall_time_s", "realtime_factor")}  # noqa: E731
    assert strip(again.metrics) == strip(res.metrics)
    other = simulate(load_config(), seed=12345)
    assert other.completed
    assert other.metrics["uav"] != res.metrics["uav"]


def test_three_followers():
    followers = [
        {"name": "uav1", "sysid": 1, "mavlink": "udp:127.0.0.1:14580", "mode": "eq5", "distance_m": 0.3, "offset_m": [0.0, 0.0], "height_m": 1.0, "start_m": [-2.3, -0.2]},
        {"name": "uav2", "sysid": 2, "mavlink": "udp:127.0.0.1:14581", "mode": "offset", "distance_m": 0.0, "offset_m": [-0.2, 0.6], "height_m": 1.3, "start_m": [-2.2, 0.4]},
        {"name": "uav3", "sysid": 3, "mavlink": "udp:127.0.0.1:14582", "mode": "offset", "distance_m": 0.0, "offset_m": [-0.2, -0.6], "height_m": 1.6, "start_m": [-2.2, -0.8]},
    ]
    res = simulate(load_config(overrides={"team": {"followers": followers}}))
    assert res.completed, res.metrics["failsafes"]
    assert set(res.metrics["followers"]) == {"uav1", "uav2", "uav3"}
    assert_within_paper(res.metrics)
    for name, h in (("uav2", 1.3), ("uav3", 1.6)):
        z = [p[2] for p in res.accumulator.series.uav[name]["xyz"]]
        assert abs(sum(z) / len(z) - h) < 0.03


@pytest.mark.parametrize("scale", [0.8, 1.2])
def test_robust_to_mass_and_inertia_mismatch_and_stronger_wind(scale):
    cfg = load_config(
        overrides={
            "sim": {"plant_mass_scale": scale, "plant_inertia_scale": scale},
            "wind": {"mean_mps": [0.6, -0.3, 0.0], "gust_std_mps": [0.6, 0.6, 0.2]},
        }
    )
    res = simulate(cfg)
    assert res.completed, res.metrics["failsafes"]
    assert_within_paper(res.metrics)


def test_cli_json_prints_only_the_metrics_object():
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "simulate", "--json", "--seed", "3"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["schema"] == "tandem.metrics.v1" and doc["completed"] is True
    assert set(doc) >= {"source", "sim_time_s", "wall_time_s", "realtime_factor", "ugv", "uav", "failsafes"}


# What the default scenario must show (issue: half the paper's figures or better, with
# noise, latency and wind on); the paper's own bounds are asserted above.
TARGET = {
    ("ugv", "lateral_max_m"): 0.05,
    ("ugv", "longitudinal_max_m"): 0.05,
    ("uav", "x_max_m"): 0.05,
    ("uav", "y_max_m"): 0.05,
    ("uav", "z_max_m"): 0.05,
    ("uav", "yaw_max_deg"): 5.0,
    ("uav", "roll_max_deg"): 5.0,
    ("uav", "pitch_max_deg"): 5.0,
}


def test_default_scenario_meets_the_tighter_targets(default_run):
    res, _ = default_run
    for (group, key), bound in TARGET.items():
        assert res.metrics[group][key] <= bound, f"{group}.{key} = {res.metrics[group][key]:.4f} > {bound}"
    # Noise, latency and wind really were on: the mocap model dropped and the filter gated.
    assert res.counters["mocap_dropped"] > 0


def test_cli_gains_json():
    proc = subprocess.run([sys.executable, "-m", "gcs.cli", "gains", "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert set(doc) == {"schema", "feasible", "theorem", "solver", "solve_s", "min_lmi_margin", "lambda_min_Q", "disk",
                        "max_pole_distance", "gains", "vertex_poles"}
    assert doc["schema"] == "tandem.gains.v1" and doc["feasible"] is True and doc["theorem"] == 4
    assert len(doc["gains"]) == 8 and len(doc["gains"][0]) == 3 and len(doc["gains"][0][0]) == 6
    q, r = doc["disk"]["q"], doc["disk"]["r"]
    for poles in doc["vertex_poles"]:
        assert len(poles) == 6
        assert all(abs(complex(re, im) + q) < r for re, im in poles)
    assert doc["max_pole_distance"] < r and doc["min_lmi_margin"] > 0 and doc["lambda_min_Q"] >= 1.0 - 1e-6


def test_cli_gains_infeasible_exits_1(tmp_path):
    from gcs.config import DEFAULT_CONFIG_PATH

    cfg = tmp_path / "c.toml"
    text = DEFAULT_CONFIG_PATH.read_text().replace("disk_q = 25.0", "disk_q = 1000.0").replace("disk_r = 14.0", "disk_r = 1.0")
    cfg.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "gcs.cli", "gains", "--json", "--config", str(cfg)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    doc = json.loads(proc.stdout)
    assert doc["feasible"] is False and "Theorem 4" in doc["condition"]


@needs_pure_python("patches MocapModel.frame")
def test_mocap_loss_of_the_uav_in_flight_hands_it_to_its_autopilot_which_lands():
    """Occlude the UAV for good mid-mission: the GCS fails safe, stops streaming and asks
    the autopilot to land; the simulated autopilot descends level and lands."""
    import vehicles_sim.models.mocap as mocap_mod

    cfg = load_config()
    original = mocap_mod.MocapModel.frame

    def occluding(self, t_s, bodies):
        # A fault we cannot cause otherwise in one process: the UAV's markers vanish 15 s in.
        if t_s > 15.0:
            bodies = {k: v for k, v in bodies.items() if k != "uav1"}
        return original(self, t_s, bodies)

    mocap_mod.MocapModel.frame = occluding
    try:
        res = simulate(cfg)
    finally:
        mocap_mod.MocapModel.frame = original
    assert not res.completed
    assert [f["kind"] for f in res.metrics["failsafes"]] == ["mocap_lost"]
    phases = [e["to"] for e in res.events if e["kind"] == "phase"]
    assert phases[-2:] == ["landing", "aborted"]
