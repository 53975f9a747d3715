"""``tandem sweep``: Monte Carlo of the in-process simulation over plant mismatch, wind,
mocap latency and seeds, for each attitude design.

Each run ``i`` draws its parameters and its simulation seed from
``SeedSequence([sweep seed, i])`` alone, and every design flies the same draws (a paired
comparison), so the results depend on neither the number of workers nor the order in
which runs finish: 1 or K local workers (``concurrent.futures.ProcessPoolExecutor``) or a
Dask cluster (``--dask SCHEDULER``, the optional ``cluster`` extra) give the same
``sweep.json`` metrics. The LMI synthesis runs once per design per sweep, in the caller,
and the design travels to the workers with each task.

What is varied (``--vary KEY=LO:HI,...``, uniform draws):

- ``mass``, ``inertia``: the simulated plant's mass / inertia over the airframe's
  (``[sim] plant_mass_scale`` / ``plant_inertia_scale``); the GCS and the attitude design
  keep the nominal airframe, so this is the mismatch the design must absorb;
- ``wind``: a factor on ``[wind] mean_mps`` and ``gust_std_mps``;
- ``latency_s``: ``[mocap] latency_s``.

A run *succeeds* when it completed and its tracking errors are within the paper's bounds
(:data:`SUCCESS_BOUNDS`: the UGV's lateral/longitudinal and the UAV's x/y/z/yaw errors of
Figs. 9-11). The paper's roll/pitch figures are absolute attitudes of its gentle
manoeuvre, not errors, and are left out: the aggressive scenario exists to tilt further.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import json
import math
import multiprocessing
import os
import pathlib
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import msgspec
import numpy as np

from gcs.config import Config, config_from_dict, config_to_dict
from gcs.core.control.fuzzy import FuzzyDesign, design_for
from gcs.core.metrics import PAPER_BOUNDS

SCHEMA = "tandem.sweep.v1"
DESIGNS = ("fuzzy", "single")
DEFAULT_VARY: dict[str, tuple[float, float]] = {
    "mass": (0.8, 1.2),
    "inertia": (0.8, 1.2),
    "wind": (0.0, 1.0),
    "latency_s": (0.005, 0.03),
}
# What each key may span: the plant scales as [sim] accepts them, the rest physical.
_VARY_LIMITS: dict[str, tuple[float, float]] = {
    "mass": (0.5, 2.0),
    "inertia": (0.5, 2.0),
    "wind": (0.0, 5.0),
    "latency_s": (0.0, 0.2),
}
SUCCESS_BOUNDS: dict[str, float] = {
    f"{group}.{key}": bound for (group, key), bound in PAPER_BOUNDS.items()
    if key not in ("roll_max_deg", "pitch_max_deg")
}
"""``group.metric`` -> the paper's bound (Figs. 9-11) a successful run stays within."""
PERCENTILES = (("p50", 50.0), ("p95", 95.0))


def parse_vary(text: str | None) -> dict[str, tuple[float, float]]:
    """``mass=0.8:1.2,wind=0:1.0`` -> {key: (lo, hi)}; ``None``/"" gives
    :data:`DEFAULT_VARY`. Raises ValueError naming the item that is wrong."""
    if not text:
        return dict(DEFAULT_VARY)
    out: dict[str, tuple[float, float]] = {}
    for item in text.split(","):
        key, sep, span = item.strip().partition("=")
        lo_s, sep2, hi_s = span.partition(":")
        if not sep or not sep2:
            raise ValueError(f"--vary item {item.strip()!r}: expected KEY=LO:HI")
        if key not in _VARY_LIMITS:
            raise ValueError(f"--vary item {item.strip()!r}: unknown key {key!r} (one of {', '.join(_VARY_LIMITS)})")
        try:
            lo, hi = float(lo_s), float(hi_s)
        except ValueError:
            raise ValueError(f"--vary item {item.strip()!r}: LO and HI must be numbers") from None
        lim_lo, lim_hi = _VARY_LIMITS[key]
        if not (math.isfinite(lo) and math.isfinite(hi) and lim_lo <= lo <= hi <= lim_hi):
            raise ValueError(f"--vary item {item.strip()!r}: need {lim_lo:g} <= LO <= HI <= {lim_hi:g}")
        if key in out:
            raise ValueError(f"--vary item {item.strip()!r}: {key} given twice")
        out[key] = (lo, hi)
    return out


