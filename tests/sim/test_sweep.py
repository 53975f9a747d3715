"""tandem sweep: draws fixed by (seed, index), the same sweep.json metrics on 1 or 2
local workers (and on a Dask LocalCluster), its files, the CLI's contract."""

from __future__ import annotations

import csv
import json
import os
import pathlib
import pty
import subprocess
import sys

import pytest

from gcs.config import load_config
from gcs.processes import sweep as sw
from vehicles_sim.inprocess import simulate

ROOT = pathlib.Path(__file__).resolve().parents[2]
AGGRESSIVE = ROOT / "config" / "aggressive.toml"
# Two draws of the aggressive scenario, both designs: 4 simulations per sweep.
RUNS = 2


@pytest.fixture(scope="module")
def cfg():
    return load_config(AGGRESSIVE)


@pytest.fixture(scope="module")
def one_worker(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep1")
    return sw.sweep(cfg, simulate=simulate, runs=RUNS, seed=7, workers=1, out_dir=out)


def _without_timing(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if k not in ("wall_s", "runs_per_min", "workers")}


def test_draws_depend_on_the_seed_and_index_alone():
    vary = sw.parse_vary(None)
    five = sw.plan(5, seed=3, vary=vary, designs=("fuzzy", "single"))
    three = sw.plan(3, seed=3, vary=vary, designs=("single",))
    assert [(s.seed, s.values) for s in five if s.design == "single"][:3] == [(s.seed, s.values) for s in three]
    # Both designs fly the same draw (a paired comparison).
    assert [s.values for s in five if s.design == "fuzzy"] == [s.values for s in five if s.design == "single"]
    other = sw.plan(3, seed=4, vary=vary, designs=("single",))
    assert [s.values for s in other] != [s.values for s in three]
    for s in five:
        for key, value in s.values:
            lo, hi = vary[key]
            assert lo <= value <= hi


def test_run_config_varies_the_plant_not_the_design(cfg):
    spec = sw.RunSpec(0, "single", 5, (("mass", 1.2), ("inertia", 0.8), ("wind", 0.5), ("latency_s", 0.02)))
    c = sw.run_config(cfg, spec)
    assert c.sim.plant_mass_scale == 1.2 and c.sim.plant_inertia_scale == 0.8
    assert c.uav.airframe == cfg.uav.airframe  # the GCS and the design keep the nominal airframe
    assert c.wind.mean_mps == tuple(0.5 * v for v in cfg.wind.mean_mps)
    assert c.wind.gust_std_mps == tuple(0.5 * v for v in cfg.wind.gust_std_mps)
    assert c.mocap.latency_s == 0.02 and c.uav.attitude.design == "single"


@pytest.mark.parametrize(("text", "needle"), [
    ("mass=0.8", "KEY=LO:HI"), ("gravity=0:1", "unknown key"), ("mass=1.2:0.8", "LO <= HI"),
    ("mass=0.1:1", "0.5 <="), ("wind=a:b", "numbers"), ("wind=0:1,wind=0:2", "twice"),
])
def test_bad_vary_is_named(text, needle):
    with pytest.raises(ValueError) as exc:
        sw.parse_vary(text)
    assert needle in str(exc.value) and text.split(",")[-1] in str(exc.value)


def test_one_worker_sweep_writes_its_document_table_and_figure(one_worker):
    doc, out = one_worker.document, one_worker.out_dir
    assert doc["schema"] == "tandem.sweep.v1" and doc["runs"] == RUNS and doc["seed"] == 7 and doc["workers"] == 1
    assert set(doc["designs"]) == {"fuzzy", "single"}
    for d in doc["designs"].values():
        assert 0.0 <= d["success_rate"] <= 1.0
        x = d["metrics"]["uav.x_max_m"]
        assert 0.0 < x["p50"] <= x["p95"] <= x["max"] < 0.5
    assert doc["wall_s"] > 0 and doc["runs_per_min"] > 0
    assert json.loads((out / "sweep.json").read_text()) == json.loads(json.dumps(doc))
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * RUNS and {r["design"] for r in rows} == {"fuzzy", "single"}
    # success is the paper's error bounds on a completed run, row by row.
    for r in one_worker.rows:
        ok = r["completed"] and all(r[k] <= b for k, b in sw.SUCCESS_BOUNDS.items())
        assert r["success"] == ok
    assert (out / "sweep.png").stat().st_size > 10_000


def test_two_workers_give_the_same_sweep(cfg, one_worker):
    two = sw.sweep(cfg, simulate=simulate, runs=RUNS, seed=7, workers=2, figure=False)
    assert two.document["workers"] == 2
    assert _without_timing(two.document) == _without_timing(one_worker.document)
    assert two.rows == one_worker.rows


def test_dask_local_cluster_gives_the_same_sweep(cfg, one_worker):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] (the cluster extra) not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        res = sw.sweep(cfg, simulate=simulate, runs=RUNS, seed=7, dask=cluster.scheduler_address, figure=False)
    assert res.document["workers"] == 2
    assert _without_timing(res.document) == _without_timing(one_worker.document)


def _tandem_sweep(args: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "sweep", *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT, **kw)


def test_cli_bad_vary_is_exit_2_before_any_run(tmp_path):
    p = _tandem_sweep(["--runs", "1", "--vary", "mass=0.8:9", "--out", str(tmp_path / "s")])
    assert p.returncode == 2 and "mass=0.8:9" in p.stderr and not (tmp_path / "s").exists()


def test_cli_progress_bar_only_on_a_terminal(tmp_path):
    """On a TTY stderr the bar is drawn; the --json stdout is the document alone."""
    master, slave = pty.openpty()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "gcs.cli", "sweep", "--config", str(AGGRESSIVE), "--runs", "1",
             "--designs", "single", "--workers", "1", "--out", str(tmp_path / "tty")],
            stdout=subprocess.PIPE, stderr=slave, text=True, timeout=300, cwd=ROOT)
        os.close(slave)
        slave = -1
        tty = b""
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            tty += chunk
    finally:
        if slave != -1:
            os.close(slave)
        os.close(master)
    assert p.returncode == 0, p.stdout
    assert b"sweep [" in tty and b"100 %" in tty
    assert "success_rate" in p.stdout and "runs/min" in p.stdout
