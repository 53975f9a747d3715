"""``extends = "default.toml"``: a scenario file holds only what differs from its base."""

from __future__ import annotations

import pathlib

import pytest

from gcs.config import ConfigError, load_config

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_aggressive_is_default_plus_its_differences():
    base, agg = load_config(), load_config(ROOT / "config" / "aggressive.toml")
    assert agg.trajectory.speed_max_mps == 0.7 and agg.uav.position.kp_xy_per_s2 == 12.0
    assert agg.uav.attitude.rate_bounds_radps == (2.2, 2.2, 2.0)
    # Not in aggressive.toml: from the base, key by key inside a table.
    assert agg.uav.attitude.disk_q == base.uav.attitude.disk_q and agg.mavlink == base.mavlink
    assert agg.uav.position.tilt_max_rad == base.uav.position.tilt_max_rad
    # An array of tables merges element by element: uav1's other keys are the base's.
    (f,), (b,) = agg.team.followers, base.team.followers
    assert f.mode == "offset" and f.offset_m == (-0.3, 0.35)
    assert (f.name, f.sysid, f.mavlink, f.height_m) == (b.name, b.sysid, b.mavlink, b.height_m)


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_extends_errors_name_the_file_and_key(tmp_path):
    default = (ROOT / "config" / "default.toml").read_text()
    _write(tmp_path, "default.toml", default)
    bad = _write(tmp_path, "bad.toml", 'extends = "default.toml"\n[trajectory]\nspeed_max_mps = -1.0\n')
    with pytest.raises(ConfigError) as exc:
        load_config(bad)
    assert exc.value.key == "trajectory.speed_max_mps" and exc.value.path == str(bad)
    missing = _write(tmp_path, "missing.toml", 'extends = "nope.toml"\n')
    with pytest.raises(ConfigError) as exc:
        load_config(missing)
    assert "nope.toml" in exc.value.path and "not found" in exc.value.reason
    _write(tmp_path, "mid.toml", 'extends = "default.toml"\n')
    chain = _write(tmp_path, "chain.toml", 'extends = "mid.toml"\n')
    with pytest.raises(ConfigError) as exc:
        load_config(chain)
    assert exc.value.key == "extends"
    wrong = _write(tmp_path, "wrong.toml", "extends = 3\n")
    with pytest.raises(ConfigError) as exc:
        load_config(wrong)
    assert exc.value.key == "extends"


def test_extends_with_overrides_applies_the_overrides_last(tmp_path):
    cfg = load_config(ROOT / "config" / "aggressive.toml", overrides={"trajectory": {"speed_max_mps": 0.5}})
    assert cfg.trajectory.speed_max_mps == 0.5 and cfg.uav.position.kp_xy_per_s2 == 12.0
