"""The benchmark figures that need the distributed stack: ``tandem run`` for real.

- ``mocap_to_setpoint_ms``: from the mocap process publishing a frame to the UAV
  process receiving the MAVLink setpoint computed from it, and to the UGV process
  receiving its DriveCmd — joined from the processes' traces (``gcs.adapters.trace``) on one
  host clock.
- ``mocap_to_setpoint_ms.floor``: the UAV path's hops with nothing in them
  (:mod:`gcs.processes.bench_floor`), run right before each traced run, and
  ``over_floor_p50`` / ``over_floor_p99``: the first UAV's percentile
  (``by_vehicle``) over the floor's. This shared VM's floor moves by 2x from one
  minute to the next; the ratio is what a change of ours moves.
- ``stack_cpu_percent``: CPU time of every process of the run (launcher included) per
  second of real time, from /proc, without and with the viewer.
"""

from __future__ import annotations

import bisect
import math
import os
import pathlib
import shutil
import statistics
import sys
import tempfile
import threading
import time

import numpy as np

from gcs.config import Config
from gcs.processes.bench_floor import floor_chain
from gcs.processes.launcher import run_stack
from gcs.processes.runtime import cpu_latency_limit_us
from gcs.adapters.trace import ENV as TRACE_ENV
from gcs.adapters.trace import load as load_trace

_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float | None:
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime + stime


_POLICY_NAMES = {getattr(os, k): k for k in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
                 if hasattr(os, k)}


def thread_scheduling(pids) -> dict[str, int]:
    """How many threads of these processes run under each policy (``"SCHED_FIFO 20"``,
    ``"SCHED_OTHER"``), read from the kernel: what the bench's figures were measured
    under (``[realtime] priority``), whatever the processes said."""
    out: dict[str, int] = {}
    for pid in pids:
        try:
            tids = [int(t.name) for t in pathlib.Path(f"/proc/{pid}/task").iterdir()]
        except OSError:
            continue
        for tid in tids:
            try:
                policy, prio = os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority
            except OSError:
                continue  # exited between the listing and the read
            name = _POLICY_NAMES.get(policy, str(policy))
            key = f"{name} {prio}" if prio else name
            out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items()))


class CpuSampler:
    """Samples the CPU time of a set of processes until stopped; a process that has
    exited keeps its last sample (at most one period short)."""

    def __init__(self, period_s: float = 0.2) -> None:
        self.period_s = period_s
        self.pids: set[int] = {os.getpid()}
        self._first: dict[int, float] = {}
        self._last: dict[int, float] = {}
        self._stop = threading.Event()
        self._t0 = self._t1 = 0.0
        self.scheduling: dict[str, int] = {}
        """Threads per policy of the sampled processes but this one, when it started."""
        self.cpu_latency_us: int | None = None
        """The host's PM QoS CPU latency limit when it started (:func:`cpu_latency_limit_us`)."""
        self._thread = threading.Thread(target=self._run, name="cpu-sampler", daemon=True)

    def start(self) -> None:
        self._t0 = time.monotonic()
        self.scheduling = thread_scheduling(self.pids - {os.getpid()})
        self.cpu_latency_us = cpu_latency_limit_us()
        self._thread.start()

    def _sample(self) -> None:
        for pid in list(self.pids):
            v = _cpu_s(pid)
            if v is not None:
                self._first.setdefault(pid, v)
                self._last[pid] = v

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._sample()

    def stop(self) -> float:
        """CPU percent of one core, summed over the processes, over the window."""
        self._sample()
        self._t1 = time.monotonic()
        self._stop.set()
        self._thread.join()
        used = sum(self._last[p] - self._first[p] for p in self._last)
        return 100.0 * used / max(1e-9, self._t1 - self._t0)


def latencies_ms(trace: dict[str, list[list]], *, ugv: str, uavs: list[str]) -> dict[str, list[float]]:
    """mocap publish -> vehicle receipt, per receiving vehicle, in ms. Receipt is
    arrival in the vehicle's process: the UGV's stamp is taken in Zenoh's callback, the
    UAV's when its loop reads the setpoint's datagram (before parsing), as the floor's
    receiver does."""
    pub = {p[1]: p[2] for p in trace.get("mocap", []) if p[0] == "pub"}
    drive_arr = {p[1]: p[2] for p in trace.get(ugv, []) if p[0] == "drive"}
    sp_arr: dict[str, tuple[list[int], list[int]]] = {}
    for name in uavs:
        pts = sorted((p[2], p[1]) for p in trace.get(name, []) if p[0] == "sp")
        sp_arr[name] = ([t for t, _ in pts], [s for _, s in pts])
    out: dict[str, list[float]] = {ugv: [], **{n: [] for n in uavs}}
    seen_frames: set[int] = set()
    for p in trace.get("gcs", []):
        if p[0] != "cycle":
            continue
        frame, drive_seq, t_send, *sp_seqs = p[1:]
        if frame < 0 or frame in seen_frames or frame not in pub:
            continue  # a watchdog cycle, or a frame already answered
        seen_frames.add(frame)
        t_pub = pub[frame]
        if drive_seq in drive_arr:
            out[ugv].append((drive_arr[drive_seq] - t_pub) / 1e6)
        for name, seq in zip(uavs, sp_seqs):
            times, seqs = sp_arr[name]
            # The first setpoint with that (wrapping) MAVLink seq received after the
            # frame was published (t_send is stamped after the whole cycle, later than
            # the datagram's arrival when the GCS is preempted after sending).
            i = bisect.bisect_left(times, t_pub)
            while i < len(times) and times[i] - t_send < 50_000_000:
                if seqs[i] == seq:
                    out[name].append((times[i] - t_pub) / 1e6)
                    break
                i += 1
    return out


