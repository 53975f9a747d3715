"""The ``tandem`` command line: thin argument parsing over functions tests call directly."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from collections.abc import Sequence

from gcs.config import ConfigError, load_config

EXIT_CONFIG = 2


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=pathlib.Path, default=None, help="config TOML (default: config/default.toml)")


from gcs.core.metrics import metrics_table  # noqa: E402  (re-exported: the CLI's table)
from gcs.processes.runtime import ProgressBar, viewer_overrides  # noqa: E402


def add_gcs_arguments(p: argparse.ArgumentParser) -> None:
    _add_config(p)
    p.add_argument("--out", type=pathlib.Path, default=None, help="run folder (default runs/<timestamp>)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--no-viewer", action="store_true", help="do not serve the web view")
    p.add_argument("--viewer-host", default=None, help="address the web view binds (overrides [viewer] host)")
    p.add_argument("--viewer-port", type=int, default=None, help="port of the web view (overrides [viewer] port)")


def cmd_simulate(args: argparse.Namespace) -> int:
    from vehicles_sim.inprocess import simulate

    cfg = load_config(args.config)
    bar = ProgressBar("simulate") if not args.json and sys.stderr.isatty() else None
    res = simulate(cfg, seed=args.seed, out_dir=args.out, progress=bar)
    if bar is not None:
        bar.done()
    if args.json:
        from gcs.adapters.recorder import dumps

        print(dumps(res.metrics))
    else:
        print(metrics_table(res.metrics))
        if args.out:
            print(f"run folder: {args.out}")
    return 0 if res.completed else 1


def cmd_gains(args: argparse.Namespace) -> int:
    from gcs.core.control.fuzzy import InfeasibleDesign, gains_document
    from gcs.core.control.fuzzy import design_for

    cfg = load_config(args.config)
    try:
        design = design_for(cfg)
    except InfeasibleDesign as exc:
        if args.json:
            print(json.dumps({"schema": "tandem.gains.v1", "feasible": False, "theorem": cfg.uav.attitude.theorem,
                              "condition": exc.condition, "status": exc.status, "error": str(exc)}))
        else:
            print(f"infeasible: {exc}", file=sys.stderr)
        return 1
    doc = gains_document(design)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"theorem {doc['theorem']}  solver {doc['solver']}  solve {doc['solve_s'] * 1000:.0f} ms")
    print(f"min LMI margin {doc['min_lmi_margin']:.3e}   lambda_min(Q) {doc['lambda_min_Q']:.4f}")
    print(f"disk centre -{doc['disk']['q']:g}, radius {doc['disk']['r']:g}; max pole distance {doc['max_pole_distance']:.3f}")
    for i, (k, poles) in enumerate(zip(doc["gains"], doc["vertex_poles"]), start=1):
        print(f"K_{i} =")
        for row in k:
            print("   [" + " ".join(f"{v:9.4f}" for v in row) + " ]")
        q = doc["disk"]["q"]
        pole_txt = ", ".join(f"{re:.2f}{im:+.2f}j (|s+q|={abs(complex(re, im) + q):.2f})" for re, im in poles)
        print(f"  poles: {pole_txt}")
    return 0


def cmd_gcs(args: argparse.Namespace) -> int:
    from gcs.processes.gcs_node import cmd_gcs as run_gcs

    return run_gcs(args)


def cmd_run(args: argparse.Namespace) -> int:
    from gcs.processes.launcher import print_metrics, run_stack
    from gcs.adapters.recorder import default_run_dir
    from gcs.processes.runtime import install_stop_signals, realtime

    cfg = load_config(args.config, overrides=viewer_overrides(args))
    injector = None
    if args.inject:
        from gcs.processes.inject import Injector, parse_fault

        injector = Injector([parse_fault(spec, cfg) for spec in args.inject])  # ConfigError: exit 2
    out = args.out or default_run_dir()
    try:
        # This process is the run's Zenoh hub (the watcher's session): the vehicles' truth
        # reaches the simulated mocap through it, so it takes [realtime] priority too, once
        # its children are up (they start on the normal scheduler and take their own).
        with realtime(cfg.realtime.priority, prog="tandem run") as rt:
            rc = run_stack(cfg, out_dir=out, duration_s=args.duration, viewer=not args.no_viewer,
                           stop=install_stop_signals(), on_poll=injector, announce=not args.json,
                           keep_viewer_port=args.viewer_port is not None, on_started=lambda stack: rt.start())
    finally:
        if injector is not None:
            injector.close()
    if args.json:
        path = out / ("faults.json" if injector is not None else "metrics.json")
        if path.exists():
            print(path.read_text().strip())
        else:
            print(f"tandem run: no {path.name} written ({path})", file=sys.stderr)
    else:
        print_metrics(out)
    return rc


def cmd_sim(args: argparse.Namespace) -> int:
    from gcs.processes.launcher import run_vehicles
    from gcs.adapters.recorder import default_run_dir
    from gcs.processes.runtime import install_stop_signals

    cfg = load_config(args.config)
    out = args.out or default_run_dir("runs/sim")
    return run_vehicles(args.config, cfg, out_dir=out, stop=install_stop_signals())


def cmd_report(args: argparse.Namespace) -> int:
    """Redraw RUN_DIR/report.png and print its metrics table (gcs/adapters/report.py)."""
    from gcs.adapters.report import render_run

    run_dir = args.run_dir
    if not (run_dir / "telemetry.jsonl").exists():
        print(f"tandem report: {run_dir}: no telemetry.jsonl (not a run folder)", file=sys.stderr)
        return 2
    # The run's own config (tandem run writes config.toml) draws its path; else --config.
    own = run_dir / "config.toml"
    cfg = load_config(args.config if args.config is not None or not own.exists() else own)
    png, metrics = render_run(run_dir, cfg)
    if metrics:
        print(metrics_table(metrics))
    else:
        print(f"tandem report: {run_dir}: no metrics.json (the run did not finish); drew the telemetry only")
    print(f"report: {png}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from gcs.processes.sweep import cmd_sweep as run
    from vehicles_sim.inprocess import simulate

    return run(args, simulate=simulate)


def cmd_bench(args: argparse.Namespace) -> int:
    from gcs.processes.bench import cmd_bench as run

    return run(args)


def cmd_mocap_bridge(args: argparse.Namespace) -> int:
    from gcs.processes.mocap_bridge import cmd_mocap_bridge as run
    from gcs.processes.runtime import install_stop_signals

    return run(load_config(args.config), duration_s=args.duration, stop=install_stop_signals())


def cmd_check(args: argparse.Namespace) -> int:
    from gcs.processes.check import cmd_check as run

    return run(args)


def cmd_router(args: argparse.Namespace) -> int:
    from gcs.processes.router import cmd_router as run

    return run(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tandem", description="Ground station for cooperative UAV-UGV teams")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="run the scenario in one process on a simulated clock")
    _add_config(p)
    p.add_argument("--seed", type=int, default=None, help="random seed (default: sim.seed of the config)")
    p.add_argument("--json", action="store_true", help="print the tandem.metrics.v1 object and nothing else")
    p.add_argument("--out", type=pathlib.Path, default=None, help="write the run folder here")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("gains", help="synthesise the fuzzy attitude gains (LMIs, eq. 17-20) and print them")
    _add_config(p)
    p.add_argument("--json", action="store_true", help="print the tandem.gains.v1 object")
    p.set_defaults(func=cmd_gains)

    p = sub.add_parser("run", help="start the simulated vehicles and the GCS, run the scenario, print its metrics")
    add_gcs_arguments(p)  # the same options as `tandem gcs`, which it runs
    p.add_argument("--inject", action="append", default=[], metavar="FAULT@PHASE+S",
                   help="inject a fault S seconds after the GCS first reports PHASE (repeatable): kill:gcs|mocap|ugv|UAV, "
                        "freeze:mocap:S, jump:BODY:M, stamp:BODY:+S, forge:drive, disarm:UAV, drop:UAV:S; "
                        "writes faults.json")
    p.add_argument("--json", action="store_true", help="print faults.json (with --inject) or metrics.json, nothing else")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("gcs", help="the ground workstation alone, against vehicles already running")
    add_gcs_arguments(p)
    p.set_defaults(func=cmd_gcs)

    p = sub.add_parser("bench", help="measure latency, cycle time, simulation speed, LMI time, CPU; print beside targets")
    _add_config(p)
    p.add_argument("--json", action="store_true", help="print the tandem.bench.v1 object")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (noisier)")
    p.add_argument("--no-stack", action="store_true", help="skip the figures that need the distributed stack")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("sweep", help="Monte Carlo of the in-process simulation over plant mismatch, wind, mocap "
                                     "latency and seeds, per attitude design; sweep.json, results.csv, sweep.png")
    _add_config(p)
    p.add_argument("--runs", type=int, default=20, help="draws (each flown by every design; default 20)")
    p.add_argument("--seed", type=int, default=None, help="sweep seed (default: sim.seed of the config)")
    p.add_argument("--vary", default=None, metavar="KEY=LO:HI,...",
                   help="uniform ranges of mass, inertia (plant/design scales), wind (gust and mean factor), "
                        "latency_s (mocap); default mass=0.8:1.2,inertia=0.8:1.2,wind=0:1.0,latency_s=0.005:0.03")
    p.add_argument("--designs", default=None, help="comma list of attitude designs (default fuzzy,single)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: the cores)")
    p.add_argument("--dask", default=None, metavar="SCHEDULER",
                   help="run on this Dask scheduler (tcp://host:8786) instead of local workers (extra: cluster)")
    p.add_argument("--out", type=pathlib.Path, default=None, help="folder for the results (default runs/sweep-<timestamp>)")
    p.add_argument("--json", action="store_true", help="print the tandem.sweep.v1 object and nothing else")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("report", help="redraw RUN_DIR/report.png (Figs. 8-11) and print the metrics table")
    p.add_argument("run_dir", type=pathlib.Path, metavar="RUN_DIR", help="a run folder (tandem run or simulate --out)")
    p.add_argument("--config", type=pathlib.Path, default=None,
                   help="config for the planned path when RUN_DIR has no config.toml (default: config/default.toml)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("sim", help="start the simulated vehicles (UGV, mocap, UAV autopilots) and wait")
    _add_config(p)
    p.add_argument("--out", type=pathlib.Path, default=None, help="folder for the vehicles' logs")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("mocap-bridge", help="read the [mocap.source] mocap system (libmotioncapture) and publish its "
                                            "poses on Zenoh, with a status once a second (docs/mocap.md)")
    _add_config(p)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=cmd_mocap_bridge)

    p = sub.add_parser("check", help="preflight: Zenoh, mocap bodies, each UAV's link and settings, the UGV; "
                                     "exit 0 only when nothing would stop a run (never arms or moves anything)")
    _add_config(p)
    p.add_argument("--json", action="store_true", help="print the tandem.check.v1 object and nothing else")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("router", help="a Zenoh router (zenoh's own router mode) for labs without zenohd")
    _add_config(p)
    p.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (default: [zenoh] gcs_listen)")
    p.add_argument("--out", type=pathlib.Path, default=None,
                   help="folder for the clients' config.toml and credentials (default runs/router/<timestamp>)")
    p.add_argument("--insecure", action="store_true",
                   help="allow a non-loopback --listen with [zenoh.security] mode = \"none\" (no authentication)")
    p.set_defaults(func=cmd_router)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"tandem: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
