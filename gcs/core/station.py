"""The ground workstation's core: estimation -> mission -> planner -> controllers.

One :class:`Station` is the whole control side of the paper's workstation (section 4),
without any transport: ``on_mocap`` takes pose samples as they arrive, ``step`` runs one
fixed-rate cycle and returns what to send (a drive command for the UGV, an attitude
setpoint per UAV, requests such as arm/offboard/disarm) and what to show. The in-process
simulation and the distributed GCS both drive this same object, so what the tests
measure in simulation is the code that flies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs.config import Config, params_from
from gcs.core.control.formation import FormationParams, FormationReference, formation_reference
from gcs.core.control.position import AttitudeTarget, PositionPID, PositionPIDParams, PositionReference
from gcs.core.control.pure_pursuit import PurePursuit, PurePursuitParams
from gcs.core.control.speed import SpeedPI, SpeedPIParams, along_track_speed
from gcs.core.control.trajectory import Path, SpeedProfile
from gcs.core.estimation import BodyEstimate, BodyEstimator, EstimatorParams
from gcs.core.frames import wrap_pi
from gcs.core.interfaces import Action, DriveCommand, Request, UavStatus, UgvStatus
from gcs.core.mission import AIRBORNE, Event, Mission, MissionInputs, MissionTiming, Phase

# A request is re-sent at this period until the vehicle reports it done (as QGC does).
_REQUEST_RETRY_S = 1.0
# Setpoints must stream this long before OFFBOARD is requested (PX4 refuses otherwise).
_PRESTREAM_S = 0.3
_AT_HEIGHT_TOL_M = 0.08
_UGV_STOPPED_MPS = 0.02
_END_TOL_M = 0.02
# LANDING: time constant of the horizontal braking from the speed the UAV had.
_LAND_BRAKE_TAU_S = 0.5


@dataclass(slots=True)
class FollowerView:
    """Per-UAV values for the viewer and the recorder."""

    reference: PositionReference | None = None
    formation: FormationReference | None = None
    setpoint: AttitudeTarget | None = None


@dataclass(slots=True)
class StationOutput:
    t_s: float
    phase: Phase
    drive: DriveCommand
    setpoints: dict[str, AttitudeTarget | None]
    requests: list[Request]
    events: list[Event]
    ugv_s_ref_m: float = 0.0
    ugv_lookahead_xy_m: tuple[float, float] | None = None
    followers: dict[str, FollowerView] = field(default_factory=dict)


def formation_params(cfg: Config) -> dict[str, FormationParams]:
    """Each follower's formation (eq. 5 leash or leader-frame offset), by name."""
    return {
        f.name: FormationParams(mode=f.mode, distance_m=f.distance_m, offset_m=f.offset_m, height_m=f.height_m)
        for f in cfg.team.followers
    }


def _smoothstep(w: float) -> tuple[float, float]:
    """C1 blend 0..1 and its derivative by w."""
    if w <= 0.0:
        return 0.0, 0.0
    if w >= 1.0:
        return 1.0, 0.0
    return w * w * (3.0 - 2.0 * w), 6.0 * w * (1.0 - w)


class _Follower:
    def __init__(self, name: str, fparams: FormationParams, pid: PositionPID) -> None:
        self.name = name
        self.formation = fparams
        self.pid = pid
        self.direction: tuple[float, float] | None = None
        self.hover_xyz: tuple[float, float, float] | None = None
        self.hover_yaw = 0.0
        self.takeoff_z0 = 0.0
        self.land_xyz: tuple[float, float, float] | None = None
        self.land_yaw = 0.0
        self.land_v0: tuple[float, float] = (0.0, 0.0)
        self.last_request: dict[str, float] = {}
        self.view = FollowerView()


