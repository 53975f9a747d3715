"""TANDEM_PURE=1 runs every compiled module from its .py, and the compiled build computes
the same simulation (the compiled half is skipped when the build is not there)."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

CHILD = r"""
import json, sys
from gcs import native
import vehicles_sim.uav, gcs.core.station, gcs.core.control.path
from gcs.config import load_config
from vehicles_sim.inprocess import simulate
res = simulate(load_config(None), seed=1)
m = {k: v for k, v in res.metrics.items() if k not in ("wall_time_s", "realtime_factor")}
print(json.dumps({"mode": native.mode(), "completed": res.completed, "metrics": m,
                  "files": [vehicles_sim.uav.__file__, gcs.core.station.__file__, gcs.core.control.path.__file__]}))
"""


def run_child(pure: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "TANDEM_PURE"}
    if pure:
        env["TANDEM_PURE"] = "1"
    proc = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def pure_run():
    return run_child(pure=True)


def test_tandem_pure_loads_every_compiled_module_from_its_py(pure_run):
    assert pure_run["mode"] == "pure: TANDEM_PURE"
    assert all(f.endswith(".py") for f in pure_run["files"]), pure_run["files"]
    assert pure_run["completed"]


def test_the_compiled_build_computes_the_same_simulation(pure_run):
    compiled = run_child(pure=False)
    if compiled["mode"] != "compiled":
        pytest.skip(f"no compiled build here ({compiled['mode']})")
    assert not any(f.endswith(".py") for f in compiled["files"]), compiled["files"]
    assert json.dumps(compiled["metrics"], sort_keys=True) == json.dumps(pure_run["metrics"], sort_keys=True)
