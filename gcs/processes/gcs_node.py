"""``tandem gcs --config F``: the ground workstation as a process.

Mocap poses arrive on Zenoh and feed the :class:`~gcs.core.station.Station`; each cycle of
its fixed-rate loop sends the UGV a DriveCmd on Zenoh and every UAV its setpoint over
MAVLink (with the UAV's fused mocap pose forwarded as VISION_POSITION_ESTIMATE, as a
lab's mocap bridge does), executes the station's requests (offboard, arm, disarm) as
MAVLink commands with ack and retry, and records the run. Nothing in the loop blocks:
MAVLink commands complete in the link's reader thread, Zenoh samples wait in channels.
"""

from __future__ import annotations

import argparse
import logging
import math
import pathlib
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.config import Config
from gcs.adapters.links.mavlink import MavlinkLink
from gcs.core.metrics import MetricsAccumulator, metrics_document
from gcs.core.mission import Phase
from gcs.adapters.recorder import RunRecorder, default_run_dir
from gcs.processes.runtime import CycleStats, FixedRateLoop, install_stop_signals, load_config_or_exit, ready
from gcs.adapters.schemas import DriveCmd, GcsStatus, MocapPose, Truth, UgvState
from gcs.core.station import Station, StationOutput, UgvStatus, formation_params
from gcs.adapters.trace import Trace

log = logging.getLogger("tandem.gcs")

# A frame missing a body (occluded, dropped) is used this long after its first body.
_PARTIAL_FRAME_WAIT_NS = 2_000_000
# After done/aborted the loop runs this much longer so the last disarm acks arrive.
_LINGER_S = 0.5
_STATUS_HZ = 5.0
_VIEWER_SWITCH_INTERVAL_S = 0.0005


@dataclass
class GcsResult:
    completed: bool
    metrics: dict
    out_dir: pathlib.Path
    loop_stats: dict
    counters: dict = field(default_factory=dict)


class FrameGate:
    """When a mocap-triggered cycle runs: as soon as every body of the newest frame has
    arrived; ``partial_wait_ns`` after that frame's first body when one is missing
    (occluded); at the watchdog, ``watchdog_ns`` after the last cycle, when frames stop.

    ``due()`` returns the trigger time (the frame's completing arrival, or the deadline)
    that the cycle's wake-up latency is measured from.
    """

    def __init__(self, bodies, *, partial_wait_ns: int, watchdog_ns: int) -> None:
        self.bodies = frozenset(bodies)
        self.partial_wait_ns = partial_wait_ns
        self.watchdog_ns = watchdog_ns
        self._buf: list[MocapPose] = []
        self._seq: int | None = None
        self._seen: set[str] = set()
        self._first_ns = 0
        self._last_ns = 0
        self._last_cycle_ns = time.monotonic_ns()
        self.partial_frames = 0

    def offer(self, pose: MocapPose, arrival_ns: int) -> None:
        self._buf.append(pose)
        # A newer frame starts a new gate; a big step back is the mocap system restarting.
        if self._seq is None or pose.seq > self._seq or pose.seq < self._seq - 1000:
            self._seq, self._seen, self._first_ns = pose.seq, set(), arrival_ns
        if pose.seq == self._seq:
            self._seen.add(pose.body)
            self._last_ns = arrival_ns

    def due(self, now_ns: int) -> int | None:
        if self._seq is not None and self._seen:
            if self._seen >= self.bodies:
                return self._last_ns
            if now_ns - self._first_ns >= self.partial_wait_ns:
                self.partial_frames += 1
                return self._first_ns + self.partial_wait_ns
        deadline = self._last_cycle_ns + self.watchdog_ns
        return deadline if now_ns >= deadline else None

    def timeout_s(self, now_ns: int) -> float:
        t = self._last_cycle_ns + self.watchdog_ns
        if self._seq is not None and self._seen:
            t = min(t, self._first_ns + self.partial_wait_ns)
        return max(0.0, (t - now_ns) / 1e9)

    def take(self, now_ns: int) -> list[MocapPose]:
        out, self._buf = self._buf, []
        self._seen = set()
        self._last_cycle_ns = now_ns
        return out


