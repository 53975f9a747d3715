"""The one station driver: ingest -> step -> act -> record, on either clock.

``tandem simulate`` calls :meth:`StationDriver.cycle` from its simulated clock with
in-process links (vehicles_sim/inprocess.py); ``tandem gcs`` from the wall clock with
the Zenoh and MAVLink adapters. What a cycle does is written once, here:

1. ingest: each pose sample into the station's estimators (sender's stamp, our arrival
   time, frame seq), noting which UAV poses to forward as vision;
2. step: the links' status into :meth:`Station.step`;
3. act: requests through :func:`gcs.core.interfaces.dispatch`, the UGV's drive
   command (first: its path on is the longer one, see :meth:`StationDriver._act`), each
   UAV's setpoint (attitude, or the position reference for an autopilot that runs its
   own position loop), then vision (after the setpoints: vision is not on the mocap ->
   setpoint path);
4. record: events, one telemetry row (``tandem.telemetry.v1``), and the tracking
   errors during the cooperative phase, from truth when the simulation gives it.

:meth:`StationDriver.finish` writes metrics.json and report.png.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import NamedTuple

from gcs.adapters.recorder import event_row
from gcs.config import Config
from gcs.core.frames import euler_from_quat
from gcs.core.interfaces import DriveCommand, TruthSource, TruthState, UavLink, UgvLink, dispatch
from gcs.core.metrics import MetricsAccumulator, metrics_document
from gcs.core.mission import Event, Phase
from gcs.core.station import Station, StationOutput, formation_params

log = logging.getLogger("tandem.driver")

TELEMETRY_SCHEMA = "tandem.telemetry.v1"


class PoseSample(NamedTuple):
    """One body's pose from one mocap frame, as it reached the GCS."""

    body: str
    t_ns: int
    """Mid-exposure time, the sender's stamp (checked against ``arrival_ns``, never trusted alone)."""
    seq: int
    position_m: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]
    tracking_valid: bool
    arrival_ns: int
    """When it reached us, on our clock."""


def _r(v: float, nd: int = 4) -> float:
    return round(v, nd)


