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

from gcs.adapters.bus import Bus, MocapPoses, zenoh_settings
from gcs.config import Config
from gcs.adapters.links.mavlink import MavlinkLink
from gcs.core.mission import Phase
from gcs.adapters.mcap_log import run_loggers
from gcs.adapters.recorder import RunRecorder, default_run_dir
from gcs.processes.runtime import (
    GIL_SWITCH_INTERVAL_S,
    CycleStats,
    FixedRateLoop,
    Realtime,
    install_stop_signals,
    load_config_or_exit,
    normal_scheduling,
    ready,
    viewer_overrides,
)
from gcs.adapters.schemas import GcsStatus, MocapPose
from gcs.adapters.links.ugv import make_ugv_link
from gcs.adapters.zenoh_links import ZenohTruth
from gcs.processes.driver import PoseSample, StationDriver
from gcs.processes.mocap_bridge import mocap_bridge_for
from gcs.core.station import Station, StationOutput
from gcs.adapters.trace import Trace
from gcs.adapters.links.mavlink.signing import signing_key_from_config

log = logging.getLogger("tandem.gcs")

# A frame missing a body (occluded, dropped) is used this long after its first body.
# A frame's bodies leave the mocap together (bus.FramePublisher); in two traced tandem
# runs (3555 and 3576 complete frames) the last arrived after the first p50 47-53 us,
# p90 200 us, p99 0.65 ms, p99.9 1.1-1.3 ms, max 2 ms. An occluded body is not waited
# for when the mocap says how many poses its frame holds (MocapPose.frame_bodies); the
# wait is for a pose lost on the way, or a sender that does not say (with a 2 ms wait
# occluded frames set the p99 of mocap_to_setpoint_ms); a body later than this is not
# lost, it starts a cycle of its own at once (FrameGate.due).
_PARTIAL_FRAME_WAIT_NS = 1_000_000
# After done/aborted the loop runs this much longer so the last disarm acks arrive.
_LINGER_S = 0.5
_STATUS_HZ = 5.0


# How each [ugv] link judges the car alive (gcs/adapters/links/ugv.py), for preflight's line.
_UGV_ALIVE = {
    "zenoh": "its Zenoh liveliness token",
    "ros2": "Odometry from the locked publisher, or the car node's subscription",
    "mavlink": "its HEARTBEAT",
}


@dataclass
class GcsResult:
    completed: bool
    metrics: dict
    out_dir: pathlib.Path
    loop_stats: dict
    counters: dict = field(default_factory=dict)


