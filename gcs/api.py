"""tandem for notebooks and scripts: the same code the CLI calls, in a few names.

>>> from gcs.api import load_config, simulate, gains, sweep
>>> cfg = load_config(**{"trajectory.speed_max_mps": 0.4})
>>> run = simulate(cfg, seed=3)
>>> run.metrics.uav["x_max_m"], run.completed
>>> run.series["uav1"]["ex_m"].max()  # numpy arrays, one value per GCS cycle
>>> sw = sweep(load_config("config/aggressive.toml"), runs=20, workers=2)
>>> sw.document["designs"]["single"]["success_rate"]  # tandem.sweep.v1

``load_config`` takes dotted keys as overrides (validated exactly as the file is: a bad
one raises :class:`gcs.config.ConfigError` naming the key); ``simulate`` runs
``tandem simulate`` in process and returns the typed metrics and the cooperative
phase's time series as numpy arrays; ``gains`` is ``tandem gains``'s design; ``sweep``
is ``tandem sweep``'s Monte Carlo (the ``tandem.sweep.v1`` document and one row per run).
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.config import Config, ConfigError
from gcs.config import load_config as _load_config
from gcs.core.control.fuzzy import FuzzyDesign, InfeasibleDesign, design_for
from gcs.processes.sweep import SweepResult

__all__ = ["Config", "ConfigError", "FuzzyDesign", "InfeasibleDesign", "Metrics", "SimulationRun", "SweepResult",
           "gains", "load_config", "simulate", "sweep"]


def _nest(dotted: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in dotted.items():
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError("<overrides>", key, "a value and a table at once")
        node[parts[-1]] = value
    return out


def load_config(path: str | pathlib.Path | None = None, **overrides: Any) -> Config:
    """The config of ``path`` (default: config/default.toml) with ``overrides`` given as
    dotted keys, e.g. ``load_config(**{"trajectory.speed_max_mps": 0.5})``."""
    return _load_config(path, overrides=_nest(overrides) if overrides else None)


@dataclass(frozen=True)
class Metrics:
    """The ``tandem.metrics.v1`` object, typed (docs/run_folder.md has every field)."""

    completed: bool
    source: str
    sim_time_s: float
    wall_time_s: float
    realtime_factor: float
    ugv: dict[str, float]
    uav: dict[str, float]
    followers: dict[str, dict[str, float]]
    failsafes: list[dict]
    document: dict = field(repr=False)
    """The object as metrics.json holds it."""

    @classmethod
    def from_document(cls, doc: dict) -> Metrics:
        return cls(
            completed=bool(doc["completed"]),
            source=doc["source"],
            sim_time_s=float(doc["sim_time_s"]),
            wall_time_s=float(doc["wall_time_s"]),
            realtime_factor=float(doc["realtime_factor"]),
            ugv=dict(doc["ugv"]),
            uav=dict(doc["uav"]),
            followers={k: dict(v) for k, v in doc.get("followers", {}).items()},
            failsafes=list(doc["failsafes"]),
            document=doc,
        )


@dataclass(frozen=True)
class SimulationRun:
    metrics: Metrics
    series: dict[str, dict[str, np.ndarray]]
    """``series["t_s"]``, ``series["ugv"]`` (x_m, y_m, yaw_rad, lateral_m, longitudinal_m)
    and one entry per UAV (x_m, y_m, z_m, ex_m, ey_m, ez_m, eyaw_rad, roll_rad,
    pitch_rad, yaw_rad): one value per GCS cycle of the cooperative phase."""
    events: list[dict]

    @property
    def completed(self) -> bool:
        return self.metrics.completed


def _series(acc) -> dict[str, Any]:
    s = acc.series
    a = np.asarray
    xy = a(s.ugv_xy, dtype=float).reshape(-1, 2)
    out: dict[str, Any] = {
        "t_s": a(s.t_s, dtype=float),
        "ugv": {
            "x_m": xy[:, 0],
            "y_m": xy[:, 1],
            "yaw_rad": a(s.ugv_yaw_rad, dtype=float),
            "lateral_m": a(s.ugv_lateral_m, dtype=float),
            "longitudinal_m": a(s.ugv_longitudinal_m, dtype=float),
        },
    }
    for name, u in s.uav.items():
        xyz = a(u["xyz"], dtype=float).reshape(-1, 3)
        out[name] = {
            "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2],
            "ex_m": a(u["ex"], dtype=float), "ey_m": a(u["ey"], dtype=float), "ez_m": a(u["ez"], dtype=float),
            "eyaw_rad": a(u["eyaw"], dtype=float), "roll_rad": a(u["roll"], dtype=float),
            "pitch_rad": a(u["pitch"], dtype=float), "yaw_rad": a(u["yaw"], dtype=float),
        }
    return out


def simulate(
    cfg: Config | None = None, *, seed: int | None = None, out_dir: str | pathlib.Path | None = None
) -> SimulationRun:
    """``tandem simulate``: the scenario in one process on the simulated clock,
    deterministic for a seed (``cfg.sim.seed`` when None)."""
    from vehicles_sim.inprocess import simulate as _simulate

    res = _simulate(cfg or load_config(), seed=seed, out_dir=out_dir)
    return SimulationRun(Metrics.from_document(res.metrics), _series(res.accumulator), res.events)


def gains(cfg: Config | None = None) -> FuzzyDesign:
    """``tandem gains``: the LMI design of the fuzzy attitude gains (Theorems 2-4, eq.
    17-20) for ``cfg``'s airframe; raises :class:`InfeasibleDesign` when there is none."""
    return design_for(cfg or load_config())


def sweep(
    cfg: Config | None = None,
    *,
    runs: int = 20,
    seed: int | None = None,
    vary: dict[str, tuple[float, float]] | str | None = None,
    designs: list[str] | str | None = None,
    workers: int | None = None,
    dask: str | None = None,
    out_dir: str | pathlib.Path | None = None,
) -> SweepResult:
    """``tandem sweep``: ``runs`` draws of plant mass/inertia, wind and mocap latency
    (``vary``: ``{"mass": (0.8, 1.2), ...}`` or the CLI's ``"mass=0.8:1.2,..."``; default
    all four), each flown by every design (default ``["fuzzy", "single"]``), on
    ``workers`` local processes (default: the cores) or a Dask scheduler. Deterministic
    for a seed (``cfg.sim.seed`` when None) whatever the workers. ``.document`` is the
    ``tandem.sweep.v1`` object, ``.rows`` one dict per run; with ``out_dir`` also
    ``sweep.json``, ``results.csv`` and ``sweep.png`` there."""
    from gcs.processes.sweep import sweep as _sweep
    from vehicles_sim.inprocess import simulate as _simulate

    return _sweep(cfg or load_config(), simulate=_simulate, runs=runs, seed=seed, vary=vary, designs=designs, workers=workers,
                  dask=dask, out_dir=out_dir)