def stages_ms(trace: dict[str, list[list]], *, uav: str) -> dict[str, list[float]]:
    """The mocap -> setpoint path of one UAV cut at the GCS's trace points, in ms:
    ``zenoh`` (mocap publish -> the frame's completing arrival at the GCS: its loop
    taking the frame's last pose, so the loop's own wake-up is in it), ``wake``
    (-> the cycle's start), ``cycle`` (-> the setpoint sent), ``mavlink`` (-> the UAV's
    receipt). Frames whose cycle sent no setpoint (not flying yet) count in none."""
    pub = {p[1]: p[2] for p in trace.get("mocap", []) if p[0] == "pub"}
    pts = sorted((p[2], p[1]) for p in trace.get(uav, []) if p[0] == "sp")
    times, seqs = [t for t, _ in pts], [s for _, s in pts]
    sp_seq = {}
    for p in trace.get("gcs", []):
        if p[0] == "cycle" and p[1] >= 0 and len(p) > 4:
            sp_seq.setdefault(p[1], p[4])
    out: dict[str, list[float]] = {"zenoh": [], "wake": [], "cycle": [], "mavlink": []}
    seen: set[int] = set()
    for p in trace.get("gcs", []):
        if p[0] != "stage":
            continue
        frame, trigger, begin, sent = p[1:5]
        if frame < 0 or frame in seen or frame not in pub or sent < begin or not trigger:
            continue
        seen.add(frame)
        i = bisect.bisect_left(times, pub[frame])
        while i < len(times) and times[i] - sent < 50_000_000:
            if seqs[i] == sp_seq.get(frame):
                break
            i += 1
        else:
            continue
        out["zenoh"].append((trigger - pub[frame]) / 1e6)
        out["wake"].append((begin - trigger) / 1e6)
        out["cycle"].append((sent - begin) / 1e6)
        out["mavlink"].append((times[i] - sent) / 1e6)
    return out


def run_traced(cfg: Config, *, viewer: bool, duration_s: float | None = None, mcap: bool = True,
               scheduling: dict | None = None, host: dict | None = None) -> tuple[float, dict, pathlib.Path]:
    """One ``tandem run`` with tracing; returns (stack CPU %, trace, run folder), and
    fills ``scheduling`` with the stack's threads per policy (:func:`thread_scheduling`)
    and ``host["cpu_latency_us"]`` with the host's CPU latency limit while it ran (the
    GCS holds ``[realtime] cpu_dma_latency_us``; None: unreadable).
    ``mcap=False`` runs it with ``TANDEM_MCAP=0`` (no run.mcap: the recording's cost).
    The run folder is in a temp folder of its own: :func:`discard` it when read (a
    failed run's is kept, named in the error)."""
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="tandem-bench-"))
    trace_dir = tmp / "trace"
    sampler = CpuSampler()
    old = os.environ.get(TRACE_ENV)
    os.environ[TRACE_ENV] = str(trace_dir)
    old_mcap = os.environ.get("TANDEM_MCAP")
    os.environ["TANDEM_MCAP"] = "1" if mcap else "0"

    def started(stack) -> None:
        sampler.pids.update(stack.pids())
        sampler.start()

    cpu = float("nan")
    try:
        rc = run_stack(cfg, out_dir=tmp / "run", duration_s=duration_s, viewer=viewer, on_started=started, announce=False)
    finally:
        if sampler._t0:  # also when the run raised: no sampler thread left behind
            cpu = sampler.stop()
        if old is None:
            os.environ.pop(TRACE_ENV, None)
        else:
            os.environ[TRACE_ENV] = old
        if old_mcap is None:
            os.environ.pop("TANDEM_MCAP", None)
        else:
            os.environ["TANDEM_MCAP"] = old_mcap
    if scheduling is not None:
        scheduling.clear()  # this run's, not merged with an earlier one's
        scheduling.update(sampler.scheduling)
    if host is not None:
        host["cpu_latency_us"] = sampler.cpu_latency_us
    if rc != 0:
        raise RuntimeError(f"tandem run exited {rc}; see {tmp / 'run' / 'logs'}")
    return cpu, load_trace(trace_dir), tmp / "run"