class Gcs:
    """The GCS's wiring, one object per run; :meth:`run` is the loop."""

    def __init__(self, cfg: Config, *, out_dir: pathlib.Path, viewer: bool = False) -> None:
        self.cfg = cfg
        self.out_dir = out_dir
        self.viewer_enabled = viewer
        self.station = Station(cfg)
        self.acc = MetricsAccumulator(self.station.path, formation_params(cfg), source="truth")
        self._truth: dict[str, Truth] = {}
        self._vision_period_ns = int(1e9 / cfg.mavlink.vision_hz)
        self._state_max_age_ns = int(3e9 / cfg.sim.ugv.state_hz) if cfg.sim.ugv.state_hz > 0 else 200_000_000
        self._last_vision_ns: dict[str, int] = {f.name: 0 for f in cfg.team.followers}
        self._drive_seq = 0
        self._status_seq = 0
        self.viewer = None
        # Raw mocap samples and their arrival times per body, for the viewer's health panel.
        bodies = [cfg.ugv.name, *(f.name for f in cfg.team.followers)]
        self._raw: dict[str, MocapPose] = {}
        self._rate: dict[str, deque[int]] = {b: deque(maxlen=256) for b in bodies}
        self._summary: dict = {}
        self._t_start_s = time.monotonic()
        self._stats_t = -math.inf
        self._loop_stats: dict = {"cycle_us": {"p99": 0.0}, "jitter_us": {"p99": 0.0}}
        self._summary_t = -math.inf

    def run(self, *, stop: threading.Event, duration_s: float | None = None) -> GcsResult:
        cfg = self.cfg
        key = bytes.fromhex(cfg.mavlink.signing_key_hex) if cfg.mavlink.signing_key_hex else None
        links: dict[str, MavlinkLink] = {}
        rec = RunRecorder(self.out_dir)
        wall0 = time.monotonic()
        loop = FixedRateLoop(cfg.rates.gcs_hz) if cfg.rates.gcs_trigger == "timer" else CycleStats()
        trace = Trace("gcs")
        completed = False
        t_end_phase: float | None = None
        sim_t0: float | None = None
        try:
            with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="gcs") as bus:
                k = bus.keys
                ugv = cfg.ugv.name
                bodies = [ugv, *(f.name for f in cfg.team.followers)]
                wake = threading.Event()
                if cfg.rates.gcs_trigger == "mocap":
                    poses = {b: bus.subscribe_notify(k.mocap_pose(b), MocapPose, wake, depth=16) for b in bodies}
                else:
                    poses = {b: bus.subscribe(k.mocap_pose(b), MocapPose, depth=16) for b in bodies}
                gate = FrameGate(
                    bodies,
                    partial_wait_ns=_PARTIAL_FRAME_WAIT_NS,
                    watchdog_ns=int(1.5e9 / cfg.rates.gcs_hz),
                )
                truth = bus.subscribe(k.truth_all(), Truth, depth=64)
                ugv_state = bus.subscribe(k.ugv_state(ugv), UgvState, depth=1)
                alive = bus.watch_alive()
                drive_pub = bus.publisher(k.drive(ugv), DriveCmd, command=True)
                status_pub = bus.publisher(k.gcs_status(), GcsStatus)
                for f in cfg.team.followers:
                    link = MavlinkLink(
                        f.mavlink,
                        target_system=f.sysid,
                        source_system=cfg.mavlink.gcs_sysid,
                        source_component=cfg.mavlink.gcs_compid,
                        signing_key=key,
                        heartbeat_timeout_s=cfg.mavlink.heartbeat_timeout_s,
                        command_timeout_s=cfg.mavlink.command_timeout_s,
                        command_retries=cfg.mavlink.command_retries,
                        name=f.name,
                    )
                    links[f.name] = link.__enter__()
                if self.viewer_enabled:
                    self._start_viewer(rec)
                ready(f"gcs up: {len(links)} UAV link(s), run folder {self.out_dir}")
                rec.event(time.monotonic(), "start", {"followers": list(links), "ugv": ugv})
                last_state: UgvState | None = None
                # Decimated by time: mocap-triggered cycles run at the mocap rate, not gcs_hz.
                status_period_ns, last_status_ns = int(1e9 / _STATUS_HZ), 0
                viewer_period_ns, last_frame_ns = int(1e9 / 33.0), 0
                while not stop.is_set():
                    if cfg.rates.gcs_trigger == "mocap":
                        # Cycle the moment a whole frame is in (latency), or on the
                        # watchdog when frames stop (the failsafes must still run).
                        while True:
                            now_ns = time.monotonic_ns()
                            for sub in poses.values():
                                for p in sub.drain():
                                    gate.offer(p, sub.last_arrival_ns)
                            trigger_ns = gate.due(now_ns)
                            if trigger_ns is not None or stop.is_set():
                                break
                            wake.wait(gate.timeout_s(now_ns))
                            wake.clear()
                        samples = gate.take(now_ns)
                    else:
                        trigger_ns = loop.wait(stop)
                        samples = [p for sub in poses.values() for p in sub.drain()]
                    loop.begin(trigger_ns)
                    now_ns = time.monotonic_ns()
                    t = now_ns / 1e9
                    # --- inputs
                    vision: list[MocapPose] = []
                    for p in samples:
                        body = p.body
                        if body not in poses:
                            continue
                        self._raw[body] = p
                        self._rate[body].append(now_ns)
                        ok = self.station.on_mocap(
                            body, p.t_ns / 1e9, p.position_m, p.quaternion_wxyz, tracking_valid=p.tracking_valid
                        )
                        if ok and body in links and p.t_ns - self._last_vision_ns[body] >= self._vision_period_ns:
                            # Advance by the period (resync after a gap) so the rate sent is
                            # vision_hz, not the mocap rate divided by a whole number.
                            last = self._last_vision_ns[body] + self._vision_period_ns
                            self._last_vision_ns[body] = last if p.t_ns - last < self._vision_period_ns else p.t_ns
                            vision.append(p)
                    st = ugv_state.latest()
                    if st is not None:
                        last_state = st
                    ugv_alive = ugv in alive.poll()
                    # A state report that stopped coming must not freeze the speed loop's
                    # measurement: past a few periods, fall back to mocap's speed.
                    fresh = last_state is not None and now_ns - last_state.t_ns <= self._state_max_age_ns
                    speed = last_state.speed_mps if fresh and ugv_alive else math.nan
                    uav_status = {n: l.uav_status() for n, l in links.items()}
                    # --- the cycle
                    out = self.station.step(t, uavs=uav_status, ugv=UgvStatus(alive=ugv_alive, speed_mps=speed))
                    self._act(out, links, drive_pub, now_ns)
                    if trace.enabled:
                        trace("cycle", max((p.seq for p in samples), default=-1), self._drive_seq,
                              time.monotonic_ns(), *(links[f.name].last_setpoint_seq for f in cfg.team.followers))
                    # Vision after the setpoints: it is not on the mocap->setpoint path.
                    for p in vision:
                        links[p.body].send_vision_pose(p.t_ns, p.position_m, p.quaternion_wxyz)
                    loop.end()
                    # --- recording (after the cycle's outputs are on the wire)
                    for tr in truth.drain():  # simulation truth: for the metrics only
                        self._truth[tr.vehicle] = tr
                    if sim_t0 is None and out.phase != Phase.PREFLIGHT:
                        sim_t0 = t
                    for ev in out.events:
                        rec.event(ev.t_s, ev.kind, ev.data)
                    if out.phase == Phase.COOPERATIVE:
                        self._score(t, out)
                    rec.telemetry(self._telemetry_row(t, out))
                    if self.viewer is not None:
                        # Frames at ~33 Hz, not every cycle: the page draws at 30 Hz and
                        # composing a frame is the priciest thing the viewer asks of us.
                        if now_ns - last_frame_ns >= viewer_period_ns:
                            last_frame_ns = now_ns
                            self.viewer.update(self._viewer_frame(t, out, links, ugv_alive, loop))
                        for action in self.viewer.take_requests():
                            rec.event(t, "operator", {"button": action})
                            if action == "start":
                                self.station.mission.request_start(t)
                            elif action == "land":
                                self.station.mission.request_land(t)
                            elif action == "stop":
                                self.station.mission.request_stop(t)
                    if t - self._stats_t >= 1.0:
                        # Percentiles are O(history): once a second, off the next wake-up's path.
                        self._stats_t = t
                        self._loop_stats = loop.stats()
                    if now_ns - last_status_ns >= status_period_ns:
                        last_status_ns = now_ns
                        self._publish_status(status_pub, now_ns, out, uav_status, ugv_alive)
                    if out.phase in (Phase.DONE, Phase.ABORTED):
                        if t_end_phase is None:
                            t_end_phase = t
                            completed = out.phase == Phase.DONE
                        elif t - t_end_phase >= _LINGER_S:
                            break
                    if duration_s is not None and time.monotonic() - wall0 >= duration_s:
                        rec.event(t, "stopped", {"reason": f"--duration {duration_s:g} s reached"})
                        break
                # Leave the UGV braking, not coasting on its last command.
                self._drive_seq += 1
                drive_pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=self._drive_seq, speed_mps=0.0, steer_rad=0.0,
                                       valid_for_ms=self.cfg.ugv.command_valid_for_ms))
        finally:
            trace.close()
            for link in links.values():
                link.close()
            if self.viewer is not None:
                self.viewer.close()
            wall = time.monotonic() - wall0
            stats = loop.stats()
            metrics = metrics_document(
                self.acc,
                completed=completed,
                sim_time_s=(time.monotonic() - sim_t0) if sim_t0 is not None else 0.0,
                wall_time_s=wall,
                failsafes=self.station.mission.failsafes,
            )
            metrics["gcs_loop"] = stats
            rec.write_json("metrics.json", metrics)
            rec.close()
            try:
                from gcs.adapters.report import write_report

                write_report(self.out_dir / "report.png", path=self.station.path, series=self.acc.series, metrics=metrics)
            except Exception:  # a report must never hide the run's result
                log.exception("report.png could not be written")
        return GcsResult(completed, metrics, self.out_dir, stats)

    # --- pieces of the loop --------------------------------------------------------

    def _act(self, out: StationOutput, links: dict[str, MavlinkLink], drive_pub, now_ns: int) -> None:
        for req in out.requests:
            links[req.vehicle].execute(req)
        position_mode = self.cfg.mavlink.setpoint_mode == "position"
        for name, sp in out.setpoints.items():
            if sp is None:
                continue
            view = out.followers[name]
            if position_mode and view.reference is not None:
                links[name].send_position_target(view.reference)
            else:
                links[name].send_attitude_target(sp)
        self._drive_seq += 1
        drive_pub.put(
            DriveCmd(
                t_ns=now_ns,
                seq=self._drive_seq,
                speed_mps=out.drive.speed_mps,
                steer_rad=out.drive.steer_rad,
                valid_for_ms=self.cfg.ugv.command_valid_for_ms,
            )
        )

    def _score(self, t: float, out: StationOutput) -> None:
        """Errors from the simulator's truth when it is there; from mocap otherwise."""
        ugv = self.cfg.ugv.name
        from gcs.core.frames import euler_from_quat

        tr = self._truth.get(ugv)
        names = [f.name for f in self.cfg.team.followers]
        if tr is not None and all(n in self._truth for n in names):
            yaw = euler_from_quat(tr.quaternion_wxyz)[2]
            uavs = {n: (self._truth[n].position_m, euler_from_quat(self._truth[n].quaternion_wxyz)) for n in names}
            ugv_xy = (tr.position_m[0], tr.position_m[1])
            vel = (tr.velocity_mps[0], tr.velocity_mps[1])
            yaw_rate = tr.rates_radps[2]
        else:
            self.acc.source = "mocap"
            e = self.station.estimate(ugv, t)
            yaw, ugv_xy, vel, yaw_rate = e.yaw_rad, e.position_m[:2], e.velocity_mps[:2], e.yaw_rate_radps
            uavs = {}
            for n in names:
                en = self.station.estimate(n, t)
                uavs[n] = (en.position_m, (en.roll_rad, en.pitch_rad, en.yaw_rad))
        self.acc.add(
            t,
            ugv_xy_m=ugv_xy,
            ugv_yaw_rad=yaw,
            ugv_velocity_mps=vel,
            ugv_yaw_rate_radps=yaw_rate,
            s_ref_m=out.ugv_s_ref_m,
            uavs=uavs,
        )

    def _telemetry_row(self, t: float, out: StationOutput) -> dict:
        row = {
            "t_s": round(t, 4),
            "phase": str(out.phase),
            "drive": [round(out.drive.speed_mps, 4), round(out.drive.steer_rad, 4)],
            "s_ref": round(out.ugv_s_ref_m, 4),
        }
        for name, tr in self._truth.items():
            row[name] = [round(v, 4) for v in tr.position_m]
        return row

    def _publish_status(self, pub, now_ns: int, out: StationOutput, uav_status, ugv_alive: bool) -> None:
        self._status_seq += 1
        links = {n: ("ok" if s.connected else "lost") for n, s in uav_status.items()}
        links[self.cfg.ugv.name] = "ok" if ugv_alive else "lost"
        pub.put(
            GcsStatus(
                t_ns=now_ns,
                seq=self._status_seq,
                phase=str(out.phase),
                links=links,
                errors=[f["kind"] for f in self.station.mission.failsafes],
                cycle_p99_us=self._loop_stats["cycle_us"]["p99"],  # refreshed once a second
            )
        )

    def _viewer_frame(self, t: float, out: StationOutput, links: dict[str, MavlinkLink], ugv_alive: bool, loop):
        from gcs.core.frames import quat_from_euler
        from gcs.adapters.viewer import ViewerFrame

        st = self.station
        now_ns = int(t * 1e9)
        ests = {b: st.estimate(b, t) for b in st.estimators}
        ugv_e = ests[self.cfg.ugv.name]
        ugv = (ugv_e.position_m[0], ugv_e.position_m[1], ugv_e.yaw_rad) if ugv_e.healthy else None
        uavs = {}
        formation = {}
        errors: dict = {"ugv_lateral_m": math.nan, "ugv_longitudinal_m": math.nan}
        coop = out.phase == Phase.COOPERATIVE
        series = self.acc.series
        if coop and series.t_s:
            errors["ugv_lateral_m"] = series.ugv_lateral_m[-1]
            errors["ugv_longitudinal_m"] = series.ugv_longitudinal_m[-1]
        for f in self.cfg.team.followers:
            e = ests[f.name]
            if e.healthy:
                uavs[f.name] = (e.position_m, quat_from_euler(e.roll_rad, e.pitch_rad, e.yaw_rad))
            v = out.followers[f.name]
            formation[f.name] = (v.formation.x_m, v.formation.y_m, v.formation.z_m) if v.formation is not None else None
            u = series.uav.get(f.name)
            if coop and u and u["ex"]:
                errors[f.name] = {"x_m": u["ex"][-1], "y_m": u["ey"][-1], "z_m": u["ez"][-1],
                                  "yaw_deg": math.degrees(u["eyaw"][-1])}
            else:
                errors[f.name] = {"x_m": math.nan, "y_m": math.nan, "z_m": math.nan, "yaw_deg": math.nan}
        mocap_health = {}
        for b, times in self._rate.items():
            recent = [x for x in times if now_ns - x < 1_000_000_000]
            raw = self._raw.get(b)
            mocap_health[b] = {
                "rate_hz": float(len(recent)),
                "age_ms": (now_ns - raw.t_ns) / 1e6 if raw is not None else math.inf,
            }
        mav_health = {}
        for n, link in links.items():
            s = link.status()
            mav_health[n] = {"heartbeat_age_s": s.heartbeat_age_s, "link_quality": s.link_quality,
                             "mode": s.mode, "armed": s.armed}
        if t - self._summary_t >= 1.0:
            # The metrics summary is O(history): once a second is plenty.
            self._summary_t = t
            summ = self.acc.summary()
            self._summary = {"ugv": summ["ugv"], "uav": summ["uav"]}
        ls = self._loop_stats
        return ViewerFrame(
            t_s=t - self._t_start_s,  # seconds into the run: a reader's clock, not the host's
            phase=str(out.phase),
            ugv=ugv,
            uavs=uavs,
            raw_mocap={b: p.position_m for b, p in self._raw.items()},
            formation=formation,
            lookahead=out.ugv_lookahead_xy_m,
            errors=errors,
            health={"mocap": mocap_health, "mavlink": mav_health, "ugv_alive": ugv_alive,
                    "loop": {"cycle_p99_us": ls["cycle_us"]["p99"], "jitter_p99_us": ls["jitter_us"]["p99"]}},
            metrics=self._summary,
        )

    def _start_viewer(self, rec: RunRecorder) -> None:
        try:
            from gcs.adapters.viewer import Viewer
        except ImportError:
            return
        # The viewer's thread holds the GIL for a millisecond or so per render; at
        # CPython's default 5 ms switch interval a cycle woken meanwhile waits up to
        # that long. A shorter interval bounds the wait.
        sys.setswitchinterval(_VIEWER_SWITCH_INTERVAL_S)
        self.viewer = Viewer(self.cfg, self.station)
        rec.event(time.monotonic(), "viewer", {"url": self.viewer.url})
        print(f"viewer: {self.viewer.url}", flush=True)


def cmd_gcs(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = load_config_or_exit(args.config, prog="tandem gcs")
    out = args.out or default_run_dir()
    gcs = Gcs(cfg, out_dir=out, viewer=cfg.viewer.enabled and not args.no_viewer)
    res = gcs.run(stop=install_stop_signals(), duration_s=args.duration)
    return 0 if res.completed else 1
