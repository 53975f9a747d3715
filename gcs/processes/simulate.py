"""``tandem simulate``: the whole team in one process, on a simulated clock.

The same :class:`~gcs.core.station.Station` that the distributed GCS runs is driven here by
the vehicle models of ``vehicles_sim`` at the rates and delays of the real stack: the
quadrotor's RK4 at ``physics_hz``, the onboard fuzzy attitude loop at ``attitude_hz``,
the GCS at ``gcs_hz``, mocap frames at their rate arriving after their latency. Nothing
here reads the wall clock except to report the real-time factor, so a seed gives the
same metrics every time.
"""

from __future__ import annotations

import heapq
import math
import pathlib
import time
from dataclasses import dataclass, field

import numpy as np

from gcs.config import Config
from gcs.core.control.fuzzy import FuzzyAttitudeController, FuzzyDesign
from gcs.core.frames import quat_from_euler
from gcs.core.metrics import MetricsAccumulator, metrics_document
from gcs.core.mission import Phase
from gcs.core.station import Station, UavStatus, UgvStatus, formation_params
from vehicles_sim.autopilot.flight_controller import FlightController
from vehicles_sim.models.noise import BlockStream, normal_stream
from vehicles_sim.models.bicycle import BODY_HEIGHT_M as UGV_BODY_HEIGHT_M
from vehicles_sim.models.bicycle import Bicycle
from vehicles_sim.models.mocap import MocapModel, MocapSample
from vehicles_sim.models.quadrotor import Quadrotor
from vehicles_sim.models.wind import WindModel
from vehicles_sim.params import bicycle_params, design_for, mocap_params, quadrotor_params, wind_params


@dataclass
class _Uav:
    name: str
    quad: Quadrotor
    fc: FlightController
    wind: WindModel
    imu: BlockStream
    motor_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass
class SimResult:
    metrics: dict
    events: list[dict]
    completed: bool
    accumulator: MetricsAccumulator
    station: Station
    counters: dict = field(default_factory=dict)