def parse_designs(text: str | None) -> tuple[str, ...]:
    names = tuple(d.strip() for d in (text or ",".join(DESIGNS)).split(",") if d.strip())
    bad = [d for d in names if d not in DESIGNS]
    if not names or bad or len(set(names)) != len(names):
        raise ValueError(f"--designs {text!r}: a comma list of distinct designs from {', '.join(DESIGNS)}")
    return names


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One simulation of the sweep: its draw (index, seed, values) and the design flown."""

    index: int
    design: str
    seed: int
    """The simulation's seed (drawn from the sweep seed and the index)."""
    values: tuple[tuple[str, float], ...]
    """(key, value) of every varied parameter, in the order of ``--vary``."""


def plan(n_runs: int, *, seed: int, vary: Mapping[str, tuple[float, float]],
         designs: Sequence[str]) -> list[RunSpec]:
    """The sweep's runs, design-major. Run ``i``'s draw depends on (seed, i) only."""
    draws = []
    for i in range(n_runs):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
        sim_seed = int(rng.integers(0, 2**31 - 1))
        draws.append((sim_seed, tuple((k, float(rng.uniform(lo, hi))) for k, (lo, hi) in vary.items())))
    return [RunSpec(i, d, s, v) for d in designs for i, (s, v) in enumerate(draws)]


def run_config(cfg: Config, spec: RunSpec) -> Config:
    """``cfg`` with the run's draw applied (the plant, wind and mocap; never the design's
    airframe) and ``[uav.attitude] design`` set to the run's design."""
    v = dict(spec.values)
    rep = msgspec.structs.replace
    sim = rep(cfg.sim, plant_mass_scale=v.get("mass", cfg.sim.plant_mass_scale),
              plant_inertia_scale=v.get("inertia", cfg.sim.plant_inertia_scale))
    w = v.get("wind", 1.0)
    wind = rep(cfg.wind, mean_mps=tuple(w * c for c in cfg.wind.mean_mps),
               gust_std_mps=tuple(w * c for c in cfg.wind.gust_std_mps))
    mocap = rep(cfg.mocap, latency_s=v.get("latency_s", cfg.mocap.latency_s))
    uav = rep(cfg.uav, attitude=rep(cfg.uav.attitude, design=spec.design))
    return rep(cfg, sim=sim, wind=wind, mocap=mocap, uav=uav)


def _flat_metrics(doc: Mapping[str, Any]) -> dict[str, float]:
    return {f"{g}.{k}": float(v) for g in ("ugv", "uav") for k, v in doc[g].items()}


def succeeded(completed: bool, metrics: Mapping[str, float]) -> bool:
    """Completed, and every :data:`SUCCESS_BOUNDS` error within its bound."""
    return bool(completed) and all(metrics[k] <= b for k, b in SUCCESS_BOUNDS.items())


def run_one(simulate: Callable, cfg_doc: dict, design: FuzzyDesign, spec: RunSpec) -> dict:
    """One run (a worker's task): the spec's config, simulated with the given design by
    ``simulate`` (:func:`vehicles_sim.inprocess.simulate`, passed in by the wiring that
    may import the simulator: the CLI and gcs.api). Returns a flat row: the draw,
    ``completed``, ``success``, the first failsafe and the ``ugv.*`` / ``uav.*`` metrics."""
    cfg = run_config(config_from_dict(cfg_doc), spec)
    res = simulate(cfg, seed=spec.seed, design=design)
    m = _flat_metrics(res.metrics)
    fs = res.metrics.get("failsafes") or []
    return {
        "design": spec.design, "index": spec.index, "seed": spec.seed, **dict(spec.values),
        "completed": bool(res.completed), "success": succeeded(res.completed, m),
        "failsafe": fs[0]["kind"] if fs else "", **m,
    }


def _run_task(task: tuple[Callable, dict, FuzzyDesign, RunSpec]) -> dict:
    return run_one(*task)