class FrameGate:
    """When a mocap-triggered cycle runs: as soon as every body of the newest frame has
    arrived, or as many as the mocap said it publishes for that frame
    (``MocapPose.frame_bodies``: an occluded body is not coming); ``partial_wait_ns``
    after that frame's first body when one is missing and the mocap did not say; at
    the watchdog, ``watchdog_ns`` after the last cycle, when frames stop.

    A body of a frame already cycled without it (it came after the partial wait) runs
    a cycle at once. ``due()`` returns the trigger time that the cycle's wake-up
    latency is measured from: the frame's completing arrival, that late body's arrival,
    or the deadline.
    """

    def __init__(self, bodies, *, partial_wait_ns: int, watchdog_ns: int) -> None:
        self.bodies = frozenset(bodies)
        self.partial_wait_ns = partial_wait_ns
        self.watchdog_ns = watchdog_ns
        self._buf: list[MocapPose] = []
        self._arrivals: list[int] = []
        self.arrivals: list[int] = []
        """Arrival times (our clock) of the poses the last :meth:`take` returned."""
        self._seq: int | None = None
        self._seen: set[str] = set()
        self._announced = 0  # the newest frame's frame_bodies (0: not said)
        self._first_ns = 0
        self._last_ns = 0
        self._taken_seq: int | None = None  # the frame the last take() cycled
        self._last_cycle_ns = time.monotonic_ns()
        self.partial_frames = 0

    def offer(self, pose: MocapPose, arrival_ns: int) -> None:
        self._buf.append(pose)
        self._arrivals.append(arrival_ns)
        # A newer frame starts a new gate; so does any step back: the mocap restarting
        # (tandem mocap-bridge numbers frames from 1 again after each reconnect; with a
        # big-step rule, a restart within 1000 frames of the last start left every frame
        # ungated, cycled only by the watchdog, until the count caught up). A frame's
        # poses arrive in order (one publisher queue), so an older frame's body does not
        # come after a newer frame's.
        if self._seq is None or pose.seq != self._seq:
            if self._seq is not None and pose.seq < self._seq:
                self._taken_seq = None  # the old count's frames are not this count's
            self._seq, self._seen, self._first_ns = pose.seq, set(), arrival_ns
        if pose.seq == self._seq:
            self._seen.add(pose.body)
            self._announced = pose.frame_bodies
            self._last_ns = arrival_ns

    def due(self, now_ns: int) -> int | None:
        if self._seq is not None and self._seen:
            if self._seen >= self.bodies:
                return self._last_ns
            if self._seq != self._taken_seq and 0 < self._announced <= len(self._seen):
                # Every pose the mocap published for this frame is in; the missing body
                # was occluded: no wait. A pose lost on the way leaves the count short,
                # and the frame waits as below. Partial all the same.
                self.partial_frames += 1
                return self._last_ns
            if self._seq == self._taken_seq:
                # A body of a frame already cycled without it (later than the partial
                # wait): at once, triggered by its own arrival, not counted again.
                return self._last_ns
            if now_ns - self._first_ns >= self.partial_wait_ns:
                self.partial_frames += 1
                return self._first_ns + self.partial_wait_ns
        deadline = self._last_cycle_ns + self.watchdog_ns
        return deadline if now_ns >= deadline else None

    def deadline_ns(self) -> int:
        """When :meth:`due` next turns due with no more poses: the watchdog, or the
        partial wait of a frame that has begun."""
        t = self._last_cycle_ns + self.watchdog_ns
        if self._seq is not None and self._seen:
            t = min(t, self._first_ns + self.partial_wait_ns)
        return t

    def timeout_s(self, now_ns: int) -> float:
        return max(0.0, (self.deadline_ns() - now_ns) / 1e9)

    def take(self, now_ns: int) -> list[MocapPose]:
        out, self._buf = self._buf, []
        self.arrivals, self._arrivals = self._arrivals, []
        if self._seen:
            self._taken_seq = self._seq
        self._seen = set()
        self._last_cycle_ns = now_ns
        return out


