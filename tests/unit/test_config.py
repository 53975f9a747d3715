"""Config loading: the default loads; every kind of bad file names file, key and reason."""

import pathlib
import subprocess
import sys

import pytest

from gcs.config import DEFAULT_CONFIG_PATH, ConfigError, config_to_dict, load_config


def test_default_loads_frozen():
    cfg = load_config()
    assert cfg.ugv.wheelbase_m == pytest.approx(0.256)
    assert cfg.trajectory.waypoints_m[0] == (-2.0, -0.2)
    assert cfg.trajectory.waypoints_m[-1] == (0.5, 1.6)
    assert len(cfg.team.followers) == 1
    with pytest.raises(AttributeError):
        cfg.ugv.wheelbase_m = 1.0  # type: ignore[misc]


def _write(tmp_path: pathlib.Path, text: str) -> pathlib.Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


def _replace(old: str, new: str) -> str:
    text = DEFAULT_CONFIG_PATH.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    ("old", "new", "key", "reason"),
    [
        ("wheelbase_m = 0.256", "wheelbase_m = -0.256", "ugv.wheelbase_m", "> 0"),
        ("wheelbase_m = 0.256", "wheelbase_m = \"long\"", "ugv.wheelbase_m", "got `str`"),
        ("wheelbase_m = 0.256", "wheelbase_mm = 256.0", "ugv.wheelbase_mm", "unknown field"),
        ("gcs_hz = 100.0", "# gcs_hz removed", "rates.gcs_hz", "missing required field"),
        ("disk_q = 25.0", "disk_q = 10.0", "uav.attitude", "disk_q must exceed disk_r"),
        ("gcs_hz = 100.0", "gcs_hz = 120.0", "rates", "whole multiple of gcs_hz"),
        ("mode = \"eq5\"", "mode = \"ahead\"", "team.followers[0].mode", "Invalid enum value"),
        ("dropout_probability = 0.01", "dropout_probability = 1.5", "mocap.dropout_probability", "<= 1"),
    ],
)
def test_bad_values_name_file_key_reason(tmp_path, old, new, key, reason):
    p = _write(tmp_path, _replace(old, new))
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    err = ei.value
    assert err.path == str(p)
    assert err.key == key
    assert reason in err.reason
    assert str(p) in str(err) and key in str(err)


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.toml")
    p = _write(tmp_path, "[rates\ngcs_hz = 1")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(p)


def test_overrides_merge_and_validate():
    cfg = load_config(overrides={"sim": {"seed": 7}, "uav": {"position": {"kp_xy_per_s2": 3.0}}})
    assert cfg.sim.seed == 7
    assert cfg.uav.position.kp_xy_per_s2 == 3.0
    assert cfg.uav.position.kd_xy_per_s == load_config().uav.position.kd_xy_per_s
    with pytest.raises(ConfigError) as ei:
        load_config(overrides={"team": {"followers": []}})
    assert ei.value.key == "team"


def test_round_trip_dict():
    d = config_to_dict(load_config())
    assert d["ugv"]["pursuit"]["lookahead_min_m"] == pytest.approx(0.15)


def test_cli_exits_2_with_one_message(tmp_path):
    p = _write(tmp_path, _replace("wheelbase_m = 0.256", "wheelbase_m = 0.0"))
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "simulate", "--config", str(p), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert str(p) in lines[0] and "ugv.wheelbase_m" in lines[0]


@pytest.mark.parametrize(
    ("waypoints", "key", "reason"),
    [
        ("[[-2.0, -0.2], [-2.0, -0.2]]", "trajectory.waypoints_m[1]", "repeats waypoints_m[0]"),
        ("[[-2.0, -0.2], [-1.0, 0.0], [0.0, 1.0], [0.0, 1.0]]", "trajectory.waypoints_m[3]", "repeats"),
        ("[[-2.0, -0.2], [-1.0, 0.0], [-1.0, 0.0005]]", "trajectory.waypoints_m[2]", "closer than 1 mm"),
        ("[[-2.0, -0.2], [nan, 0.0]]", "trajectory.waypoints_m[1]", "not finite"),
        ("[[-2.0, -0.2], [1.0, 0.0], [inf, 0.0]]", "trajectory.waypoints_m[2]", "not finite"),
        ("[[-2.0, -0.2], [1.0, -inf]]", "trajectory.waypoints_m[1]", "not finite"),
        ("[[-2.0, -0.2]]", "trajectory", "at least 2 points"),
    ],
)
def test_bad_waypoints_are_a_config_error_naming_the_point(tmp_path, waypoints, key, reason):
    # These used to pass validation and crash the UGV child when it built its path.
    old = "waypoints_m = [[-2.0, -0.2], [-1.3, -0.15], [-0.6, 0.25], [-0.1, 0.9], [0.5, 1.6]]"
    p = _write(tmp_path, _replace(old, f"waypoints_m = {waypoints}"))
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert ei.value.path == str(p)
    assert ei.value.key == key
    assert reason in ei.value.reason


def test_bad_waypoints_exit_2_from_a_node(tmp_path):
    import subprocess
    import sys

    old = "waypoints_m = [[-2.0, -0.2], [-1.3, -0.15], [-0.6, 0.25], [-0.1, 0.9], [0.5, 1.6]]"
    p = _write(tmp_path, _replace(old, "waypoints_m = [[-2.0, -0.2], [-2.0, -0.2]]"))
    r = subprocess.run([sys.executable, "-m", "vehicles_sim", "ugv", "--config", str(p), "--duration", "0.1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "trajectory.waypoints_m[1]" in r.stderr and str(p) in r.stderr