def summarize(rows: Sequence[Mapping[str, Any]], designs: Sequence[str]) -> dict:
    """Per design: the success rate and p50/p95/max of every metric over its runs."""
    out: dict[str, Any] = {}
    for d in designs:
        mine = sorted((r for r in rows if r["design"] == d), key=lambda r: r["index"])
        keys = [k for k in mine[0] if k.startswith(("ugv.", "uav."))] if mine else []
        metrics = {}
        for k in keys:
            a = np.array([r[k] for r in mine], dtype=float)
            metrics[k] = {**{n: float(np.percentile(a, q)) for n, q in PERCENTILES}, "max": float(a.max())}
        out[d] = {"success_rate": (sum(bool(r["success"]) for r in mine) / len(mine)) if mine else 0.0,
                  "metrics": metrics}
    return out


def _execute(tasks: list, *, workers: int, dask: str | None, on_done: Callable[[], None]) -> tuple[list[dict], int]:
    """Every task's row (in completion order) and how many workers ran them."""
    if dask:
        try:
            from dask.distributed import Client, as_completed
        except ImportError:
            raise RuntimeError("--dask needs dask.distributed: pip install 'tandem[cluster]'") from None
        with Client(dask) as client:
            n_workers = len(client.scheduler_info().get("workers", {}))
            # The scheduler places the tasks; the rows are put back in order afterwards.
            futures = client.map(_run_task, tasks, pure=False)
            rows = []
            for fut in as_completed(futures):
                rows.append(fut.result())
                on_done()
            return rows, n_workers
    if workers <= 1:
        rows = []
        for t in tasks:
            rows.append(_run_task(t))
            on_done()
        return rows, 1
    rows = []
    # fork (Linux's default): "spawn" would re-import the caller's __main__ in every
    # worker, which breaks a plain script or notebook cell that calls sweep() unguarded;
    # the parent here runs no threads of its own (no Zenoh, no viewer).
    ctx = multiprocessing.get_context("fork")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        for fut in cf.as_completed([pool.submit(_run_task, t) for t in tasks]):
            rows.append(fut.result())
            on_done()
    return rows, workers


@dataclasses.dataclass(frozen=True)
class SweepResult:
    document: dict
    """The ``tandem.sweep.v1`` object (``sweep.json``)."""
    rows: list[dict]
    """One row per run, design-major then by index (``results.csv``)."""
    out_dir: pathlib.Path | None


def sweep(
    cfg: Config,
    *,
    simulate: Callable,
    runs: int = 20,
    seed: int | None = None,
    vary: Mapping[str, tuple[float, float]] | str | None = None,
    designs: Sequence[str] | str | None = None,
    workers: int | None = None,
    dask: str | None = None,
    out_dir: str | pathlib.Path | None = None,
    progress: Callable[[float, float, str], None] | None = None,
    figure: bool = True,
) -> SweepResult:
    """Run the sweep (``tandem sweep``) with ``simulate`` (the in-process simulation,
    a module-level function so it reaches the workers by name); with ``out_dir`` write ``sweep.json``,
    ``results.csv`` and ``sweep.png`` there. ``seed`` defaults to ``cfg.sim.seed``,
    ``workers`` to the local cores. ``progress(done, total, note)`` is called as runs end.
    Raises ValueError for a bad ``vary`` / ``designs`` / ``runs`` and
    :class:`~gcs.core.control.fuzzy.InfeasibleDesign` when a design has no gains."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    vary = parse_vary(vary) if vary is None or isinstance(vary, str) else dict(vary)
    designs = parse_designs(designs) if designs is None or isinstance(designs, str) else parse_designs(",".join(designs))
    seed = cfg.sim.seed if seed is None else int(seed)
    workers = max(1, int(workers if workers is not None else (os.cpu_count() or 1)))
    t0 = time.perf_counter()
    # One synthesis per design for the whole sweep (the nominal airframe: the GCS designs
    # for what it believes it flies).
    synth = {}
    for d in designs:
        cfg_d = msgspec.structs.replace(
            cfg, uav=msgspec.structs.replace(cfg.uav, attitude=msgspec.structs.replace(cfg.uav.attitude, design=d)))
        synth[d] = design_for(cfg_d)
    cfg_doc = config_to_dict(cfg)
    specs = plan(runs, seed=seed, vary=vary, designs=designs)
    tasks = [(simulate, cfg_doc, synth[s.design], s) for s in specs]
    done = [0]

    def on_done() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], len(tasks), f"{done[0]}/{len(tasks)}")

    rows, n_workers = _execute(tasks, workers=workers, dask=dask, on_done=on_done)
    order = {d: i for i, d in enumerate(designs)}
    rows.sort(key=lambda r: (order[r["design"]], r["index"]))
    wall_s = time.perf_counter() - t0
    doc = {
        "schema": SCHEMA,
        "runs": runs,
        "seed": seed,
        "designs": summarize(rows, designs),
        "wall_s": wall_s,
        "runs_per_min": len(rows) / wall_s * 60.0 if wall_s > 0 else 0.0,
        "workers": n_workers,
        "vary": {k: [lo, hi] for k, (lo, hi) in vary.items()},
        "success_bounds": dict(SUCCESS_BOUNDS),
    }
    out = None
    if out_dir is not None:
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.json").write_text(json.dumps(doc, indent=2) + "\n")
        write_table(rows, out / "results.csv")
        if figure:
            from gcs.adapters.sweep_report import render_sweep

            render_sweep(doc, rows, out / "sweep.png")
    return SweepResult(doc, rows, out)


def write_table(rows: Sequence[Mapping[str, Any]], path: pathlib.Path) -> pathlib.Path:
    """One CSV row per run (the columns of the first row)."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["design"])
        w.writeheader()
        w.writerows(rows)
    return path


