"""``tandem bench``: the figures a user compares, measured the same way every time.

Medians and 99th percentiles over many samples (the machine is shared and noisy);
each figure is printed beside its target. Figures that need the distributed stack
(mocap-to-setpoint latency, CPU of the stack) run ``tandem run`` for real.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

from gcs.config import Config, config_to_dict, load_config
from gcs import native
from gcs.processes.runtime import PM_QOS_DEFAULT_US

SCHEMA = "tandem.bench.v1"

TARGETS = {
    "gcs_cycle_us.p99": ("<=", 1000.0),
    "mocap_to_setpoint_ms.p50": ("<=", 0.7),
    "mocap_to_setpoint_ms.p99": ("<=", 2.5),
    "simulate_realtime_factor": (">=", 50.0),
    "lmi_synthesis_s.cold": ("<=", 0.5),
    "stack_cpu_percent.no_viewer": ("<=", 60.0),
    "gcs_loop_us.mcap_p99_ratio": ("<=", 1.10),
}


def machine() -> str:
    cpu = platform.processor() or "unknown cpu"
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()} {platform.release()}"


def team_overrides(cfg: Config, n: int) -> dict:
    """A team of ``n`` UAV followers: the default's first follower, then offset-mode
    followers on a ring behind the leader at staggered heights."""
    base = config_to_dict(cfg)["team"]["followers"][0]
    followers = [dict(base)]
    for i in range(1, n):
        ang = math.pi * (0.5 + i / n)  # around the back half of the leader
        off = (0.8 * math.cos(ang) - 0.3, 0.8 * math.sin(ang))
        sx, sy = cfg.ugv.start_m
        followers.append(
            {
                **base,
                "name": f"uav{i + 1}",
                "sysid": base["sysid"] + i,
                "mavlink": f"udp:127.0.0.1:{14580 + i}",
                "mode": "offset",
                "offset_m": [off[0], off[1]],
                "height_m": 1.0 + 0.3 * (i % 3),
                "start_m": [sx + off[0], sy + off[1]],
            }
        )
    return {"team": {"followers": followers}}


def _pct(values, q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q))


def bench_simulate(cfg: Config, *, runs: int) -> tuple[float, list[int]]:
    """Median real-time factor of ``tandem simulate`` and the GCS cycle times."""
    from gcs.core.control.fuzzy import design_for
    from vehicles_sim.inprocess import simulate

    design_for(cfg)  # the synthesis is a one-off, measured on its own
    factors = []
    cycles: list[int] = []
    for i in range(runs):
        c: list[int] = []
        res = simulate(cfg, cycle_ns=c)
        if not res.completed:
            # A run that aborted early says nothing about speed (its real-time factor is
            # over a fraction of a second): a benchmark of it is an error, not a figure.
            raise RuntimeError(f"bench: the scenario did not complete: {res.metrics['failsafes'][:1]}")
        factors.append(res.metrics["realtime_factor"])
        if i == 0:
            cycles = c
        else:
            cycles.extend(c)
    return statistics.median(factors), cycles


def bench_lmi(config_path, *, runs: int) -> dict:
    """Cold: the first synthesis in a fresh process (cvxpy's compile included, its
    import not); warm: the next one in the same process."""
    code = (
        "import time, json, cvxpy\n"
        "from gcs.config import load_config\n"
        "from gcs.core.control.fuzzy import TSFuzzyModel, synthesize\n"
        f"cfg = load_config({json.dumps(str(config_path) if config_path else '')} or None)\n"
        "a = cfg.uav.attitude\n"
        "m = TSFuzzyModel.from_inertia(inertia_kgm2=tuple(cfg.uav.airframe.inertia_kgm2), rate_bounds_radps=a.rate_bounds_radps)\n"
        "out = []\n"
        "for _ in range(2):\n"
        "    t = time.perf_counter()\n"
        "    synthesize(m, theorem=a.theorem, disk_q=a.disk_q, disk_r=a.disk_r, gain_bound=a.gain_bound, margin=a.lmi_margin)\n"
        "    out.append(time.perf_counter() - t)\n"
        "print(json.dumps(out))\n"
    )
    cold, warm = [], []
    for _ in range(runs):
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
        c, w = json.loads(proc.stdout.strip().splitlines()[-1])
        cold.append(c)
        warm.append(w)
    return {"cold": statistics.median(cold), "warm": statistics.median(warm)}


def bench_scale(cfg_path, *, counts, runs: int) -> list[dict]:
    out = []
    base = load_config(cfg_path)
    for n in counts:
        cfg = load_config(cfg_path, overrides=team_overrides(base, n))
        rtf, cycles = bench_simulate(cfg, runs=runs)
        out.append({"followers": n, "gcs_cycle_us_p99": _pct(cycles, 99) / 1e3, "simulate_realtime_factor": rtf})
    return out


def run_bench(*, config_path=None, quick: bool = False, stack: bool = True) -> dict:
    cfg = load_config(config_path)
    runs = 1 if quick else 3
    rtf, cycles = bench_simulate(cfg, runs=runs)
    doc: dict = {
        "schema": SCHEMA,
        "machine": machine(),
        # What ran: the mypyc-compiled modules or pure Python, and why (gcs/native.py).
        "native": native.mode(),
        "gcs_cycle_us": {"p50": _pct(cycles, 50) / 1e3, "p99": _pct(cycles, 99) / 1e3},
        "mocap_to_setpoint_ms": {"p50": math.nan, "p99": math.nan},
        "simulate_realtime_factor": rtf,
        "lmi_synthesis_s": bench_lmi(config_path, runs=1 if quick else 5),
        "stack_cpu_percent": {"no_viewer": math.nan, "viewer": math.nan},
        "scale": bench_scale(config_path, counts=(1, 2, 4, 8), runs=1),
    }
    if stack:
        from gcs.processes.bench_stack import bench_stack

        doc.update(bench_stack(cfg, quick=quick))
    return doc


def _lookup(doc: dict, dotted: str):
    v = doc
    for part in dotted.split("."):
        v = v[part]
    return v


def format_report(doc: dict) -> str:
    lines = [f"machine: {doc['machine']}", f"native: {doc.get('native', '?')}", f"{'figure':<32}{'value':>12}  target"]
    rows = [
        ("gcs_cycle_us.p50", "us"),
        ("gcs_cycle_us.p99", "us"),
        ("mocap_to_setpoint_ms.p50", "ms"),
        ("mocap_to_setpoint_ms.p99", "ms"),
        ("simulate_realtime_factor", "x"),
        ("lmi_synthesis_s.cold", "s"),
        ("lmi_synthesis_s.warm", "s"),
        ("stack_cpu_percent.no_viewer", "%"),
        ("stack_cpu_percent.viewer", "%"),
    ]
    for key, unit in rows:
        v = _lookup(doc, key)
        tgt = TARGETS.get(key)
        ok = ""
        if tgt is not None and isinstance(v, float) and math.isfinite(v):
            op, bound = tgt
            ok = ("ok" if (v <= bound if op == "<=" else v >= bound) else "MISSED")
        t = f"{tgt[0]} {tgt[1]:g} {unit}  {ok}" if tgt else ""
        lines.append(f"{key:<32}{v:>12.3f}  {t}")
    if "gcs_loop_us" in doc:
        labels = {"no_viewer": "stack, no viewer", "no_viewer_mcap_off": "same, TANDEM_MCAP=0", "viewer": "stack, viewer"}
        for k, label in labels.items():
            if k not in doc["gcs_loop_us"]:
                continue
            d = doc["gcs_loop_us"][k]
            lines.append(f"{'gcs_loop_us (' + label + ')':<32}{d['p50']:>12.1f}  p50, p99 {d['p99']:.1f} us")
        r = doc["gcs_loop_us"].get("mcap_p99_ratio")
        if isinstance(r, float) and math.isfinite(r):
            op, bound = TARGETS["gcs_loop_us.mcap_p99_ratio"]
            lines.append(f"{'gcs_loop_us.mcap_p99_ratio':<32}{r:>12.3f}  {op} {bound:g} (p99 with run.mcap / without)  "
                         + ("ok" if r <= bound else "MISSED"))
        fl = doc["mocap_to_setpoint_ms"].get("floor")
        if fl:
            m = doc["mocap_to_setpoint_ms"]
            lines.append(f"{'  floor (bench_floor)':<32}{fl['p50']:>12.3f}  p50, p99 {fl['p99']:.3f} ms: the hops alone; "
                         f"first UAV over floor {m['over_floor_p50']:.2f}x p50, {m['over_floor_p99']:.2f}x p99")
        sched = doc.get("stack_scheduling")
        if sched:
            lines.append(f"{'  stack threads by policy':<32}  " + ", ".join(f"{k}: {n}" for k, n in sched.items()))
        lat = doc.get("host_cpu_latency_us")
        if lat is not None:  # None: not readable (root's only by default)
            said = "no request (the kernel's default)" if lat >= PM_QOS_DEFAULT_US else f"{lat} us"
            lines.append(f"{'  host CPU latency limit':<32}  {said} (PM QoS; [realtime] cpu_dma_latency_us, "
                         "held by the GCS)")
        by = doc["mocap_to_setpoint_ms"].get("by_vehicle", {})
        for k, d in by.items():
            lines.append(f"{'mocap_to_setpoint_ms ' + k:<32}{d['p50']:>12.3f}  p50, p99 {d['p99']:.3f} ms ({d['samples']} samples)")
        for k, d in doc["mocap_to_setpoint_ms"].get("stages", {}).items():
            lines.append(f"{'  stage ' + k:<32}{d['p50']:>12.3f}  p50, p99 {d['p99']:.3f} ms")
    lines.append("scale (followers: GCS cycle p99 us, simulate real-time factor):")
    for row in doc["scale"]:
        lines.append(f"  {row['followers']:>2}: {row['gcs_cycle_us_p99']:9.1f} us  {row['simulate_realtime_factor']:7.1f} x")
    return "\n".join(lines)


def cmd_bench(args) -> int:
    t0 = time.perf_counter()
    doc = run_bench(config_path=args.config, quick=args.quick, stack=not args.no_stack)
    if args.json:
        from gcs.adapters.recorder import dumps

        print(dumps(doc))
    else:
        print(format_report(doc))
        print(f"(bench took {time.perf_counter() - t0:.0f} s)")
    return 0
