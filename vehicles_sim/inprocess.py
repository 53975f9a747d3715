"""``tandem simulate``: the whole team in one process, on a simulated clock.

The station driver that ``tandem gcs`` runs (:class:`gcs.processes.driver.StationDriver`)
is driven here by the same simulated vehicles the vehicle processes run
(:class:`vehicles_sim.uav.SimUav`: quadrotor + PX4-like autopilot with its failsafes;
:class:`vehicles_sim.ugv.SimUgv`: bicycle + deadman), through in-process links that
stand where MAVLink and Zenoh stand in the stack: the quadrotor's RK4 at
``physics_hz``, the autopilot at ``attitude_hz``, the GCS at ``gcs_hz`` or on each
mocap frame, mocap frames at their rate arriving after their latency. Nothing here
reads the wall clock except to report the real-time factor, so a seed gives the same
metrics every time.
"""

from __future__ import annotations

import heapq
import math
import pathlib
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs.config import Config
from gcs.core.control.fuzzy import FuzzyDesign, design_for
from gcs.core.control.position import AttitudeTarget, PositionReference
from gcs.core.frames import quat_from_euler
from gcs.core.interfaces import DriveCommand, TruthState, UavStatus, UgvStatus
from gcs.core.metrics import MetricsAccumulator
from gcs.core.mission import Phase
from gcs.core.station import Station
from gcs.adapters.schemas import DriveCmd
from gcs.processes.driver import PoseSample, StationDriver
from vehicles_sim.autopilot.commander import MAIN_OFFBOARD, AttitudeSetpoint, Nav, PositionSetpoint
from vehicles_sim.models.bicycle import BODY_HEIGHT_M as UGV_BODY_HEIGHT_M
from vehicles_sim.models.mocap import MocapModel, MocapSample
from vehicles_sim.params import mocap_params
from vehicles_sim.uav import SimUav
from vehicles_sim.ugv import SimUgv


class InProcessUav:
    """A :class:`~gcs.core.interfaces.UavLink` straight into a :class:`SimUav`'s
    autopilot: what a MAVLink frame would carry, handed over at the vehicle's clock."""

    def __init__(self, uav: SimUav) -> None:
        self.uav = uav
        self.ap = uav.ap

    def uav_status(self) -> UavStatus:
        ap = self.ap
        nav = ap.nav
        # ap.landed is what landed_state reports as ON_GROUND (EXTENDED_SYS_STATE).
        return UavStatus(True, ap.armed, nav == Nav.OFFBOARD, ap.landed, nav.name)

    def send_attitude_target(self, target: AttitudeTarget) -> bool:
        q = quat_from_euler(target.roll_rad, target.pitch_rad, target.yaw_rad)
        sp = AttitudeSetpoint(q, (None, None, target.yaw_rate_radps), target.thrust)
        return self.ap.attitude_setpoint(self.uav.t_s, sp)

    def send_position_target(self, ref: PositionReference) -> bool:
        sp = PositionSetpoint(ref.position_m, ref.velocity_mps, ref.accel_mps2, ref.yaw_rad, None)
        return self.ap.position_setpoint(self.uav.t_s, sp)

    def send_vision_pose(self, t_ns: int, position_m: Sequence[float], quaternion_wxyz: Sequence[float]) -> bool:
        return self.ap.vision(self.uav.t_s, stamp_s=t_ns / 1e9, position_m=position_m, quaternion_wxyz=quaternion_wxyz)

    def set_mode_offboard(self):
        return self.ap.set_mode(self.uav.t_s, MAIN_OFFBOARD)

    def arm(self):
        return self.ap.arm(self.uav.t_s)

    def disarm(self):
        return self.ap.disarm(self.uav.t_s)

    def land(self):
        return self.ap.land(self.uav.t_s)


class InProcessUgv:
    """A :class:`~gcs.core.interfaces.UgvLink` into a :class:`SimUgv`: each drive
    command arrives as a DriveCmd would, and the car's own deadman judges it."""

    def __init__(self, ugv: SimUgv, *, valid_for_ms: int) -> None:
        self.ugv = ugv
        self.valid_for_ms = valid_for_ms
        self._seq = 0

    def send_drive(self, t_ns: int, cmd: DriveCommand) -> None:
        self._seq += 1
        self.ugv.on_command(
            DriveCmd(t_ns=t_ns, seq=self._seq, speed_mps=cmd.speed_mps, steer_rad=cmd.steer_rad,
                     valid_for_ms=self.valid_for_ms),
            t_ns,
        )

    def ugv_status(self, now_ns: int) -> UgvStatus:
        return UgvStatus(alive=True, speed_mps=self.ugv.model.speed_mps)


