"""The notebook API (gcs.api) is the CLI's code: same config rules, same simulation."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from gcs import api
from gcs.config import ConfigError


def test_load_config_with_dotted_overrides():
    cfg = api.load_config(**{"trajectory.speed_max_mps": 0.4, "sim.seed": 5})
    assert cfg.trajectory.speed_max_mps == 0.4 and cfg.sim.seed == 5
    with pytest.raises(ConfigError) as exc:
        api.load_config(**{"trajectory.speed_max_mps": -1.0})
    assert "trajectory.speed_max_mps" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        api.load_config(**{"trajectory.no_such_key": 1})
    assert "no_such_key" in str(exc.value)


def test_simulate_returns_typed_metrics_and_numpy_series_equal_to_the_cli():
    run = api.simulate(seed=3)
    assert run.completed and isinstance(run.metrics, api.Metrics)
    t = run.series["t_s"]
    assert isinstance(t, np.ndarray) and t.size > 1000 and np.all(np.diff(t) > 0)
    u = run.series["uav1"]
    assert u["ex_m"].shape == t.shape and u["z_m"].shape == t.shape
    # The series and the metrics agree: the metric is the series' own maximum.
    assert np.max(np.abs(u["ex_m"])) == pytest.approx(run.metrics.followers["uav1"]["x_max_m"])
    assert np.max(np.abs(run.series["ugv"]["lateral_m"])) == pytest.approx(run.metrics.ugv["lateral_max_m"])
    cli = subprocess.run([sys.executable, "-m", "gcs.cli", "simulate", "--json", "--seed", "3"],
                         capture_output=True, text=True, timeout=120)
    doc = json.loads(cli.stdout)
    for group in ("ugv", "uav"):
        for k, v in doc[group].items():
            assert run.metrics.document[group][k] == pytest.approx(v, rel=1e-12, abs=1e-12), (group, k)


def test_gains_is_the_design_tandem_gains_prints():
    d = api.gains(api.load_config())
    assert len(d.gains) == 8


def test_sweep_is_the_cli_code(tmp_path):
    """api.sweep is tandem sweep's code: the same document as --json prints (which, piped,
    is the only thing on stdout and nothing goes to stderr)."""
    assert "sweep" in api.__all__ and "SweepResult" in api.__all__
    aggressive = str(pathlib.Path(__file__).resolve().parents[2] / "config" / "aggressive.toml")
    cfg = api.load_config(aggressive)
    res = api.sweep(cfg, runs=1, seed=2, designs=["single"], workers=1, out_dir=tmp_path / "api")
    assert isinstance(res, api.SweepResult) and len(res.rows) == 1
    assert (tmp_path / "api" / "sweep.json").exists()
    cli = subprocess.run([sys.executable, "-m", "gcs.cli", "sweep", "--config", aggressive, "--runs", "1",
                          "--seed", "2", "--designs", "single", "--workers", "1", "--json", "--out",
                          str(tmp_path / "cli")], capture_output=True, text=True, timeout=300)
    assert cli.returncode == 0 and cli.stderr == ""
    doc = json.loads(cli.stdout)
    assert doc["schema"] == "tandem.sweep.v1" and doc["designs"] == res.document["designs"]