class Gcs:
    """The GCS's wiring, one object per run; :meth:`run` is the loop: the station driver
    (:class:`~gcs.processes.driver.StationDriver`) on the wall clock, over Zenoh and
    MAVLink, clocked by mocap frames (or a timer).

    Every way the loop can end is a landing: a stop signal, ``--duration``, the
    viewer's Stop or a failsafe puts the mission into its shutdown (UGV halted, every
    airborne UAV landed in place), and the loop ends once the mission is over (done or
    aborted) or, at the latest, after the landing's timeout. Only a second signal
    (:attr:`StopRequest.force`) ends it at once, and even then each UAV is handed to its
    autopilot's own landing and the UGV commanded to rest on the way out.
    """

    def __init__(self, cfg: Config, *, out_dir: pathlib.Path, viewer: bool = False) -> None:
        self.cfg = cfg
        self.out_dir = out_dir
        self.viewer_enabled = viewer
        self.station = Station(cfg)
        self.driver: StationDriver | None = None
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
        self._poses: MocapPoses | None = None

    @property
    def acc(self):
        return self.driver.acc if self.driver is not None else None

    def run(self, *, stop: threading.Event, duration_s: float | None = None) -> GcsResult:
        cfg = self.cfg
        key = signing_key_from_config(cfg.mavlink)
        force = getattr(stop, "force", None) or threading.Event()
        links: dict[str, MavlinkLink] = {}
        rec = RunRecorder(self.out_dir)
        wall0 = time.monotonic()
        loop = FixedRateLoop(cfg.rates.gcs_hz) if cfg.rates.gcs_trigger == "timer" else CycleStats()
        trace = Trace("gcs")
        t_end_phase: float | None = None
        t_shutdown: float | None = None
        t = time.monotonic()
        driver: StationDriver | None = None
        run_logs: list = []  # run.mcap (gcs.adapters.mcap_log), closed in the finally
        old_switch_s = sys.getswitchinterval()
        sys.setswitchinterval(min(old_switch_s, GIL_SWITCH_INTERVAL_S))
        # Made before the session and the links, started when they are up: their threads
        # and the loop run under [realtime] priority, the setup does not.
        rt = Realtime(cfg.realtime.priority, prog="tandem gcs", cpu_dma_latency_us=cfg.realtime.cpu_dma_latency_us)
        try:
            # With [mocap.source] backend = "motioncapture": tandem mocap-bridge as a
            # restarted child, inside the session it publishes to (stopped before it closes).
            with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="gcs") as bus, \
                    mocap_bridge_for(cfg, self.out_dir):
                k = bus.keys
                ugv = cfg.ugv.name
                bodies = [ugv, *(f.name for f in cfg.team.followers)]
                # Every pose is stamped with its arrival on our clock (the estimator judges
                # freshness and future stamps by it), and the loop waits on them, on either
                # trigger (a timer-driven GCS once read plain channels, arrival 0: every pose
                # was "from the future" and rejected).
                poses = bus.mocap_poses(bodies, depth=16 * len(bodies))
                self._poses = poses
                gate = FrameGate(
                    bodies,
                    partial_wait_ns=_PARTIAL_FRAME_WAIT_NS,
                    watchdog_ns=int(1.5e9 / cfg.rates.gcs_hz),
                )
                ugv_link = make_ugv_link(cfg, bus, signing_key=key, out_dir=self.out_dir)
                status_pub = bus.publisher(k.gcs_status(), GcsStatus)
                for f in cfg.team.followers:
                    link = MavlinkLink.for_vehicle(
                        f.mavlink, sysid=f.sysid, name=f.name, mavlink_cfg=cfg.mavlink, signing_key=key,
                        flavour=cfg.mavlink.flavour, tlog_path=self.out_dir / f"{f.name}.tlog",
                    )
                    links[f.name] = link.__enter__()
                run_logs = run_loggers(self.out_dir, cfg, planned=self.station.path, background=True)
                self.driver = driver = StationDriver(
                    cfg, uavs=links, ugv=ugv_link, truth=ZenohTruth(bus), recorder=rec, station=self.station,
                    loggers=run_logs,
                )
                if self.viewer_enabled:
                    with normal_scheduling():  # its import and its web server's threads
                        self._start_viewer(rec)
                scheduling = rt.start()
                ready(f"gcs up: {len(links)} UAV link(s), run folder {self.out_dir}")
                rec.event(time.monotonic(), "start", {"followers": list(links), "ugv": ugv, "scheduling": scheduling,
                                                      "cpu_dma_latency": rt.cpu_latency.outcome})
                mission = self.station.mission
                # Decimated by time: mocap-triggered cycles run at the mocap rate, not gcs_hz.
                status_period_ns, last_status_ns = int(1e9 / _STATUS_HZ), 0
                viewer_period_ns, last_frame_ns = int(1e9 / 33.0), 0
                # The landing's own timeout, and a margin for the last acks.
                shutdown_limit_s = cfg.mission.landing_timeout_s + 5.0
                waiting_said = False
                while not force.is_set():
                    if cfg.rates.gcs_trigger == "mocap":
                        # Cycle the moment a whole frame is in (latency), or on the
                        # watchdog when frames stop (the failsafes must still run).
                        got = poses.take()
                        while True:
                            now_ns = time.monotonic_ns()
                            for a, p in got:
                                gate.offer(p, a)
                            trigger_ns = gate.due(now_ns)
                            if trigger_ns is not None or force.is_set():
                                break
                            if _pump_one(run_logs):
                                got = poses.take()
                                continue  # run.mcap is written here, while no frame is due
                            got = poses.wait(gate.deadline_ns())
                        samples = gate.take(now_ns)
                        arrival = {id(p): a for p, a in zip(samples, gate.arrivals)}
                    else:
                        for lg in run_logs:
                            lg.pump(lg.pending)
                        # To the tick, taking each pose as it comes (stamped on arrival).
                        tick_ns = loop.next_deadline()
                        got = poses.take()
                        while time.monotonic_ns() < tick_ns and not force.is_set():
                            got.extend(poses.wait(tick_ns))
                        trigger_ns = tick_ns
                        samples = [p for _, p in got]
                        arrival = {id(p): a for a, p in got}
                    begin_ns = loop.begin(trigger_ns)
                    now_ns = time.monotonic_ns()
                    t = now_ns / 1e9
                    # --- stop requests: each one a safe shutdown, never an exit in the air
                    if t_shutdown is None:
                        reason = None
                        if stop.is_set():
                            reason = "stop signal"
                        elif duration_s is not None and time.monotonic() - wall0 >= duration_s:
                            reason = f"--duration {duration_s:g} s reached"
                        if reason is not None:
                            t_shutdown = t
                            mission.request_shutdown(t, reason)
                            print(f"gcs: {reason}: landing, then exiting (again to force)", flush=True)
                    # --- the cycle
                    pose_samples = []
                    for p in samples:  # only our bodies' (MocapPoses drops the rest)
                        a = arrival.get(id(p), now_ns)
                        self._raw[p.body] = p
                        self._rate[p.body].append(a)
                        pose_samples.append(PoseSample(p.body, p.t_ns, p.seq, p.position_m, p.quaternion_wxyz,
                                                       p.tracking_valid, a))
                    out = driver.cycle(t, pose_samples)
                    for ev in out.events:
                        if ev.kind == "phase":
                            print(f"gcs: phase {ev.data['from']} -> {ev.data['to']}"
                                  + (f" ({ev.data['reason']})" if "reason" in ev.data else ""), flush=True)
                        elif ev.kind == "failsafe":
                            print(f"gcs: failsafe {ev.data['kind']}: {ev.data['detail']}", flush=True)
                    if trace.enabled:
                        frame_seq = max((p.seq for p in samples), default=-1)
                        trace("cycle", frame_seq, ugv_link.seq,
                              time.monotonic_ns(), *(links[f.name].last_setpoint_seq for f in cfg.team.followers))
                        # Where a frame's time goes inside the GCS (tandem bench's stage split):
                        # its completing arrival, the cycle's start, the first UAV setpoint sent.
                        first = links[cfg.team.followers[0].name] if cfg.team.followers else None
                        trace("stage", frame_seq, trigger_ns or 0, begin_ns,
                              first.last_setpoint_ns if first is not None else 0)
                    loop.end()
                    # --- after the cycle's outputs are on the wire
                    if self.viewer is not None:
                        # Frames at ~33 Hz, not every cycle: the page draws at 30 Hz and
                        # composing a frame is the priciest thing the viewer asks of us.
                        if now_ns - last_frame_ns >= viewer_period_ns:
                            last_frame_ns = now_ns
                            self.viewer.update(self._viewer_frame(t, out, links, ugv_link.ugv_status(now_ns).alive, loop))
                        for action in self.viewer.take_requests():
                            rec.event(t, "operator", {"button": action})
                            if action == "start":
                                mission.request_start(t)
                            elif action == "land":
                                mission.request_land(t)
                            elif action == "stop":
                                mission.request_shutdown(t, "operator stop")
                                t_shutdown = t_shutdown or t
                    if t - self._stats_t >= 1.0:
                        # Percentiles are O(history): once a second, off the next wake-up's path.
                        self._stats_t = t
                        # A wrong or duplicated sysid (the link's refusal): never fly it, stop.
                        refused = next((r for lk in links.values() if (r := lk.refusal)), None)
                        if refused is not None and t_shutdown is None:
                            t_shutdown = t
                            print(f"gcs: refused: {refused}", flush=True)
                            mission.request_shutdown(t, f"refused: {refused}")
                        self._loop_stats = loop.stats()
                        if out.phase == Phase.PREFLIGHT and not waiting_said and t - self._t_start_s > 5.0:
                            waiting_said = True
                            print("gcs: waiting in preflight for " + self._preflight_missing(t, links, ugv_link, now_ns),
                                  flush=True)
                    if now_ns - last_status_ns >= status_period_ns:
                        last_status_ns = now_ns
                        self._publish_status(status_pub, now_ns, out, {n: l.uav_status() for n, l in links.items()},
                                             ugv_link.ugv_status(now_ns).alive)
                    if out.phase in (Phase.DONE, Phase.ABORTED):
                        if t_end_phase is None:
                            t_end_phase = t
                        elif t - t_end_phase >= _LINGER_S:
                            break
                    if t_shutdown is not None and t - t_shutdown > shutdown_limit_s:
                        rec.event(t, "stopped", {"reason": "shutdown took too long; autopilots land on their own"})
                        break
                if force.is_set():
                    rec.event(time.monotonic(), "stopped", {"reason": "forced"})
                    # Forced out: still leave every UAV in its autopilot's own landing.
                    handles = [link.land() for link in links.values()
                               if (st := link.uav_status()).connected and st.armed and not st.landed]
                    deadline = time.monotonic() + 1.0  # the acks, briefly: forced means now
                    for h in handles:
                        h.wait(max(0.0, deadline - time.monotonic()))
                # Leave the UGV braking, not coasting on its last command.
                driver.halt_ugv(time.monotonic_ns())
                if mission.shutdown_reason is not None:
                    rec.event(t, "stopped", {"reason": mission.shutdown_reason})
                time.sleep(0.05)  # let the last commands leave before the sockets close
        finally:
            rt.restore()
            sys.setswitchinterval(old_switch_s)
            trace.close()
            for link in links.values():
                link.close()
            if self.viewer is not None:
                self.viewer.close()
            wall = time.monotonic() - wall0
            stats = loop.stats()
            counters = self._counters()
            if driver is not None:
                sim_t = (t - driver.t_first_active_s) if driver.t_first_active_s is not None else 0.0
                metrics = driver.finish(sim_time_s=sim_t, wall_time_s=wall,
                                        extra={"gcs_loop": stats, "counters": counters,
                                               "stop_reason": self._final_reason()})
            else:
                metrics = {}
            for lg in run_logs:
                lg.close()
            rec.close()
        return GcsResult(self.station.mission.completed, metrics, self.out_dir, stats, counters)

    # --- pieces of the loop --------------------------------------------------------

    def _final_reason(self) -> str:
        """Why the run ended, in one line (metrics.json ``stop_reason``)."""
        m = self.station.mission
        if m.completed:
            return "completed"
        if m.shutdown_reason is not None:
            return m.shutdown_reason
        if m.failsafes:
            f = m.failsafes[0]
            return f"failsafe {f['kind']}: {f['detail']}"
        return f"ended in {m.phase}"

    def _counters(self) -> dict:
        """Malformed and rejected input, per source (metrics.json ``counters``)."""
        st = self.station
        return {
            "mocap_malformed": dict(self._poses.malformed) if self._poses is not None else {},
            "mocap_foreign": self._poses.foreign if self._poses is not None else 0,
            "mocap_rejected": st.mocap_rejected,
            "mocap_unknown_body": st.mocap_unknown,
            "estimators": {n: dict(e.counters) for n, e in st.estimators.items()},
        }

    def _preflight_missing(self, t: float, links, ugv_link, now_ns: int) -> str:
        """What preflight still waits for, in words an operator can act on."""
        missing = []
        for b, est in self.station.estimators.items():
            if not est.estimate(t).healthy:
                missing.append(f"mocap of {b}")
        for n, link in links.items():
            if not link.uav_status().connected:
                missing.append(f"{n}'s heartbeat at {link.url if hasattr(link, 'url') else '?'}")
        if not ugv_link.ugv_status(now_ns).alive:
            missing.append(f"{self.cfg.ugv.name} alive on its {self.cfg.ugv.link} link ({_UGV_ALIVE[self.cfg.ugv.link]})")
        return ", ".join(missing) or "the operator's Start"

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
        self.viewer = Viewer(self.cfg, self.station)
        rec.event(time.monotonic(), "viewer", {"url": self.viewer.url})
        print(f"viewer: {self.viewer.url}", flush=True)