class InProcessTruth:
    def __init__(self, ugv_name: str, ugv: SimUgv, uavs: dict[str, SimUav]) -> None:
        self.ugv_name, self.ugv, self.uavs = ugv_name, ugv, uavs

    def truth(self) -> dict[str, TruthState]:
        m = self.ugv.model
        c, s = math.cos(m.yaw_rad), math.sin(m.yaw_rad)
        out = {
            self.ugv_name: TruthState(
                (m.x_m, m.y_m, UGV_BODY_HEIGHT_M), (0.0, 0.0, m.yaw_rad), (m.speed_mps * c, m.speed_mps * s, 0.0),
                m.yaw_rate_radps,
            )
        }
        for name, u in self.uavs.items():
            q = u.quad
            out[name] = TruthState(q.position_m, q.rpy_rad(), q.velocity_mps, q.rates_radps[2])
        return out


@dataclass
class SimResult:
    metrics: dict
    events: list[dict]
    completed: bool
    accumulator: MetricsAccumulator
    station: Station
    counters: dict = field(default_factory=dict)
    uavs: dict[str, SimUav] = field(default_factory=dict)
    ugv: SimUgv | None = None


def simulate(
    cfg: Config,
    *,
    seed: int | None = None,
    out_dir: str | pathlib.Path | None = None,
    design: FuzzyDesign | None = None,
    cycle_ns: list[int] | None = None,
    on_cycle=None,
    progress=None,
) -> SimResult:
    """Run the scenario of ``cfg`` to its end (done, aborted or timed out).

    ``cycle_ns``, when given, receives the compute time of every GCS cycle, for the
    benchmark. ``on_cycle(t_s, out, uavs, ugv)``, when given, runs after every GCS
    cycle (a test's fault injection: it may act on the vehicles). ``progress(t_s,
    expected_s, phase)``, when given, is called once per simulated second (a progress
    bar).
    """
    seed = cfg.sim.seed if seed is None else seed
    # The in-process links hand setpoints to the autopilot without MAVLink, so there is
    # no ArduPilot handshake (EKF origin, GUID_OPTIONS) to fly: say so rather than fly
    # PX4 under an ArduPilot name. `tandem run` / `tandem sim` fly that flavour.
    other = [f.name for f in cfg.team.followers if getattr(f, "autopilot", "px4") != "px4"]
    if other:
        warnings.warn(f"tandem simulate flies {', '.join(other)} with the PX4 flavour in process; "
                      "autopilot = \"ardupilot\" is flown by tandem run and tandem sim", stacklevel=2)
    ss = np.random.SeedSequence(seed)
    n_uav = len(cfg.team.followers)
    ss_mocap, *ss_uavs = ss.spawn(1 + n_uav)
    design = design or design_for(cfg)
    # The real-time factor is the simulation's own: the LMI synthesis before it is a
    # one-off measured on its own (``tandem gains``, ``tandem bench``).
    wall0 = time.perf_counter()

    r = cfg.rates
    dt = 1.0 / r.physics_hz
    n_gcs = round(r.physics_hz / r.gcs_hz)
    n_ugv = round(r.physics_hz / r.ugv_hz)

    ugv = SimUgv(cfg, now_ns=0)
    uavs = {f.name: SimUav(cfg, f.name, t0_s=0.0, seed=ss_uavs[i], design=design)
            for i, f in enumerate(cfg.team.followers)}
    links = {name: InProcessUav(u) for name, u in uavs.items()}
    recorder = None
    loggers: list = []
    if out_dir is not None:
        from gcs.adapters.mcap_log import run_loggers
        from gcs.adapters.recorder import RunRecorder

        recorder = RunRecorder(out_dir)
        loggers = run_loggers(out_dir, cfg)  # run.mcap (off with TANDEM_MCAP=0)
    driver = StationDriver(
        cfg,
        uavs=links,
        ugv=InProcessUgv(ugv, valid_for_ms=cfg.ugv.command_valid_for_ms),
        truth=InProcessTruth(cfg.ugv.name, ugv, uavs),
        recorder=recorder,
        loggers=loggers,
    )
    station = driver.station
    mocap = MocapModel(mocap_params(cfg), rng=np.random.default_rng(ss_mocap))
    direct_vision = cfg.mavlink.vision_path == "direct"
    vision_period_ns = int(1e9 / cfg.mavlink.vision_hz)
    last_vision_ns = {name: -(1 << 62) for name in uavs}

    pending: list[tuple[float, int, list[MocapSample]]] = []  # frames, arrival-ordered heap
    mocap_period = mocap.period_s
    next_mocap = 0.0
    frame_no = 0
    by_mocap = r.gcs_trigger == "mocap"
    # With frames clocking the GCS, a cycle still runs when they stop (failsafes).
    watchdog_steps = int(1.5 * n_gcs)
    last_cycle_k = -watchdog_steps
    timeout_steps = int(math.ceil((cfg.mission.timeout_s + 5.0) * r.physics_hz))
    m, h = cfg.mission, max(f.height_m for f in cfg.team.followers)
    # What the scenario should take: arming, climb, hover, join, the trajectory, hold, landing.
    expected_s = (1.0 + h / cfg.uav.takeoff_speed_mps + m.hover_s + m.join_s + m.settle_s
                  + station.profile.duration_s + m.stop_hold_s + h / cfg.uav.land_speed_mps + 2.0)
    next_progress = 0.0
    uav_steps = [u.step for u in uavs.values()]
    k = 0
    try:
        while k <= timeout_steps:
            t = k * dt
            if t >= next_mocap - 1e-12:
                next_mocap += mocap_period
                frame_no += 1
                car = ugv.model
                bodies = {cfg.ugv.name: ((car.x_m, car.y_m, UGV_BODY_HEIGHT_M), quat_from_euler(0.0, 0.0, car.yaw_rad))}
                for name, u in uavs.items():
                    bodies[name] = (u.quad.position_m, u.quad.quaternion_wxyz)
                samples = mocap.frame(t, bodies)
                if samples:
                    heapq.heappush(pending, (samples[0].t_arrival_s, frame_no, samples))
            if by_mocap:
                gcs_now = (bool(pending) and pending[0][0] <= t) or k - last_cycle_k >= watchdog_steps
            else:
                gcs_now = k % n_gcs == 0
            if gcs_now:
                last_cycle_k = k
                arrived: list[PoseSample] = []
                while pending and pending[0][0] <= t:
                    _, seq, frame = heapq.heappop(pending)
                    for smp in frame:
                        arrived.append(PoseSample(smp.body, int(round(smp.t_exposure_s * 1e9)), seq, smp.position_m,
                                                  smp.quaternion_wxyz, smp.tracking_valid,
                                                  int(round(smp.t_arrival_s * 1e9))))
                if direct_vision:
                    # The mocap source's own link to each autopilot (vision_path "direct").
                    for p in arrived:
                        if p.body in links and p.tracking_valid and p.t_ns - last_vision_ns[p.body] >= vision_period_ns:
                            last_vision_ns[p.body] = p.t_ns
                            links[p.body].send_vision_pose(p.t_ns, p.position_m, p.quaternion_wxyz)
                c0 = time.perf_counter_ns() if cycle_ns is not None else 0
                out = driver.cycle(t, arrived)
                if cycle_ns is not None:
                    cycle_ns.append(time.perf_counter_ns() - c0)
                if on_cycle is not None:
                    on_cycle(t, out, uavs, ugv)
                if progress is not None and t >= next_progress:
                    next_progress += 1.0
                    progress(t, expected_s, str(out.phase))
                if out.phase in (Phase.DONE, Phase.ABORTED):
                    break
            if k % n_ugv == 0:
                ugv.step(int(round(t * 1e9)))
            for step in uav_steps:
                step()
            k += 1
        metrics = driver.finish(sim_time_s=k * dt, wall_time_s=time.perf_counter() - wall0)
        counters = {
            "mocap_dropped": mocap.dropped,
            "mocap_outliers": mocap.outliers,
            "mocap_rejected": station.mocap_rejected,
            "setpoints_rejected": sum(u.ap.setpoints_rejected for u in uavs.values()),
        }
        return SimResult(metrics, driver.events, driver.completed, driver.acc, station, counters, uavs, ugv)
    finally:
        for lg in loggers:
            lg.close()
        if recorder is not None:
            recorder.close()
