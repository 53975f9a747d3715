"""``python -m vehicles_sim mocap --config F``: an OptiTrack-like mocap system as a process.

It samples the simulated vehicles' truth (``tandem/<dep>/sim/*/truth``) at the mocap
rate, adds the noise, latency, jitter, dropouts and outliers of
:class:`~vehicles_sim.models.mocap.MocapModel`, and publishes each body's pose on
``tandem/<dep>/mocap/<body>/pose`` when the frame would reach the workstation, stamped
with its mid-exposure time as Motive stamps its frames.

With ``[mavlink] vision_path = "direct"`` it also sends each UAV's pose straight to that
UAV's autopilot as VISION_POSITION_ESTIMATE (at ``mavlink.vision_hz``, signed when a
key is configured), as a lab's mocap bridge on the companion computer does: the UAV
keeps its position estimate when the GCS is gone, so its own failsafe can hold and
land in place.
"""

from __future__ import annotations

import argparse
import heapq
import pathlib
import socket
import time

import numpy as np

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.processes.runtime import install_stop_signals, load_config_or_exit, ready, realtime
from gcs.adapters.schemas import MocapPose, Truth
from gcs.adapters.trace import Trace
from vehicles_sim.models.mocap import MocapModel, MocapSample
from vehicles_sim.params import mocap_params

# Truth older than this is not sampled: the vehicle process is gone (or stalled).
_TRUTH_MAX_AGE_NS = 100_000_000
# MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY: the component a vision source speaks as.
_VISION_COMPID = 197


class VisionSender:
    """VISION_POSITION_ESTIMATE to one autopilot over UDP, as its own vision source
    (the vehicle's sysid, component 197), signed with the run's key if there is one."""

    def __init__(self, url: str, *, sysid: int, key: bytes | None, vision_hz: float) -> None:
        from gcs.adapters.links.mavlink.codec import vision_position_estimate_message
        from gcs.adapters.links.mavlink.signing import ReplayGuard, enable_signing, new_parser, stamp_outgoing
        from gcs.adapters.links.url import parse_mavlink_url

        u = parse_mavlink_url(url)
        if u.kind not in ("udp", "udpout"):
            raise ValueError(f"vision_path direct: {url!r}: only udp:HOST:PORT autopilots are served")
        self._addr = (u.host, u.port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1" if u.host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
        self._mav = new_parser(sysid, _VISION_COMPID)
        self._stamp = stamp_outgoing
        if key is not None:
            enable_signing(self._mav, ReplayGuard(key), link_id=_VISION_COMPID)
        self._encode = vision_position_estimate_message
        self._period_ns = int(1e9 / vision_hz)
        self._last_ns = -(1 << 62)
        self.sent = 0

    def offer(self, t_ns: int, position_m, quaternion_wxyz) -> None:
        if t_ns - self._last_ns < self._period_ns:
            return
        self._last_ns = t_ns
        self._stamp(self._mav)
        buf = self._encode(t_ns, position_m, quaternion_wxyz).pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        try:
            self._sock.sendto(buf, self._addr)
            self.sent += 1
        except OSError:
            pass  # the autopilot is not there (yet): vision is a stream, the next one follows

    def close(self) -> None:
        self._sock.close()


def run(cfg, *, stop, duration_s: float | None = None) -> int:
    bodies = {cfg.ugv.name, *(f.name for f in cfg.team.followers)}
    model = MocapModel(mocap_params(cfg), rng=np.random.default_rng(cfg.sim.seed + 7919))
    period_ns = int(round(1e9 / cfg.mocap.rate_hz))
    trace = Trace("mocap")
    with realtime(cfg.realtime.priority, prog="mocap") as rt, \
            Bus(zenoh_settings(cfg, role="mocap"), deployment=cfg.deployment.name, node="mocap") as bus:
        keys = bus.keys
        sub = bus.subscribe(keys.truth_all(), Truth, depth=64)
        pubs = bus.frame_publisher({b: keys.mocap_pose(b) for b in bodies}, MocapPose)
        vision: dict[str, VisionSender] = {}
        if cfg.mavlink.vision_path == "direct":
            from gcs.adapters.links.mavlink.signing import signing_key_from_config

            key = signing_key_from_config(cfg.mavlink)
            for f in cfg.team.followers:
                vision[f.name] = VisionSender(f.mavlink, sysid=f.sysid, key=key, vision_hz=cfg.mavlink.vision_hz)
        latest: dict[str, Truth] = {}
        pending: list[tuple[int, int, list[MocapSample]]] = []
        frame = 0
        next_frame = time.monotonic_ns()
        rt.start()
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
                # A frame's bodies go out together, as one NatNet packet.
                pubs.put_frame([
                    (smp.body, MocapPose(
                        t_ns=int(round(smp.t_exposure_s * 1e9)),
                        seq=seq,
                        body=smp.body,
                        position_m=smp.position_m,
                        quaternion_wxyz=smp.quaternion_wxyz,
                        tracking_valid=smp.tracking_valid,
                        frame_bodies=len(samples),  # the occluded ones are not in samples
                    ))
                    for smp in samples
                ])
                for smp in samples:  # vision after the GCS's poses: the GCS's path is the tight one
                    vs = vision.get(smp.body)
                    if vs is not None and smp.tracking_valid:
                        vs.offer(int(round(smp.t_exposure_s * 1e9)), smp.position_m, smp.quaternion_wxyz)
        for vs in vision.values():
            vs.close()
    trace.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vehicles_sim mocap", description="simulated OptiTrack-like mocap")
    p.add_argument("--config", type=pathlib.Path, default=None)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = p.parse_args(argv)
    cfg = load_config_or_exit(args.config, prog="mocap")
    return run(cfg, stop=install_stop_signals(), duration_s=args.duration)