def summary_table(doc: Mapping[str, Any]) -> str:
    """The sweep's figures per design, with the paper's bounds, for the terminal."""
    designs = list(doc["designs"])
    keys = ["success_rate", *SUCCESS_BOUNDS, "uav.xy_rms_m", "uav.roll_max_deg", "uav.pitch_max_deg"]
    head = f"{'p50 / p95 / max':<24}" + "".join(f"{d:>26}" for d in designs) + f"{'bound':>9}"
    lines = [head]
    for k in keys:
        cells = []
        for d in designs:
            if k == "success_rate":
                cells.append(f"{100 * doc['designs'][d]['success_rate']:.1f} %")
            else:
                s = doc["designs"][d]["metrics"].get(k)
                cells.append("-" if s is None else f"{s['p50']:.4f} {s['p95']:.4f} {s['max']:.4f}")
        b = SUCCESS_BOUNDS.get(k)
        lines.append(f"{k:<24}" + "".join(f"{c:>26}" for c in cells) + (f"{b:>9g}" if b else ""))
    lines.append(f"{doc['runs']} runs x {len(designs)} designs, seed {doc['seed']}, {doc['workers']} workers: "
                 f"{doc['wall_s']:.1f} s, {doc['runs_per_min']:.1f} runs/min")
    return "\n".join(lines)


def cmd_sweep(args, *, simulate: Callable) -> int:
    """``tandem sweep``: 0 when the sweep ran (whatever its runs did: they are its
    result), 1 when a design is infeasible, 2 for bad arguments or config."""
    from gcs.core.control.fuzzy import InfeasibleDesign
    from gcs.processes.runtime import ProgressBar, load_config_or_exit

    cfg = load_config_or_exit(args.config, prog="tandem sweep")
    try:
        vary, designs = parse_vary(args.vary), parse_designs(args.designs)
    except ValueError as exc:
        print(f"tandem sweep: {exc}", file=sys.stderr)
        return 2
    if args.runs < 1 or (args.workers is not None and args.workers < 1):
        print("tandem sweep: --runs and --workers must be >= 1", file=sys.stderr)
        return 2
    out = args.out or pathlib.Path("runs") / time.strftime("sweep-%Y%m%d-%H%M%S")
    bar = ProgressBar("sweep") if not args.json and sys.stderr.isatty() else None
    try:
        res = sweep(cfg, simulate=simulate, runs=args.runs, seed=args.seed, vary=vary, designs=designs, workers=args.workers,
                    dask=args.dask, out_dir=out, progress=bar)
    except InfeasibleDesign as exc:
        print(f"tandem sweep: infeasible design: {exc}", file=sys.stderr)
        return 1
    except RuntimeError as exc:
        print(f"tandem sweep: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.done()
    if args.json:
        print(json.dumps(res.document))
    else:
        print(summary_table(res.document))
        print(f"sweep folder: {out} (sweep.json, results.csv, sweep.png)")
    return 0