class Station:
    """Step signature: ``step(t_s, *, uavs, ugv) -> StationOutput`` at ``rates.gcs_hz``."""

    def __init__(self, cfg: Config, *, path: Path | None = None) -> None:
        self.cfg = cfg
        tr = cfg.trajectory
        self.path = path or Path.from_waypoints(tr.waypoints_m, spacing_m=tr.spacing_m)
        self.profile = SpeedProfile.plan(
            self.path,
            speed_max_mps=tr.speed_max_mps,
            accel_max_mps2=tr.accel_max_mps2,
            lateral_accel_max_mps2=tr.lateral_accel_max_mps2,
            smooth_stop=True,  # no deceleration step for the followers to feel
        )
        u = cfg.ugv
        self.ugv_name = u.name
        # Config -> parameters by field name (gcs.config.params_from); only what the
        # config names differently, or keeps in another section, is given here.
        self.pursuit = PurePursuit(
            params_from(u.pursuit, PurePursuitParams, wheelbase_m=u.wheelbase_m, steer_limit_rad=u.steer_limit_rad),
            self.path,
        )
        sp = u.speed
        self.speed_pi = SpeedPI(
            params_from(
                sp,
                SpeedPIParams,
                # Forward only: pure pursuit steers a car that drives forwards.
                u_min_mps=0.0,
                u_max_mps=u.speed_max_mps,
                k_s_per_s=sp.along_track_gain_per_s,
            )
        )
        eparams = params_from(cfg.estimation, EstimatorParams)
        self.estimators: dict[str, BodyEstimator] = {u.name: BodyEstimator(eparams)}
        pid_params = params_from(cfg.uav.position, PositionPIDParams)
        self.followers: dict[str, _Follower] = {}
        for name, fparams in formation_params(cfg).items():
            self.estimators[name] = BodyEstimator(eparams)
            self.followers[name] = _Follower(name, fparams, PositionPID(pid_params))
        self.mission = Mission(
            params_from(cfg.mission, MissionTiming, trajectory_s=self.profile.duration_s),
            auto_start=cfg.mission.auto_start,
        )
        self.dt_s = 1.0 / cfg.rates.gcs_hz
        self._t_prev: float | None = None
        self._coop_t0: float | None = None
        self._last_steer = 0.0
        self._ugv_lateral_m = 0.0
        self._ff_key: tuple | None = None
        self._ff: tuple[tuple[float, float], float] = ((0.0, 0.0), 0.0)
        self.mocap_rejected = 0
        self.mocap_unknown = 0

    # --- inputs ------------------------------------------------------------------

    def on_mocap(
        self,
        body: str,
        t_exposure_s: float,
        position_m: tuple[float, float, float],
        quaternion_wxyz: tuple[float, float, float, float],
        *,
        tracking_valid: bool = True,
        arrival_s: float | None = None,
        seq: int | None = None,
    ) -> bool:
        """One pose sample: ``t_exposure_s`` is the sender's stamp, ``arrival_s`` the time
        it reached us on our own clock (None: the same as the exposure, as in the
        in-process simulation, whose clock is the sender's), ``seq`` the frame number."""
        est = self.estimators.get(body)
        if est is None:
            self.mocap_unknown += 1
            return False
        ok = est.update(
            t_exposure_s, position_m, quaternion_wxyz, tracking_valid=tracking_valid, arrival_s=arrival_s, seq=seq
        )
        if not ok:
            self.mocap_rejected += 1
        return ok

    def estimate(self, body: str, t_s: float) -> BodyEstimate:
        return self.estimators[body].estimate(t_s)

    # --- the cycle ---------------------------------------------------------------

    def step(self, t_s: float, *, uavs: dict[str, UavStatus], ugv: UgvStatus) -> StationOutput:
        # The cycle may be clocked by mocap frames or a timer: integrate over the real
        # interval, bounded so a stall does not kick the integrators.
        if self._t_prev is not None:
            self.dt_s = min(max(t_s - self._t_prev, 1e-4), 0.05)
        self._t_prev = t_s
        ests = {name: est.estimate(t_s) for name, est in self.estimators.items()}
        leader = ests[self.ugv_name]
        phase_before = self.mission.phase
        ugv_speed = ugv.speed_mps if math.isfinite(ugv.speed_mps) else math.hypot(*leader.velocity_mps[:2])

        # The mission's inputs in one pass over the followers (this runs every cycle).
        connected = all_armed = all_offboard = all_landed = at_height = True
        any_armed = False
        for n, f in self.followers.items():
            st = uavs.get(n)
            if st is None or not st.connected:
                connected = False
            else:
                all_armed = all_armed and st.armed
                all_offboard = all_offboard and st.offboard
                all_landed = all_landed and st.landed
                any_armed = any_armed or st.armed
            if not abs(ests[n].position_m[2] - f.formation.height_m) < _AT_HEIGHT_TOL_M:
                at_height = False
        tracked = True
        for e in ests.values():
            if not e.healthy:
                tracked = False
                break
        ramp_done = True
        for f in self.followers.values():
            if not self._takeoff_done(t_s, f):
                ramp_done = False
                break
        # Positional, in MissionInputs' field order (bodies_tracked, uavs_connected,
        # ugv_alive, uavs_armed, uavs_offboard, uavs_landed, uavs_at_height, ugv_stopped,
        # takeoff_ramp_done, any_armed): keywords cost a third more every cycle.
        inputs = MissionInputs(
            tracked, connected, ugv.alive, connected and all_armed, connected and all_offboard, all_landed,
            at_height, abs(ugv_speed) < _UGV_STOPPED_MPS, ramp_done, any_armed,
        )
        self._failsafe_checks(t_s, ests, ugv, uavs, ugv_speed)
        phase = self.mission.update(t_s, inputs)
        if phase != phase_before:
            self._on_enter(t_s, phase, ests, leader)

        drive, s_ref, lookahead = self._ugv_control(t_s, phase, leader, ugv_speed)
        setpoints: dict[str, AttitudeTarget | None] = {}
        requests: list[Request] = []
        for name, f in self.followers.items():
            setpoints[name] = self._uav_control(t_s, phase, f, ests[name], leader, uavs.get(name))
            requests.extend(self._requests(t_s, phase, f, uavs.get(name), ests[name].healthy))
        return StationOutput(
            t_s=t_s,
            phase=phase,
            drive=drive,
            setpoints=setpoints,
            requests=requests,
            events=self.mission.drain_events(),
            ugv_s_ref_m=s_ref,
            ugv_lookahead_xy_m=lookahead,
            followers={n: f.view for n, f in self.followers.items()},
        )

    def s_reference(self, t_s: float) -> float:
        """Arc length of the time-parameterised UGV reference at ``t_s``."""
        if self._coop_t0 is None:
            return 0.0
        return self.profile.reference_at(t_s - self._coop_t0).s_m

    # --- internals ---------------------------------------------------------------

    def _failsafe_checks(
        self, t_s: float, ests: dict[str, BodyEstimate], ugv: UgvStatus, uavs: dict[str, UavStatus], ugv_speed: float
    ) -> None:
        """What the GCS watches of what it flies; each finding aborts into the safe state
        (the mission records every kind once, and lands only once)."""
        ph = self.mission.phase
        if ph in (Phase.PREFLIGHT, Phase.DONE, Phase.ABORTED):
            return
        fs = self.mission.failsafe
        ugv_phase = ph in (Phase.JOIN, Phase.COOPERATIVE, Phase.STOP)
        # Only a body the current phase flies on counts: the UGV's pose matters while the
        # formation follows it, a UAV's while it is (or may be) in the air.
        watched = [n for n in self.followers] if ph in AIRBORNE else []
        if ugv_phase:
            watched.append(self.ugv_name)
        for name in watched:
            e = ests[name]
            if not e.healthy:
                fs(t_s, "mocap_lost", f"{name}: no mocap for {e.age_s:.2f} s")
            if self.estimators[name].suspicious(t_s):
                fs(t_s, "mocap_implausible", f"{name}: {self.estimators[name].counters}")
        for name in self.followers:
            st = uavs.get(name)
            if st is None or not st.connected:
                fs(t_s, "uav_link_lost", f"{name}: heartbeat timed out")
        if not ugv.alive and ugv_phase:
            fs(t_s, "ugv_lost", f"{self.ugv_name} liveliness lost")
        sf = self.cfg.safety
        lo, hi = sf.lab_min_m, sf.lab_max_m
        for name, e in ests.items():
            x, y, z = e.position_m
            if e.healthy and not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):
                fs(t_s, "lab_bounds", f"{name} at {tuple(round(v, 2) for v in e.position_m)} is outside the lab")
        if ph in (Phase.HOVER, Phase.JOIN, Phase.COOPERATIVE, Phase.STOP):
            # In flight under the GCS: armed, in the mode it asked for, near the reference.
            for name, f in self.followers.items():
                st = uavs.get(name)
                if st is not None and st.connected:
                    if not st.armed:
                        fs(t_s, "uav_disarmed", f"{name} disarmed in flight")
                    elif not st.offboard:
                        fs(t_s, "uav_mode", f"{name} left offboard (mode {st.mode or '?'}) without the GCS asking")
                e, ref = ests[name], f.view.reference
                if e.healthy and ref is not None:
                    d = math.dist(e.position_m, ref.position_m)
                    if d > sf.uav_max_error_m:
                        fs(t_s, "uav_envelope", f"{name} {d:.2f} m from its reference")
        for name in self.followers:
            e = ests[name]
            if e.healthy and e.position_m[2] > sf.uav_max_altitude_m:
                fs(t_s, "uav_envelope", f"{name} at {e.position_m[2]:.2f} m, above {sf.uav_max_altitude_m:g} m")
        if ph == Phase.COOPERATIVE:
            if abs(ugv_speed) > sf.ugv_max_speed_mps:
                fs(t_s, "ugv_envelope", f"{self.ugv_name} at {ugv_speed:.2f} m/s")
            if abs(self._ugv_lateral_m) > sf.ugv_max_path_error_m:
                fs(t_s, "ugv_envelope", f"{self.ugv_name} {self._ugv_lateral_m:.2f} m off its path")

    def _takeoff_done(self, t_s: float, f: _Follower) -> bool:
        if self.mission.phase != Phase.TAKEOFF:
            return False
        ramp_s = (f.formation.height_m - f.takeoff_z0) / self.cfg.uav.takeoff_speed_mps
        return t_s - self.mission.phase_start_s >= ramp_s

    def _on_enter(self, t_s: float, phase: Phase, ests: dict[str, BodyEstimate], leader: BodyEstimate) -> None:
        for name, f in self.followers.items():
            e = ests[name]
            if phase == Phase.ARMING:
                f.pid.reset()
            elif phase == Phase.TAKEOFF:
                f.hover_xyz = (e.position_m[0], e.position_m[1], f.formation.height_m)
                f.hover_yaw = e.yaw_rad
                f.takeoff_z0 = e.position_m[2]
            elif phase == Phase.LANDING:
                f.land_xyz = e.position_m if math.isfinite(e.position_m[0]) else f.hover_xyz
                f.land_yaw = e.yaw_rad if math.isfinite(e.yaw_rad) else f.hover_yaw
                v = e.velocity_mps
                f.land_v0 = (v[0], v[1]) if math.isfinite(v[0]) and math.isfinite(v[1]) else (0.0, 0.0)
        if phase == Phase.COOPERATIVE:
            self._coop_t0 = t_s
            self.speed_pi.reset()

    def _ugv_control(
        self, t_s: float, phase: Phase, leader: BodyEstimate, speed_mps: float
    ) -> tuple[DriveCommand, float, tuple[float, float] | None]:
        if phase != Phase.COOPERATIVE or not leader.healthy:
            self.speed_pi.reset()
            return DriveCommand(0.0, self._last_steer if phase == Phase.STOP else 0.0), self.s_reference(t_s), None
        x, y, _ = leader.position_m
        pc = self.pursuit.update(t_s, x_m=x, y_m=y, yaw_rad=leader.yaw_rad, speed_mps=speed_mps)
        ref = self.profile.reference_at(t_s - self._coop_t0)  # type: ignore[operator]
        sp = self.cfg.ugv.speed
        finished = t_s - self._coop_t0 >= self.profile.duration_s  # type: ignore[operator]
        if finished and abs(ref.s_m - pc.s_closest_m) < _END_TOL_M:
            # At the end of the path: hold still rather than let the PI hunt on friction.
            self.speed_pi.reset()
            speed_cmd = 0.0
        else:
            v_d = along_track_speed(
                ref.speed_mps,
                ref.s_m,
                pc.s_closest_m,
                k_s_per_s=sp.along_track_gain_per_s,
                max_correction_mps=sp.along_track_max_mps,
            )
            speed_cmd = self.speed_pi.update(self.dt_s, v_desired_mps=v_d, v_measured_mps=speed_mps)
        self._last_steer = pc.steer_rad
        if pc.valid:
            self._ugv_lateral_m = pc.lateral_m
        return DriveCommand(speed_cmd, pc.steer_rad), ref.s_m, (pc.target_x_m, pc.target_y_m)

    def _leader_accel(self, t_s: float) -> tuple[float, float]:
        """The leader's planned acceleration: tangential from the speed profile, normal
        v^2 kappa from the path's curvature. The plan is noise-free where a mocap
        derivative would not be, and the centralised GCS knows it (section 3)."""
        if self._coop_t0 is None or self.mission.phase != Phase.COOPERATIVE:
            return (0.0, 0.0)
        ref = self.profile.reference_at(t_s - self._coop_t0)
        k = self.path.curvature_at(ref.s_m)
        c, s = math.cos(ref.heading_rad), math.sin(ref.heading_rad)
        an = ref.speed_mps * ref.speed_mps * k
        return (ref.accel_mps2 * c - an * s, ref.accel_mps2 * s + an * c)

    def _leader_yaw_accel(self, t_s: float, dt_s: float = 0.02) -> float:
        """The leader's planned yaw acceleration d(v kappa)/dt (central difference over
        the plan, which is smooth where a mocap second derivative is not)."""
        if self._coop_t0 is None or self.mission.phase != Phase.COOPERATIVE:
            return 0.0
        t = t_s - self._coop_t0
        s0, v0, _ = self.profile.motion_at(t - dt_s)
        s1, v1, _ = self.profile.motion_at(t + dt_s)
        curv = self.path.curvature_at
        return (v1 * curv(s1) - v0 * curv(s0)) / (2.0 * dt_s)

    def _leader_feedforward(self, t_s: float) -> tuple[tuple[float, float], float]:
        """(planned acceleration, planned yaw acceleration) of the leader at ``t_s``: the
        same for every follower, so computed once per cycle (it is four evaluations of
        the plan, which made it the formation's largest cost with 8 followers)."""
        key = (t_s, self.mission.phase, self._coop_t0)
        if self._ff_key != key:
            self._ff = (self._leader_accel(t_s), self._leader_yaw_accel(t_s))
            self._ff_key = key
        return self._ff

    def _formation(self, t_s: float, f: _Follower, e: BodyEstimate, leader: BodyEstimate) -> FormationReference:
        accel, yaw_accel = self._leader_feedforward(t_s)
        ref = formation_reference(
            f.formation,
            leader_xy_m=(leader.position_m[0], leader.position_m[1]),
            leader_yaw_rad=leader.yaw_rad,
            leader_velocity_mps=(leader.velocity_mps[0], leader.velocity_mps[1]),
            leader_yaw_rate_radps=leader.yaw_rate_radps,
            follower_xy_m=(e.position_m[0], e.position_m[1]),
            previous_direction=f.direction,
            leader_accel_mps2=accel,
            leader_yaw_accel_radps2=yaw_accel,
        )
        f.direction = ref.direction
        return ref

    def _uav_control(
        self, t_s: float, phase: Phase, f: _Follower, e: BodyEstimate, leader: BodyEstimate, st: UavStatus | None = None
    ) -> AttitudeTarget | None:
        f.view.formation = None
        if phase == Phase.PREFLIGHT:
            f.view.reference = f.view.setpoint = None
            return None
        yaw_now = e.yaw_rad if math.isfinite(e.yaw_rad) else 0.0
        idle = AttitudeTarget(0.0, 0.0, yaw_now, 0.0)  # roll, pitch, yaw, thrust
        if phase in (Phase.ARMING, Phase.DONE, Phase.ABORTED):
            f.view.reference = None
            f.view.setpoint = idle
            return idle
        if not e.healthy or e.age_s > self.cfg.estimation.control_stale_s:
            # No fresh pose, no position loop: a loop closed on a prediction flies blind
            # (with the mocap gone, braking on a frozen velocity tilted the UAV back at
            # full tilt). Stop streaming: the autopilot holds, then its own land mode
            # (requested in _requests once the body is lost) flies it down.
            f.view.reference = f.view.setpoint = None
            return None
        in_phase = t_s - self.mission.phase_start_s
        hover = f.hover_xyz or (e.position_m[0], e.position_m[1], f.formation.height_m)
        integrate = e.position_m[2] > 0.05
        if phase == Phase.TAKEOFF:
            v = self.cfg.uav.takeoff_speed_mps
            z = min(f.formation.height_m, f.takeoff_z0 + v * in_phase)
            vz = v if z < f.formation.height_m else 0.0
            ref = PositionReference((hover[0], hover[1], z), (0.0, 0.0, vz), yaw_rad=f.hover_yaw)
        elif phase == Phase.HOVER:
            ref = PositionReference(hover, yaw_rad=f.hover_yaw)
        elif phase == Phase.JOIN:
            fr = self._formation(t_s, f, e, leader)
            f.view.formation = fr
            w, dw = _smoothstep(in_phase / self.cfg.mission.join_s)
            dwdt = dw / self.cfg.mission.join_s
            pos = (
                hover[0] + w * (fr.x_m - hover[0]),
                hover[1] + w * (fr.y_m - hover[1]),
                hover[2] + w * (fr.z_m - hover[2]),
            )
            vel = (
                w * fr.vx_mps + dwdt * (fr.x_m - hover[0]),
                w * fr.vy_mps + dwdt * (fr.y_m - hover[1]),
                dwdt * (fr.z_m - hover[2]),
            )
            dyaw = wrap_pi(fr.yaw_rad - f.hover_yaw)
            ref = PositionReference(
                pos, vel, yaw_rad=wrap_pi(f.hover_yaw + w * dyaw), yaw_rate_radps=dwdt * dyaw + w * fr.yaw_rate_radps
            )
        elif phase in (Phase.COOPERATIVE, Phase.STOP):
            fr = self._formation(t_s, f, e, leader)
            f.view.formation = fr
            ref = PositionReference(
                (fr.x_m, fr.y_m, fr.z_m), (fr.vx_mps, fr.vy_mps, 0.0), (fr.ax_mps2, fr.ay_mps2, 0.0),
                fr.yaw_rad, fr.yaw_rate_radps,
            )
        else:  # LANDING
            land = f.land_xyz or hover
            if st is not None and st.landed:
                # The autopilot's land detector says it is down: motors to idle, then
                # the disarm request. Not the estimate's height: cutting thrust a few cm
                # up lets the UAV fall the rest (0.8 m/s from 3 cm).
                f.view.reference = None
                f.view.setpoint = idle
                return idle
            v = self.cfg.uav.land_speed_mps
            # Aim below the ground so touchdown is firm; the land detector ends it.
            z = max(-0.3, land[2] - v * in_phase)
            # Brake smoothly from the speed the UAV had (formation flight), rather than
            # step the reference to rest (that tilted it to the limit): the reference's
            # horizontal speed decays with _LAND_BRAKE_TAU_S, stopping v0 * tau ahead.
            decay = math.exp(-in_phase / _LAND_BRAKE_TAU_S)
            (vx0, vy0), reach = f.land_v0, _LAND_BRAKE_TAU_S * (1.0 - decay)
            ref = PositionReference(
                (land[0] + vx0 * reach, land[1] + vy0 * reach, z), (vx0 * decay, vy0 * decay, -v), yaw_rad=f.land_yaw
            )
            integrate = False
        f.view.reference = ref
        sp = f.pid.update(
            self.dt_s, position_m=e.position_m, velocity_mps=e.velocity_mps, yaw_rad=yaw_now, reference=ref, integrate=integrate
        )
        f.view.setpoint = sp
        return sp

    def _requests(
        self, t_s: float, phase: Phase, f: _Follower, st: UavStatus | None, tracked: bool
    ) -> list[Request]:
        if st is None or not st.connected:
            return []
        want: list[str] = []
        if phase == Phase.ARMING and t_s - self.mission.phase_start_s >= _PRESTREAM_S:
            if not st.offboard:
                want.append(Action.OFFBOARD)
            elif not st.armed:
                want.append(Action.ARM)
        elif phase in (Phase.DONE, Phase.ABORTED) or (phase == Phase.LANDING and st.landed):
            # Disarm only on the ground; one still in the air (a landing given up) is
            # handed to its autopilot's own landing, never dropped.
            if st.armed and st.landed:
                want.append(Action.DISARM)
            elif st.armed:
                want.append(Action.LAND)
        elif phase in AIRBORNE and not st.landed and (
            not tracked or (phase == Phase.LANDING and not st.offboard)
        ):
            # No pose, or out of the GCS's hands (a mode it did not ask for): the
            # autopilot's own landing, which flies on its own estimate.
            want.append(Action.LAND)
        out = []
        for action in want:
            last = f.last_request.get(action, -math.inf)
            if t_s - last >= _REQUEST_RETRY_S:
                f.last_request[action] = t_s
                out.append(Request(f.name, action))
        return out