class StationDriver:
    """Step signature: ``cycle(t_s, samples) -> StationOutput`` once per GCS cycle."""

    def __init__(
        self,
        cfg: Config,
        *,
        uavs: Mapping[str, UavLink],
        ugv: UgvLink,
        truth: TruthSource | None = None,
        recorder=None,
        station: Station | None = None,
        loggers: Sequence = (),
    ) -> None:
        self.cfg = cfg
        self.station = station or Station(cfg)
        self.uavs = uavs
        self.ugv = ugv
        self.truth = truth
        self.recorder = recorder
        self.loggers = list(loggers)
        """Extra run logs (e.g. MCAP): each gets ``cycle(t_s, samples, out, row)`` after
        every cycle and ``event(ev)`` for every mission event; the caller closes them."""
        self.acc = MetricsAccumulator(self.station.path, formation_params(cfg), source="truth")
        self.position_mode = cfg.mavlink.setpoint_mode == "position"
        # With vision_path "direct" the mocap source feeds each autopilot itself.
        self.forward_vision = cfg.mavlink.vision_path == "gcs"
        self._vision_period_ns = int(1e9 / cfg.mavlink.vision_hz)
        self._last_vision_ns: dict[str, int] = {n: -(1 << 62) for n in uavs}
        self.events: list[dict] = []
        self.out: StationOutput | None = None
        self.t_first_active_s: float | None = None
        """When the mission left PREFLIGHT (the run's own clock starts there)."""
        self.t_end_s: float | None = None
        """When the mission reached DONE or ABORTED."""
        self.latest_truth: dict[str, TruthState] = {}

    # --- the cycle -------------------------------------------------------------------

    def cycle(self, t_s: float, samples: Sequence[PoseSample]) -> StationOutput:
        now_ns = int(round(t_s * 1e9))
        st = self.station
        vision: list[PoseSample] = []
        for p in samples:
            ok = st.on_mocap(
                p.body,
                p.t_ns / 1e9,
                p.position_m,
                p.quaternion_wxyz,
                tracking_valid=p.tracking_valid,
                arrival_s=p.arrival_ns / 1e9,
                seq=p.seq,
            )
            if ok and self.forward_vision and p.body in self.uavs:
                last = self._last_vision_ns[p.body]
                if p.t_ns - last >= self._vision_period_ns:
                    # Advance by the period (resync after a gap) so the rate sent is
                    # vision_hz, not the mocap rate divided by a whole number.
                    nxt = last + self._vision_period_ns
                    self._last_vision_ns[p.body] = nxt if p.t_ns - nxt < self._vision_period_ns else p.t_ns
                    vision.append(p)
        status = {n: link.uav_status() for n, link in self.uavs.items()}
        out = st.step(t_s, uavs=status, ugv=self.ugv.ugv_status(now_ns))
        self._act(out, now_ns)
        for p in vision:
            self.uavs[p.body].send_vision_pose(p.t_ns, p.position_m, p.quaternion_wxyz)
        row = self._record(t_s, out)
        if self.loggers:
            for lg in self.loggers:
                lg.cycle(t_s, samples, out, row)
        self.out = out
        return out

    def _act(self, out: StationOutput, now_ns: int) -> None:
        for req in out.requests:
            try:
                dispatch(self.uavs[req.vehicle], req.action)
            except Exception:  # a link's refusal must not stop the cycle
                log.exception("request %s failed", req)
        # The UGV's command first: over Zenoh (the default [ugv] link) its path on from
        # here is the longer one (the put, zenoh's transmit thread and the car's
        # callback: 0.2-0.3 ms in the stack, against a UDP datagram's 0.05 ms), and the
        # UAV's pack and sendto (0.1 ms, more when the woken vehicle preempts us) no
        # longer sit in front of it. Traced tandem runs (issue 12): the UGV's median
        # over the UAV's went from 0.26-0.37 ms to 0.06-0.07 ms; the UAV's rose by
        # about the put, 0.03-0.08 ms. (With ugv.link = "mavlink" both are datagrams.)
        drive_error: Exception | None = None
        try:
            self.ugv.send_drive(now_ns, out.drive)
        except Exception as exc:  # the UAVs' setpoints still leave this cycle, then it is raised
            drive_error = exc
        for name, sp in out.setpoints.items():
            if sp is None:
                continue
            ref = out.followers[name].reference
            if self.position_mode and ref is not None:
                self.uavs[name].send_position_target(ref)
            else:
                self.uavs[name].send_attitude_target(sp)
        if drive_error is not None:
            raise drive_error

    def halt_ugv(self, now_ns: int) -> None:
        """Command the UGV to rest (the last thing a stopping GCS sends)."""
        self.ugv.send_drive(now_ns, DriveCommand(0.0, 0.0))

    # --- recording -------------------------------------------------------------------

    def _record(self, t_s: float, out: StationOutput) -> dict | None:
        if self.t_first_active_s is None and out.phase != Phase.PREFLIGHT:
            self.t_first_active_s = t_s
        if self.t_end_s is None and out.phase in (Phase.DONE, Phase.ABORTED):
            self.t_end_s = t_s
        for ev in out.events:
            self.event(ev)
        logging_rows = self.recorder is not None or bool(self.loggers)
        if self.truth is not None and (logging_rows or out.phase == Phase.COOPERATIVE):
            # Truth is read only for what uses it: the score and the logs.
            self.latest_truth = self.truth.truth()
        if out.phase == Phase.COOPERATIVE:
            self._score(t_s, out)
        row = self.telemetry_row(t_s, out) if logging_rows else None
        if self.recorder is not None:
            self.recorder.telemetry(row)
        return row

    def event(self, ev: Event) -> None:
        self.events.append(event_row(ev.t_s, ev.kind, ev.data))  # the same object as events.jsonl's
        if self.recorder is not None:
            self.recorder.event(ev.t_s, ev.kind, ev.data)
        for lg in self.loggers:
            lg.event(ev)

    def _score(self, t_s: float, out: StationOutput) -> None:
        """Errors from the simulator's truth when it is there; from mocap otherwise."""
        ugv = self.cfg.ugv.name
        names = list(self.uavs)
        tr = self.latest_truth
        if ugv in tr and all(n in tr for n in names):
            u = tr[ugv]
            yaw, ugv_xy, vel, yaw_rate = u.rpy_rad[2], u.position_m[:2], u.velocity_mps[:2], u.yaw_rate_radps
            uavs = {n: (tr[n].position_m, tr[n].rpy_rad) for n in names}
        else:
            self.acc.source = "mocap"
            e = self.station.estimate(ugv, t_s)
            yaw, ugv_xy, vel, yaw_rate = e.yaw_rad, e.position_m[:2], e.velocity_mps[:2], e.yaw_rate_radps
            uavs = {}
            for n in names:
                en = self.station.estimate(n, t_s)
                uavs[n] = (en.position_m, (en.roll_rad, en.pitch_rad, en.yaw_rad))
        self.acc.add(
            t_s,
            ugv_xy_m=ugv_xy,
            ugv_yaw_rad=yaw,
            ugv_velocity_mps=vel,
            ugv_yaw_rate_radps=yaw_rate,
            s_ref_m=out.ugv_s_ref_m,
            uavs=uavs,
        )

    def telemetry_row(self, t_s: float, out: StationOutput) -> dict:
        """One ``tandem.telemetry.v1`` row (docs/run_folder.md): the same for both drivers."""
        row: dict = {
            "schema": TELEMETRY_SCHEMA,
            "t_s": _r(t_s),
            "phase": str(out.phase),
            "drive": [_r(out.drive.speed_mps), _r(out.drive.steer_rad)],
            "s_ref_m": _r(out.ugv_s_ref_m),
        }
        est = {}
        for name in self.station.estimators:
            e = self.station.estimate(name, t_s)
            if e.healthy:
                est[name] = [_r(v) for v in (*e.position_m, e.yaw_rad)]
        row["est"] = est
        sp, ref = {}, {}
        for name, v in out.followers.items():
            if v.setpoint is not None:
                s = v.setpoint
                sp[name] = [_r(s.roll_rad), _r(s.pitch_rad), _r(s.yaw_rad), _r(s.thrust)]
            if v.reference is not None:
                ref[name] = [_r(x) for x in v.reference.position_m]
        row["setpoint"] = sp
        row["ref"] = ref
        row["truth"] = {
            n: [_r(v) for v in (*s.position_m, *s.rpy_rad)] for n, s in self.latest_truth.items()
        }
        return row

    # --- the end ---------------------------------------------------------------------

    @property
    def completed(self) -> bool:
        """The scenario ended in its final phase with no failsafe and no shutdown."""
        return self.station.mission.completed

    def finish(self, *, sim_time_s: float, wall_time_s: float, extra: dict | None = None) -> dict:
        """The metrics document; with a recorder, also metrics.json and report.png."""
        metrics = metrics_document(
            self.acc,
            completed=self.completed,
            sim_time_s=sim_time_s,
            wall_time_s=wall_time_s,
            failsafes=self.station.mission.failsafes,
        )
        if extra:
            metrics.update(extra)
        if self.recorder is not None:
            self.recorder.write_json("metrics.json", metrics)
            try:
                from gcs.adapters.report import write_report

                write_report(self.recorder.dir / "report.png", path=self.station.path, series=self.acc.series,
                             metrics=metrics)
            except Exception:  # a report must never hide the run's result
                log.exception("report.png could not be written")
        return metrics


def truth_state(position_m, quaternion_wxyz, velocity_mps, rates_radps) -> TruthState:
    """A :class:`TruthState` from a pose, a velocity and FLU body rates (yaw rate ~ r
    for the level vehicles scored here)."""
    rpy = euler_from_quat(quaternion_wxyz)
    return TruthState(tuple(position_m), rpy, tuple(velocity_mps), float(rates_radps[2]))
