"""``python -m vehicles_sim mocap --config F``: an OptiTrack-like mocap system as a process.

It samples the simulated vehicles' truth (``tandem/<dep>/sim/*/truth``) at the mocap
rate, adds the noise, latency, jitter, dropouts and outliers of
:class:`~vehicles_sim.models.mocap.MocapModel`, and publishes each body's pose on
``tandem/<dep>/mocap/<body>/pose`` when the frame would reach the workstation, stamped
with its mid-exposure time as Motive stamps its frames.
"""

from __future__ import annotations

import argparse
import heapq
import pathlib
import time

import numpy as np

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.processes.runtime import install_stop_signals, load_config_or_exit, ready
from gcs.adapters.schemas import MocapPose, Truth
from gcs.adapters.trace import Trace
from vehicles_sim.models.mocap import MocapModel, MocapSample
from vehicles_sim.params import mocap_params

# Truth older than this is not sampled: the vehicle process is gone (or stalled).
_TRUTH_MAX_AGE_NS = 100_000_000


def run(cfg, *, stop, duration_s: float | None = None) -> int:
    bodies = {cfg.ugv.name, *(f.name for f in cfg.team.followers)}
    model = MocapModel(mocap_params(cfg), rng=np.random.default_rng(cfg.sim.seed + 7919))
    period_ns = int(round(1e9 / cfg.mocap.rate_hz))
    trace = Trace("mocap")
    with Bus(zenoh_settings(cfg, role="mocap"), deployment=cfg.deployment.name, node="mocap") as bus:
        keys = bus.keys
        sub = bus.subscribe(keys.truth_all(), Truth, depth=64)
        pubs = {b: bus.publisher(keys.mocap_pose(b), MocapPose, express=True) for b in bodies}
        latest: dict[str, Truth] = {}
        pending: list[tuple[int, int, list[MocapSample]]] = []
        frame = 0
        next_frame = time.monotonic_ns()
        ready(f"mocap up: {len(bodies)} bodies at {cfg.mocap.rate_hz:g} Hz")
        t_end = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            wake = min(next_frame, pending[0][0]) if pending else next_frame
            delay = (wake - time.monotonic_ns()) / 1e9
            if delay > 0:
                stop.wait(delay)
            now = time.monotonic_ns()
            for tr in sub.drain():
                if tr.vehicle in bodies:
                    latest[tr.vehicle] = tr
            if now >= next_frame:
                frame += 1
                t_e = next_frame
                next_frame += period_ns
                if next_frame < now:  # overran: skip frames, as a camera system would
                    next_frame = now + period_ns
                fresh = {}
                for body, tr in latest.items():
                    age = t_e - tr.t_ns
                    if age > _TRUTH_MAX_AGE_NS:
                        continue
                    dt = age / 1e9
                    p, v = tr.position_m, tr.velocity_mps
                    fresh[body] = ((p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt), tr.quaternion_wxyz)
                samples = model.frame(t_e / 1e9, fresh)
                if samples:
                    heapq.heappush(pending, (int(samples[0].t_arrival_s * 1e9), frame, samples))
            while pending and pending[0][0] <= now:
                _, seq, samples = heapq.heappop(pending)
                trace("pub", seq, time.monotonic_ns())
                for smp in samples:  # a frame's bodies go out back to back, as one NatNet packet
                    pubs[smp.body].put(
                        MocapPose(
                            t_ns=int(round(smp.t_exposure_s * 1e9)),
                            seq=seq,
                            body=smp.body,
                            position_m=smp.position_m,
                            quaternion_wxyz=smp.quaternion_wxyz,
                            tracking_valid=smp.tracking_valid,
                        )
                    )
    trace.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vehicles_sim mocap", description="simulated OptiTrack-like mocap")
    p.add_argument("--config", type=pathlib.Path, default=None)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = p.parse_args(argv)
    cfg = load_config_or_exit(args.config, prog="mocap")
    return run(cfg, stop=install_stop_signals(), duration_s=args.duration)