def _pump_one(loggers) -> bool:
    """Write one queued item of a background run log (run.mcap); False when none waits.
    The loop calls it between frames: the log's encoding and writing never runs beside
    a cycle (a writer thread did, and took the GIL each time the cycle released it)."""
    for lg in loggers:
        if lg.pump(1):
            return True
    return False


def cmd_gcs(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = load_config_or_exit(args.config, prog="tandem gcs", overrides=viewer_overrides(args))
    out = args.out or default_run_dir()
    gcs = Gcs(cfg, out_dir=out, viewer=cfg.viewer.enabled and not args.no_viewer)
    try:
        res = gcs.run(stop=install_stop_signals(), duration_s=args.duration)
    except Exception as exc:  # an endpoint that cannot be opened: one line, not a traceback
        key = _endpoint_key(cfg, str(exc))
        if key is None:
            raise
        print(f"tandem gcs: cannot open {key}: {str(exc).splitlines()[0][:300]}", file=sys.stderr, flush=True)
        return 2
    return 0 if res.completed else 1


def _endpoint_key(cfg: Config, message: str) -> str | None:
    """The config key behind an endpoint that failed to open (a port in use, an address
    not on this host), or None for any other error."""
    if "Address already in use" not in message and "Cannot assign requested address" not in message \
            and "Can not create a new TCP listener" not in message:
        return None
    for ep in cfg.zenoh.gcs_listen:
        if ep.split("/", 1)[-1] in message:
            return f"zenoh.gcs_listen {ep}"
    if f":{cfg.viewer.port}" in message or "viewer" in message.lower():
        return f"viewer.port {cfg.viewer.port}"
    return "an endpoint of the config (zenoh.gcs_listen, viewer.port or a follower's mavlink)"