def simulate(
    cfg: Config,
    *,
    seed: int | None = None,
    out_dir: str | pathlib.Path | None = None,
    design: FuzzyDesign | None = None,
    cycle_ns: list[int] | None = None,
) -> SimResult:
    """Run the scenario of ``cfg`` to its end (done, aborted or timed out).

    ``cycle_ns``, when given, receives the compute time of every GCS cycle (mocap
    fusion, mission, planning and control: what the station does per cycle), for the
    benchmark.
    """
    seed = cfg.sim.seed if seed is None else seed
    ss = np.random.SeedSequence(seed)
    n_uav = len(cfg.team.followers)
    rng_mocap, *rng_rest = (np.random.default_rng(s) for s in ss.spawn(1 + 2 * n_uav))
    design = design or design_for(cfg)
    # The real-time factor is the simulation's own: the LMI synthesis before it is a
    # one-off measured on its own (``tandem gains``, ``tandem bench``).
    wall0 = time.perf_counter()

    station = Station(cfg)
    path = station.path
    r = cfg.rates
    dt = 1.0 / r.physics_hz
    n_att = round(r.physics_hz / r.attitude_hz)
    n_gcs = round(r.physics_hz / r.gcs_hz)
    n_ugv = round(r.physics_hz / r.ugv_hz)

    u = cfg.ugv
    ugv = Bicycle(bicycle_params(cfg), x_m=u.start_m[0], y_m=u.start_m[1], yaw_rad=path.heading_at(0.0))
    plant = quadrotor_params(
        cfg.uav.airframe, mass_scale=cfg.sim.plant_mass_scale, inertia_scale=cfg.sim.plant_inertia_scale
    )
    believed = quadrotor_params(cfg.uav.airframe)
    wind = wind_params(cfg)
    uavs: list[_Uav] = []
    for i, f in enumerate(cfg.team.followers):
        uavs.append(
            _Uav(
                name=f.name,
                quad=Quadrotor(plant, position_m=(f.start_m[0], f.start_m[1], 0.0), yaw_rad=path.heading_at(0.0)),
                fc=FlightController(airframe=believed, attitude=FuzzyAttitudeController(design)),
                wind=WindModel(wind, rng=rng_rest[2 * i]),
                imu=normal_stream(rng_rest[2 * i + 1]),
            )
        )
    mocap = MocapModel(mocap_params(cfg), rng=rng_mocap)
    acc = MetricsAccumulator(path, formation_params(cfg), source="truth")
    events: list[dict] = []
    recorder = None
    if out_dir is not None:
        from gcs.adapters.recorder import RunRecorder

        recorder = RunRecorder(out_dir)

    pending: list[tuple[float, int, list[MocapSample]]] = []  # frames, arrival-ordered heap
    mocap_period = mocap.period_s
    next_mocap = 0.0
    frame_no = 0
    by_mocap = r.gcs_trigger == "mocap"
    # With frames clocking the GCS, a cycle still runs when they stop (failsafes).
    watchdog_steps = int(1.5 * n_gcs)
    last_cycle_k = -watchdog_steps
    drive_speed = drive_steer = 0.0
    imu_rate_sd = cfg.sim.imu_rate_noise_radps
    imu_att_sd = cfg.sim.imu_attitude_noise_rad
    timeout_steps = int(math.ceil((cfg.mission.timeout_s + 5.0) * r.physics_hz))
    phase = Phase.PREFLIGHT
    k = 0
    try:
        while k <= timeout_steps:
            t = k * dt
            if t >= next_mocap - 1e-12:
                next_mocap += mocap_period
                frame_no += 1
                bodies = {u.name: ((ugv.x_m, ugv.y_m, UGV_BODY_HEIGHT_M), quat_from_euler(0.0, 0.0, ugv.yaw_rad))}
                for uv in uavs:
                    bodies[uv.name] = (uv.quad.position_m, uv.quad.quaternion_wxyz)
                samples = mocap.frame(t, bodies)
                if samples:
                    heapq.heappush(pending, (samples[0].t_arrival_s, frame_no, samples))
            if by_mocap:
                gcs_now = (bool(pending) and pending[0][0] <= t) or k - last_cycle_k >= watchdog_steps
            else:
                gcs_now = k % n_gcs == 0
            if gcs_now:
                last_cycle_k = k
                statuses = {
                    uv.name: UavStatus(connected=True, armed=uv.fc.armed, offboard=uv.fc.offboard, landed=uv.quad.landed)
                    for uv in uavs
                }
                c0 = time.perf_counter_ns() if cycle_ns is not None else 0
                while pending and pending[0][0] <= t:
                    for smp in heapq.heappop(pending)[2]:
                        station.on_mocap(smp.body, smp.t_exposure_s, smp.position_m, smp.quaternion_wxyz)
                out = station.step(t, uavs=statuses, ugv=UgvStatus(alive=True, speed_mps=ugv.speed_mps))
                if cycle_ns is not None:
                    cycle_ns.append(time.perf_counter_ns() - c0)
                by_name = {uv.name: uv for uv in uavs}
                for req in out.requests:
                    fc = by_name[req.vehicle].fc
                    if req.action == "offboard":
                        fc.set_mode(t, "OFFBOARD")
                    elif req.action == "arm":
                        fc.arm(t)
                    elif req.action == "disarm":
                        fc.disarm(t)
                    elif req.action == "land":
                        fc.set_mode(t, "AUTO_LAND")
                for name, sp in out.setpoints.items():
                    if sp is not None:
                        by_name[name].fc.set_attitude_target(t, sp)
                drive_speed, drive_steer = out.drive.speed_mps, out.drive.steer_rad
                for ev in out.events:
                    row = {"t_s": round(ev.t_s, 6), "kind": ev.kind, **ev.data}
                    events.append(row)
                    if recorder is not None:
                        recorder.event(ev.t_s, ev.kind, ev.data)
                phase = out.phase
                if phase == Phase.COOPERATIVE:
                    c, s = math.cos(ugv.yaw_rad), math.sin(ugv.yaw_rad)
                    acc.add(
                        t,
                        ugv_xy_m=(ugv.x_m, ugv.y_m),
                        ugv_yaw_rad=ugv.yaw_rad,
                        ugv_velocity_mps=(ugv.speed_mps * c, ugv.speed_mps * s),
                        ugv_yaw_rate_radps=ugv.yaw_rate_radps,
                        s_ref_m=out.ugv_s_ref_m,
                        uavs={uv.name: (uv.quad.position_m, uv.quad.rpy_rad()) for uv in uavs},
                    )
                if recorder is not None:
                    recorder.telemetry(_telemetry_row(t, out, ugv, uavs))
                if phase in (Phase.DONE, Phase.ABORTED):
                    break
            if k % n_ugv == 0:
                ugv.step(dt * n_ugv, speed_cmd_mps=drive_speed, steer_cmd_rad=drive_steer)
            for uv in uavs:
                q = uv.quad
                if k % n_att == 0:
                    roll, pitch, yaw = q.rpy_rad()
                    p, qq, rr = q.rates_radps
                    n = uv.imu.take
                    uv.motor_cmd = uv.fc.update(
                        t,
                        rpy_rad=(roll + imu_att_sd * n(), pitch + imu_att_sd * n(), yaw + imu_att_sd * n()),
                        rates_radps=(p + imu_rate_sd * n(), qq + imu_rate_sd * n(), rr + imu_rate_sd * n()),
                    )
                q.step(dt, uv.motor_cmd, uv.wind.step(dt))
            k += 1
        sim_time = k * dt
        completed = phase == Phase.DONE
        metrics = metrics_document(
            acc,
            completed=completed,
            sim_time_s=sim_time,
            wall_time_s=time.perf_counter() - wall0,
            failsafes=station.mission.failsafes,
        )
        counters = {
            "mocap_dropped": mocap.dropped,
            "mocap_outliers": mocap.outliers,
            "mocap_rejected": station.mocap_rejected,
            "nonfinite_setpoints": sum(uv.fc.nonfinite_setpoints for uv in uavs),
        }
        if recorder is not None:
            from gcs.adapters.report import write_report

            recorder.write_json("metrics.json", metrics)
            write_report(recorder.dir / "report.png", path=path, series=acc.series, metrics=metrics)
        return SimResult(metrics, events, completed, acc, station, counters)
    finally:
        if recorder is not None:
            recorder.close()


def _telemetry_row(t: float, out, ugv: Bicycle, uavs: list[_Uav]) -> dict:
    row = {
        "t_s": round(t, 4),
        "phase": str(out.phase),
        "ugv": [round(ugv.x_m, 4), round(ugv.y_m, 4), round(ugv.yaw_rad, 4), round(ugv.speed_mps, 4)],
        "drive": [round(out.drive.speed_mps, 4), round(out.drive.steer_rad, 4)],
    }
    for uv in uavs:
        p = uv.quad.position_m
        rpy = uv.quad.rpy_rad()
        row[uv.name] = [round(v, 4) for v in (*p, *rpy)]
    return row