def discard(run: pathlib.Path) -> None:
    """Remove a :func:`run_traced` run's temp folder (its run folder and trace): a
    bench makes four of a few MB each, and nothing else removes them."""
    shutil.rmtree(run.parent, ignore_errors=True)


def bench_stack(cfg: Config, *, quick: bool = False) -> dict:
    runs = 1 if quick else 2
    cpu_nv, cpu_v, lat_all = [], [], []
    loop_nv, loop_v, loop_off = [], [], []
    per_vehicle: dict[str, list[float]] = {}
    stages: dict[str, list[float]] = {}
    floors: list[dict] = []
    scheduling: dict[str, int] = {}
    host: dict = {}
    uavs = [f.name for f in cfg.team.followers]
    for _ in range(runs):
        try:
            floors.append(floor_chain(10.0 if quick else 20.0, rate_hz=cfg.mocap.rate_hz,
                                      realtime_priority=cfg.realtime.priority,
                                      cpu_dma_latency_us=cfg.realtime.cpu_dma_latency_us))
        except RuntimeError as exc:  # a broken floor loses its own figure, not the bench's
            print(f"tandem bench: {exc}", file=sys.stderr, flush=True)
            floors.append({"p50": math.nan, "p99": math.nan, "samples": 0})
        cpu, trace, run = run_traced(cfg, viewer=False, scheduling=scheduling, host=host)
        cpu_nv.append(cpu)
        loop_nv.append(_gcs_loop(run))
        discard(run)
        lat = latencies_ms(trace, ugv=cfg.ugv.name, uavs=uavs)
        for k, v in lat.items():
            per_vehicle.setdefault(k, []).extend(v)
            lat_all.extend(v)
        if uavs:
            for k, v in stages_ms(trace, uav=uavs[0]).items():
                stages.setdefault(k, []).extend(v)
        # The same run without run.mcap, interleaved so both see the same machine load.
        _, _, run = run_traced(cfg, viewer=False, mcap=False)
        loop_off.append(_gcs_loop(run))
        discard(run)
    try:
        import gcs.adapters.viewer  # noqa: F401

        cpu, _, run = run_traced(cfg, viewer=True)
        cpu_v.append(cpu)
        loop_v.append(_gcs_loop(run))
        discard(run)
    except ImportError:
        pass
    a = np.asarray(lat_all) if lat_all else np.asarray([np.nan])
    p50, p99 = float(np.percentile(a, 50)), float(np.percentile(a, 99))
    floor = {"p50": statistics.median(f["p50"] for f in floors), "p99": statistics.median(f["p99"] for f in floors),
             "samples": sum(f["samples"] for f in floors)}
    first = per_vehicle.get(uavs[0], []) if uavs else []
    u50, u99 = (float(np.percentile(first, 50)), float(np.percentile(first, 99))) if first else (math.nan, math.nan)
    return {
        "mocap_to_setpoint_ms": {
            "p50": p50,
            "p99": p99,
            "samples": len(lat_all),
            # The hops alone, measured just before (bench_floor), and the stack over them.
            "floor": floor,
            "over_floor_p50": _ratio(u50, floor["p50"]),
            "over_floor_p99": _ratio(u99, floor["p99"]),
            "by_vehicle": {k: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "samples": len(v)}
                           for k, v in per_vehicle.items() if v},
            # The first UAV's path cut at the GCS's trace points (stages_ms).
            "stages": {k: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "samples": len(v)}
                       for k, v in stages.items() if v},
        },
        # What the last traced run's threads ran under ([realtime] priority), from the kernel.
        "stack_scheduling": scheduling,
        # The host's CPU wake-up latency limit (PM QoS) during that run, from the kernel:
        # [realtime] cpu_dma_latency_us, which the GCS holds (2000000000: no request).
        "host_cpu_latency_us": host.get("cpu_latency_us"),
        "stack_cpu_percent": {
            "no_viewer": statistics.median(cpu_nv),
            "viewer": statistics.median(cpu_v) if cpu_v else float("nan"),
        },
        # The real GCS process's cycle (compute plus its sends), as its loop measured it.
        "gcs_loop_us": {
            "no_viewer": _median_of(loop_nv),
            "viewer": _median_of(loop_v),
            # no_viewer is with run.mcap; this is the same run with TANDEM_MCAP=0.
            "no_viewer_mcap_off": _median_of(loop_off),
            # What recording run.mcap costs the loop (issue 13: under 10 % more).
            "mcap_p99_ratio": _ratio(_median_of(loop_nv)["p99"], _median_of(loop_off)["p99"]),
        },
    }


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 and math.isfinite(a) and math.isfinite(b) else float("nan")


def _gcs_loop(run: pathlib.Path) -> dict:
    import json

    return json.loads((run / "metrics.json").read_text())["gcs_loop"]["cycle_us"]


def _median_of(loops: list[dict]) -> dict:
    if not loops:
        return {"p50": float("nan"), "p99": float("nan")}
    return {k: statistics.median(d[k] for d in loops) for k in ("p50", "p99")}
