"""``python -m vehicles_sim uav --config F --name uav1``: a simulated PX4-flavoured
quadrotor autopilot as a process, for tandem's GCS and for standard ground stations
(QGroundControl, MAVProxy, MAVSDK).

One thread, one fixed-rate loop on ``time.monotonic()``:

- physics: the :class:`~vehicles_sim.models.quadrotor.Quadrotor` at
  ``rates.physics_hz`` with wind, stepped in whole steps to catch up with the wall
  clock (a stall of more than 0.25 s is skipped, not replayed, and counted);
- the autopilot (:mod:`vehicles_sim.autopilot.commander`: modes, failsafes, vision-aided estimate,
  position control, the fuzzy attitude loop and mixer) at ``rates.attitude_hz`` on a
  noisy IMU (model truth plus ``sim.imu_*`` noise) and a barometer;
- MAVLink 2 over UDP (:class:`~vehicles_sim.nodes.mavlink_server.MavlinkServer`): the loop
  sleeps in ``select`` on the socket until the next attitude tick, so a setpoint is
  taken the moment it arrives and flown at the next tick;
- Zenoh: the true state on ``tandem/<dep>/sim/<name>/truth`` every attitude tick, for
  the mocap simulator and the recorder (published from the loop, never a callback).

This module is the MAVLink boundary: NED/FRD on the wire, ENU/FLU inside, converted
with :mod:`gcs.core.frames` only. What it speaks (PX4's behaviour unless noted):

- HEARTBEAT 1 Hz (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4 custom modes); streams per
  link at ``[sim.uav].telemetry_hz`` (SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL per
  link): SYS_STATUS, SYSTEM_TIME, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
  GLOBAL_POSITION_INT, VFR_HUD, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED,
  BATTERY_STATUS, HOME_POSITION, EXTENDED_SYS_STATE (a stream with nothing true to say
  yet, e.g. LOCAL_POSITION_NED before any vision, stays silent); on request
  (REQUEST_MESSAGE, the legacy REQUEST_AUTOPILOT_CAPABILITIES / GET_HOME_POSITION):
  those plus AUTOPILOT_VERSION and HEARTBEAT. PROTOCOL_VERSION is not in pymavlink's
  dialects, so REQUEST_PROTOCOL_VERSION is UNSUPPORTED. SYS_STATUS carries the drop
  counters: errors_comm (malformed and badly signed frames), errors_count1..4
  (setpoints rejected, vision rejected, unknown/unhandled frames, loop overruns).
- Commands (COMMAND_LONG and COMMAND_INT, ACK to the sender; other targets ignored):
  COMPONENT_ARM_DISARM, DO_SET_MODE, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH,
  REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
  REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION; anything else UNSUPPORTED; the
  legacy SET_MODE message as DO_SET_MODE (no ack, as PX4). A COMMAND_LONG retry (same
  command and parameters, confirmation > 0, within 3 s) is answered with the first
  result, not executed again.
- NAV_TAKEOFF: param7 is an AMSL altitude (PX4's meaning) against this vehicle's fixed
  origin (:data:`ORIGIN_LAT_DEG`, ...: the same one GLOBAL_POSITION_INT and
  HOME_POSITION use); NaN, or an altitude less than 0.5 m above the vehicle, means
  ``MIS_TAKEOFF_ALT`` above it.
- Parameters (:mod:`vehicles_sim.autopilot.px4_params`, PX4 bytewise encoding), missions (always
  empty: lists answer MISSION_COUNT 0 per mission type, clear-all and an upload of 0
  items are acked ACCEPTED, other uploads NO_SPACE), TIMESYNC (tc1 = our monotonic ns),
  PING, MAVLink FTP (an empty file system: every open NAKs FileNotFound, so MAVProxy
  falls back to the parameter protocol at once).
- Setpoints SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED;
  BODY_NED/BODY_OFFSET_NED velocities and offsets rotated by the heading), with type_mask;
  vision VISION_POSITION_ESTIMATE, ODOMETRY (MAV_FRAME_LOCAL_NED or LOCAL_FRD; pose only)
  and ATT_POS_MOCAP. Only frames addressed to our sysid (and component 1 or 0).
- STATUSTEXT for the autopilot's events (arming refusals, failsafes, auto-disarm).

``--vision-from-truth`` feeds the autopilot's vision input from the model's own state at
``mocap.rate_hz`` (a perfect onboard mocap): for SITL use with clients that do not send
vision themselves, such as MAVSDK or QGroundControl alone.

Prints one line when ready, ``uav <name> sysid <n> mavlink udp:<host>:<port>``, and one
``uav <name> stats {...}`` JSON line when it stops (SIGTERM or SIGINT: exit status 0).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import select
import sys
import time
from collections import deque
from dataclasses import dataclass


# First: importing it sets MAVLINK20 before anything imports pymavlink.
from vehicles_sim.nodes.mavlink_server import MavlinkServer, Peer, mavlink2  # noqa: I001

from gcs.core import frames
from gcs.adapters.trace import Trace
from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.flavours import px4_custom_mode, px4_main_sub
from gcs.adapters.links.mavlink.signing import signing_key_from_config
from gcs.adapters.bus import Bus, zenoh_settings
from gcs.config import Config, Follower
from gcs.processes.runtime import install_stop_signals, load_config_or_exit, ready
from gcs.adapters.schemas import Truth
from vehicles_sim.autopilot import types as ap_mod
from vehicles_sim.autopilot.commander import AttitudeSetpoint, PositionSetpoint, Result
from vehicles_sim.uav import SimUav, autopilot_params
from vehicles_sim.autopilot.px4_params import MAV_PARAM_TYPE_INT32, SPECS, ParamError, Params, decode_wire, encode_wire

m2 = mavlink2

# The local frame's geodetic origin (PX4 SITL's default home, Zurich): GLOBAL_POSITION_INT,
# HOME_POSITION and NAV_TAKEOFF's AMSL altitude are relative to it.
ORIGIN_LAT_DEG = 47.397742
ORIGIN_LON_DEG = 8.545594
ORIGIN_ALT_M = 488.0
_EARTH_RADIUS_M = 6_371_000.0

FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
"""Reported as PX4 v1.15.0 'official' (major, minor, patch, FIRMWARE_VERSION_TYPE)."""
CAPABILITIES = (
    m2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | m2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | m2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | m2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | m2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | m2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | m2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | m2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
_UID_BASE = int.from_bytes(b"TANDEM\x00\x00", "big")

STREAMS: dict[str, int] = {
    "SYS_STATUS": m2.MAVLINK_MSG_ID_SYS_STATUS,
    "SYSTEM_TIME": m2.MAVLINK_MSG_ID_SYSTEM_TIME,
    "ATTITUDE": m2.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "VFR_HUD": m2.MAVLINK_MSG_ID_VFR_HUD,
    "ATTITUDE_TARGET": m2.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "POSITION_TARGET_LOCAL_NED": m2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "BATTERY_STATUS": m2.MAVLINK_MSG_ID_BATTERY_STATUS,
    "HOME_POSITION": m2.MAVLINK_MSG_ID_HOME_POSITION,
    "EXTENDED_SYS_STATE": m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
}
"""Messages that stream at a set rate (by name, as in ``[sim.uav].telemetry_hz``)."""
_ON_REQUEST = {m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, m2.MAVLINK_MSG_ID_HEARTBEAT}

_HEARTBEAT_PERIOD_S = 1.0
_PEER_TIMEOUT_S = 10.0
_MAX_CATCHUP_S = 0.25
_PARAMS_PER_TICK = 8
_RETRY_WINDOW_S = 3.0

_SENSORS = (
    m2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | m2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | m2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | m2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | m2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    | m2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | m2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | m2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | m2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | m2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | m2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | m2.MAV_SYS_STATUS_AHRS
    | m2.MAV_SYS_STATUS_SENSOR_BATTERY
    | m2.MAV_SYS_STATUS_PREARM_CHECK
)
_POSITION_SENSORS = m2.MAV_SYS_STATUS_SENSOR_VISION_POSITION | m2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL

_AT_ROLL_RATE, _AT_PITCH_RATE = codec.AT_RATE_IGNORE[:2]

# MAVLink FTP (the subset needed to say "no such file").
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_TERMINATE, _FTP_RESET = 1, 2
_FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 7, 10
_FTP_OPENS = {3, 4, 6, 7, 14}  # ListDirectory, OpenFileRO, CreateFile, OpenFileWO, CalcFileCRC32


class NodeError(Exception):
    """A startup problem the user must fix (unknown vehicle, bad stream name...)."""


def _follower(cfg: Config, name: str) -> Follower:
    for f in cfg.team.followers:
        if f.name == name:
            return f
    raise NodeError(f"team.followers: no follower named {name!r} (have {[f.name for f in cfg.team.followers]})")


def mavlink_bind_address(url: str) -> tuple[str, int]:
    """``udp:HOST:PORT`` (or ``udpin:``) -> (HOST, PORT), the address the autopilot binds."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in ("udp", "udpin") or not host or not port.isdigit():
        raise NodeError(f"mavlink {url!r}: the simulated autopilot serves udp:HOST:PORT only")
    return host, int(port)


@dataclass
class _Cached:
    params: tuple
    result: int
    t_s: float


def _finite(*vs: float) -> bool:
    return all(math.isfinite(v) for v in vs)


def _text(s: str) -> bytes:
    return s.encode("ascii", "replace")[:50]


class UavNode:
    """The process's wiring: model, autopilot, MAVLink endpoint, Zenoh publisher."""

    def __init__(self, cfg: Config, name: str, *, vision_from_truth: bool = False) -> None:
        self.cfg = cfg
        self.name = name
        self.follower = f = _follower(cfg, name)
        self.sysid = f.sysid
        self.compid = m2.MAV_COMP_ID_AUTOPILOT1
        self.host, self.port = mavlink_bind_address(f.mavlink)
        self.vision_from_truth = vision_from_truth
        intervals: dict[int, float] = {}
        for stream, hz in cfg.sim.uav.telemetry_hz.items():
            if stream not in STREAMS:
                raise NodeError(f"sim.uav.telemetry_hz: unknown stream {stream!r} (supported: {', '.join(STREAMS)})")
            intervals[STREAMS[stream]] = 1.0 / hz if hz > 0 else 0.0
        self.default_intervals_s = intervals
        self.key = signing_key_from_config(cfg.mavlink)

        try:
            params = autopilot_params(cfg, f)
        except ParamError as exc:
            raise NodeError(f"sim.uav.params: {exc}") from None
        self.params = params
        self.mav_type = int(self.params["MAV_TYPE"])  # PX4: applies at start
        now = time.monotonic()
        self.boot_s = now
        self.sim = SimUav(cfg, name, t0_s=now, params=params)
        self.quad, self.ap = self.sim.quad, self.sim.ap
        self.dt_s, self.n_att = self.sim.dt_s, self.sim.n_att
        self._cache: dict[tuple, _Cached] = {}
        self._trace = Trace(name)
        self._counters = {
            "overruns": 0,
            "lag_resets": 0,
            "attitude_ticks": 0,
            "setpoints": 0,
            "attitude_targets": 0,
            "position_targets": 0,
            "setpoints_rejected": 0,
            "vision": 0,
            "not_for_us": 0,
            "unhandled": 0,
            "commands": 0,
            "truth_published": 0,
            "handler_errors": 0,
        }
        self._last_error_report_s = -math.inf
        self._latency_s: deque[float] = deque(maxlen=20000)
        self._pending_sp_rx: float | None = None
        self._truth_seq = 0
        self._cpu_windows: list[float] = []
        """Main-thread CPU % of each ~1 s window (SYS_STATUS.load, the stats line)."""
        self._cpu_total = 0.0
        self.server: MavlinkServer | None = None

    # ------------------------------------------------------------------ time

    def _boot_ms(self, now_s: float) -> int:
        return int((now_s - self.boot_s) * 1000.0) & 0xFFFFFFFF

    # ------------------------------------------------------------------ the loop

    def run(self, stop, *, duration_s: float | None = None) -> int:
        cfg = self.cfg
        with MavlinkServer(
            self.host,
            self.port,
            sysid=self.sysid,
            compid=self.compid,
            signing_key=self.key,
            default_intervals_s=self.default_intervals_s,
            peer_timeout_s=_PEER_TIMEOUT_S,
        ) as server, Bus(zenoh_settings(cfg, role="uav"), deployment=cfg.deployment.name, node=self.name) as bus:
            self.server = server
            truth_pub = bus.publisher(bus.keys.truth(self.name), Truth)
            host, port = server.address
            ready(f"uav {self.name} sysid {self.sysid} mavlink udp:{host}:{port}")
            self._loop(server, truth_pub, stop, duration_s)
        self._print_stats()
        return 0

    def _loop(self, server: MavlinkServer, truth_pub, stop, duration_s: float | None) -> None:
        sim = self.sim
        dt, n_att = sim.dt_s, sim.n_att
        att_period = dt * n_att
        t0 = sim.t0_s
        next_hb = time.monotonic()
        vision_period = 1.0 / self.cfg.mocap.rate_hz
        next_vision = next_hb
        quad, ap = sim.quad, sim.ap
        cpu0, wall0 = time.process_time(), time.monotonic()
        cpu_mark, wall_mark = cpu0, wall0
        t_end = None if duration_s is None else wall0 + duration_s
        fd = server.fileno()
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            due = int((now - t0) / dt) + 1  # every step whose time has come
            if due - sim.k > _MAX_CATCHUP_S / dt:
                # A stall (suspended, swapped): do not replay it, restart the clock.
                self._counters["lag_resets"] += 1
                sim.skip_to(due - n_att)
            while sim.k < due:
                if sim.tick_due:
                    t_tick = sim.t_s
                    if now - t_tick > att_period:
                        self._counters["overruns"] += 1
                    if self.vision_from_truth and t_tick >= next_vision:
                        next_vision += vision_period
                        if next_vision < t_tick:
                            next_vision = t_tick + vision_period
                        ap.vision(t_tick, stamp_s=t_tick, position_m=quad.position_m, quaternion_wxyz=quad.quaternion_wxyz)
                sim.step()
                if (sim.k - 1) % n_att == 0:
                    self._counters["attitude_ticks"] += 1
                    if self._pending_sp_rx is not None:
                        self._latency_s.append(time.monotonic() - self._pending_sp_rx)
                        self._pending_sp_rx = None
                    self._publish_truth(truth_pub, t_tick)
            now = time.monotonic()
            if now >= next_hb:
                next_hb += _HEARTBEAT_PERIOD_S
                if next_hb < now:
                    next_hb = now + _HEARTBEAT_PERIOD_S
                server.send(self._heartbeat())
                server.expire(now)
                cpu, wall = time.process_time(), time.monotonic()
                self._cpu_windows.append(100.0 * (cpu - cpu_mark) / max(wall - wall_mark, 1e-6))
                cpu_mark, wall_mark = cpu, wall
            self._send_events()
            self._service_streams(now)
            # Sleep until the next attitude tick, waking for any datagram.
            next_tick = t0 + ((sim.k + n_att - 1) // n_att) * n_att * dt
            timeout = next_tick - time.monotonic()
            if timeout > 0.0:
                readable, _, _ = select.select([fd], [], [], timeout)
            else:
                readable = [fd]
            if readable:
                rx_now = time.monotonic()
                for peer, msg in server.receive(rx_now):
                    self._handle(peer, msg, rx_now)
        self._cpu_total = 100.0 * (time.process_time() - cpu0) / max(time.monotonic() - wall0, 1e-6)

    def _publish_truth(self, pub, t_s: float) -> None:
        q = self.quad
        self._truth_seq += 1
        pub.put(
            Truth(
                t_ns=int(t_s * 1e9),
                seq=self._truth_seq,
                vehicle=self.name,
                position_m=q.position_m,
                quaternion_wxyz=q.quaternion_wxyz,
                velocity_mps=q.velocity_mps,
                rates_radps=q.rates_radps,
            )
        )
        self._counters["truth_published"] += 1

    def stats(self) -> dict:
        lat = sorted(self._latency_s)

        def pct(p: float) -> float:
            return round(1e3 * lat[min(len(lat) - 1, int(p * len(lat)))], 3) if lat else 0.0

        windows = self._cpu_windows
        srv = self.server.counters.as_dict() if self.server is not None else {}
        return {
            **self._counters,
            "cpu_percent": round(self._cpu_total, 2),
            "cpu_percent_max_1s": round(max(windows[1:], default=0.0), 2),
            "setpoint_to_motor_ms": {"p50": pct(0.5), "p99": pct(0.99), "max": pct(1.0) if lat else 0.0},
            "autopilot": {
                "setpoints_rejected": self.ap.setpoints_rejected,
                "vision_accepted": self.ap.vision_accepted,
                "vision_rejected": self.ap.vision_rejected,
                "nonfinite_motor_inputs": self.quad.nonfinite_inputs,
            },
            "mavlink": srv,
        }

    def _print_stats(self) -> None:
        self._trace.close()
        print(f"uav {self.name} stats {json.dumps(self.stats(), separators=(',', ':'))}", flush=True)

    # ------------------------------------------------------------------ outgoing

    def _heartbeat(self):
        main, sub = self.ap.custom_mode
        return self.server.encoder.heartbeat_encode(
            self.mav_type,
            m2.MAV_AUTOPILOT_PX4,
            self.ap.base_mode,
            px4_custom_mode(main, sub),
            self.ap.system_status,
        )

    def _send_events(self) -> None:
        ev = self.ap.events
        while ev:
            severity, text = ev.pop(0)
            self.server.send(self.server.encoder.statustext_encode(severity, _text(text)))

    def _service_streams(self, now: float) -> None:
        server = self.server
        for peer in server.peers():
            for msg_id in server.due(peer, now):
                msg = self._build(msg_id, now)
                if msg is not None:
                    server.send(msg, peer)
            for _ in range(_PARAMS_PER_TICK):
                if not peer.outbox:
                    break
                server.send(peer.outbox.popleft(), peer)

    def _att_ned(self):
        roll, pitch, yaw = self.ap.rpy_rad
        q = frames.quat_enu_flu_to_ned_frd(frames.quat_from_euler(roll, pitch, yaw))
        return q, frames.flu_to_frd(self.ap.rates_radps)

    def _geodetic(self, p_enu) -> tuple[int, int, int]:
        lat = ORIGIN_LAT_DEG + math.degrees(p_enu[1] / _EARTH_RADIUS_M)
        lon = ORIGIN_LON_DEG + math.degrees(p_enu[0] / (_EARTH_RADIUS_M * math.cos(math.radians(ORIGIN_LAT_DEG))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((ORIGIN_ALT_M + p_enu[2]) * 1000.0))

    def _build(self, msg_id: int, now: float):
        """The message ``msg_id`` as of now; None when there is nothing to say yet."""
        enc, ap = self.server.encoder, self.ap
        tb = self._boot_ms(now)
        if msg_id == m2.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if msg_id == m2.MAVLINK_MSG_ID_SYS_STATUS:
            bat = ap.battery
            health = _SENSORS if ap.position_valid else _SENSORS & ~_POSITION_SENSORS
            if not ap.armed and ap.arming_blocker(now) is not None:
                health &= ~m2.MAV_SYS_STATUS_PREARM_CHECK  # MAVSDK's is_armable
            load = int(min(1000.0, 10.0 * (self._cpu_windows[-1] if self._cpu_windows else 0.0)))
            c, sc = self._counters, self.server.counters

            def u16(v: int) -> int:
                return min(int(v), 0xFFFF)

            # errors_comm: frames dropped (malformed, bad signature); errors_count1..4 (the
            # autopilot-specific ones): setpoints rejected, vision rejected, frames of
            # unknown or unhandled types, loop overruns.
            return enc.sys_status_encode(
                _SENSORS, _SENSORS, health, load, int(bat.voltage_v * 1000), int(bat.current_a * 100),
                int(round(bat.remaining * 100)), 0, u16(sc.malformed + sc.bad_signature),
                u16(c["setpoints_rejected"] + ap.setpoints_rejected), u16(ap.vision_rejected),
                u16(sc.unknown_id + c["unhandled"] + c["handler_errors"]), u16(c["overruns"]),
            )
        if msg_id == m2.MAVLINK_MSG_ID_SYSTEM_TIME:
            return enc.system_time_encode(int(time.time() * 1e6), tb)
        if msg_id == m2.MAVLINK_MSG_ID_ATTITUDE:
            q, w = self._att_ned()
            roll, pitch, yaw = frames.euler_from_quat(q)
            return enc.attitude_encode(tb, roll, pitch, yaw, *w)
        if msg_id == m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q, w = self._att_ned()
            return enc.attitude_quaternion_encode(tb, *q, *w, (0.0, 0.0, 0.0, 0.0))
        if msg_id == m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if ap.position_m is None:
                return None
            pn, vn = frames.enu_to_ned(ap.position_m), frames.enu_to_ned(ap.velocity_mps)
            return enc.local_position_ned_encode(tb, *pn, *vn)
        if msg_id == m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if ap.position_m is None:
                return None
            lat, lon, alt = self._geodetic(ap.position_m)
            home_z = ap.home_m[2] if ap.home_m is not None else 0.0
            vn = frames.enu_to_ned(ap.velocity_mps)
            hdg = int(round(math.degrees(frames.yaw_enu_to_ned(ap.rpy_rad[2])) % 360.0 * 100)) % 36000
            return enc.global_position_int_encode(
                tb, lat, lon, alt, int(round((ap.position_m[2] - home_z) * 1000)),
                *(int(round(v * 100)) for v in vn), hdg,
            )
        if msg_id == m2.MAVLINK_MSG_ID_VFR_HUD:
            v = ap.velocity_mps
            z = ap.position_m[2] if ap.position_m is not None else 0.0
            heading = int(round(math.degrees(frames.yaw_enu_to_ned(ap.rpy_rad[2])))) % 360
            gs = math.hypot(v[0], v[1])
            return enc.vfr_hud_encode(gs, gs, heading, int(round(100 * ap.thrust)), ORIGIN_ALT_M + z, v[2])
        if msg_id == m2.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            t = ap.attitude_target
            if t is None:
                return None
            q = frames.quat_enu_flu_to_ned_frd(frames.quat_from_euler(t.roll_rad, t.pitch_rad, t.yaw_rad))
            return enc.attitude_target_encode(tb, _AT_ROLL_RATE | _AT_PITCH_RATE, q, 0.0, 0.0, -t.yaw_rate_radps, t.thrust)
        if msg_id == m2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            t = ap.position_target
            if t is None:
                return None
            pn, vn, an = frames.enu_to_ned(t.position_m), frames.enu_to_ned(t.velocity_mps), frames.enu_to_ned(t.accel_mps2)
            return enc.position_target_local_ned_encode(
                tb, m2.MAV_FRAME_LOCAL_NED, 0, *pn, *vn, *an, frames.yaw_enu_to_ned(t.yaw_rad), -t.yaw_rate_radps
            )
        if msg_id == m2.MAVLINK_MSG_ID_BATTERY_STATUS:
            bat = ap.battery
            cell_mv = int(bat.voltage_v / ap_mod.BATTERY_CELLS * 1000)
            cells = [cell_mv] * ap_mod.BATTERY_CELLS + [0xFFFF] * (10 - ap_mod.BATTERY_CELLS)
            return enc.battery_status_encode(
                0, m2.MAV_BATTERY_FUNCTION_ALL, m2.MAV_BATTERY_TYPE_LIPO, 0x7FFF, cells,
                int(bat.current_a * 100), int(bat.consumed_mah), -1, int(round(bat.remaining * 100)),
                0, m2.MAV_BATTERY_CHARGE_STATE_OK,
            )
        if msg_id == m2.MAVLINK_MSG_ID_HOME_POSITION:
            h = ap.home_m
            if h is None:
                return None
            lat, lon, alt = self._geodetic(h)
            hn = frames.enu_to_ned(h)
            return enc.home_position_encode(lat, lon, alt, *hn, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(time.time() * 1e6))
        if msg_id == m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return enc.extended_sys_state_encode(m2.MAV_VTOL_STATE_MC, int(ap.landed_state))
        if msg_id == m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            uid = _UID_BASE | self.sysid
            custom = list(b"tandem\x00\x00")
            return enc.autopilot_version_encode(
                CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, custom, [0] * 8, [0] * 8, 0, 0, uid,
                list(uid.to_bytes(8, "big")) + [0] * 10,
            )
        return None

    # ------------------------------------------------------------------ incoming

    def _for_us(self, target_system: int, target_component: int, *, broadcast_ok: bool = False) -> bool:
        if target_system == 0 and broadcast_ok:
            return True
        return target_system == self.sysid and target_component in (self.compid, 0)

    def _handle(self, peer: Peer, msg, now: float) -> None:
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            self._counters["unhandled"] += 1
            return
        try:
            handler(self, peer, msg, now)
        except Exception as exc:  # noqa: BLE001 - no frame may take the autopilot down
            # A frame that decodes but carries nonsense for its handler: dropped, counted,
            # reported at most every few seconds.
            self._counters["handler_errors"] += 1
            if now - self._last_error_report_s > 5.0:
                self._last_error_report_s = now
                print(f"uav {self.name}: dropped {kind} ({type(exc).__name__}: {exc}); "
                      f"{self._counters['handler_errors']} so far", file=sys.stderr, flush=True)

    # --- commands

    def _ack(self, peer: Peer, msg, command: int, result: int) -> None:
        self.server.send(
            self.server.encoder.command_ack_encode(command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
            peer,
        )

    def _on_command_long(self, peer: Peer, msg, now: float) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(peer, msg, now, msg.command, p, msg.target_system, msg.target_component,
                      confirmation=msg.confirmation, frame=None)

    def _on_command_int(self, peer: Peer, msg, now: float) -> None:
        x = math.nan if msg.x == 0x7FFFFFFF else msg.x * 1e-7
        y = math.nan if msg.y == 0x7FFFFFFF else msg.y * 1e-7
        p = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
        self._command(peer, msg, now, msg.command, p, msg.target_system, msg.target_component,
                      confirmation=0, frame=msg.frame)

    def _command(self, peer, msg, now, command, p, target_system, target_component, *, confirmation, frame) -> None:
        broadcast_ok = command == m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
        if not self._for_us(target_system, target_component, broadcast_ok=broadcast_ok):
            self._counters["not_for_us"] += 1
            return
        self._counters["commands"] += 1
        key = (peer.address, msg.get_srcSystem(), msg.get_srcComponent(), command)
        prev = self._cache.get(key)
        if confirmation > 0 and prev is not None and prev.params == p and now - prev.t_s < _RETRY_WINDOW_S:
            self._ack(peer, msg, command, prev.result)  # a retry: the first answer again
            return
        result = self._execute(peer, now, command, p, frame)
        if result is None:
            return
        self._cache[key] = _Cached(p, int(result), now)
        if len(self._cache) > 256:
            for k in [k for k, c in self._cache.items() if now - c.t_s > _RETRY_WINDOW_S]:
                del self._cache[k]
        self._ack(peer, msg, command, result)

    def _execute(self, peer: Peer, now: float, command: int, p, frame) -> int | None:
        ap = self.ap
        if command == m2.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - ap_mod.FORCE_MAGIC) < 0.5
            if p[0] == 1.0:
                return ap.arm(now, force=force)
            if p[0] == 0.0:
                return ap.disarm(now, force=force)
            return Result.DENIED
        if command == m2.MAV_CMD_DO_SET_MODE:
            if not _finite(p[0], p[1], p[2]):
                return Result.DENIED
            if not int(p[0]) & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return Result.DENIED
            return ap.set_mode(now, int(p[1]), int(p[2]))
        if command == m2.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(now, self._takeoff_height(p[6], frame))
        if command == m2.MAV_CMD_NAV_LAND:
            return ap.land(now)
        if command == m2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.set_mode(now, ap_mod.MAIN_AUTO, ap_mod.SUB_RTL)
        if command == m2.MAV_CMD_REQUEST_MESSAGE:
            return self._send_requested(peer, int(p[0]) if math.isfinite(p[0]) else -1, now)
        if command == m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._send_requested(peer, m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)
        if command == m2.MAV_CMD_GET_HOME_POSITION:
            return self._send_requested(peer, m2.MAVLINK_MSG_ID_HOME_POSITION, now)
        if command == m2.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if msg_id not in STREAMS.values() or not math.isfinite(p[1]):
                return Result.FAILED  # PX4: unknown stream (or HEARTBEAT) -> FAILED
            interval_us = p[1]
            if interval_us == 0:
                interval = self.default_intervals_s.get(msg_id, 0.0)
            elif interval_us < 0:
                interval = 0.0
            else:
                interval = interval_us * 1e-6
            self.server.set_interval(peer, msg_id, interval, now)
            return Result.ACCEPTED
        if command == m2.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if msg_id == m2.MAVLINK_MSG_ID_HEARTBEAT:
                us = int(_HEARTBEAT_PERIOD_S * 1e6)
            elif msg_id in STREAMS.values():
                iv = peer.intervals_s.get(msg_id, 0.0)
                us = int(round(iv * 1e6)) if iv > 0 else -1
            else:
                us = 0  # "not available"
            self.server.send(self.server.encoder.message_interval_encode(max(0, msg_id), us), peer)
            return Result.ACCEPTED
        return Result.UNSUPPORTED

    def _takeoff_height(self, alt_amsl: float, frame) -> float | None:
        here = self.ap.position_m[2] if self.ap.position_m is not None else 0.0
        if not math.isfinite(alt_amsl):
            return None
        if frame in (m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            home = self.ap.home_m[2] if self.ap.home_m is not None else 0.0
            h = home + alt_amsl - here
        else:
            h = alt_amsl - ORIGIN_ALT_M - here
        return h if h >= 0.5 else None

    def _send_requested(self, peer: Peer, msg_id: int, now: float) -> int:
        if msg_id not in STREAMS.values() and msg_id not in _ON_REQUEST:
            return Result.DENIED  # PX4: no such stream -> DENIED
        msg = self._build(msg_id, now)
        if msg is None:
            return Result.DENIED  # e.g. HOME_POSITION before there is a home
        self.server.send(msg, peer)
        return Result.ACCEPTED

    def _on_set_mode(self, peer: Peer, msg, now: float) -> None:
        if msg.target_system != self.sysid:
            self._counters["not_for_us"] += 1
            return
        if msg.base_mode & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.ap.set_mode(now, *px4_main_sub(msg.custom_mode))

    # --- parameters

    def _param_value(self, index: int):
        spec = SPECS[index]
        value = self.params[spec.name]
        return self.server.encoder.param_value_encode(
            spec.name.encode("ascii"), encode_wire(spec, value), spec.param_type, len(SPECS), index
        )

    def _on_param_request_list(self, peer: Peer, msg, now: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self._counters["not_for_us"] += 1
            return
        peer.outbox.extend(self._param_value(i) for i in range(len(SPECS)))

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, (bytes, bytearray)):
            raw = raw.decode("ascii", "replace")
        return raw.split("\x00", 1)[0]

    def _on_param_request_read(self, peer: Peer, msg, now: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self._counters["not_for_us"] += 1
            return
        index = msg.param_index if msg.param_index >= 0 else Params.index(self._param_name(msg.param_id))
        if 0 <= index < len(SPECS):
            self.server.send(self._param_value(index), peer)
        # Unknown: nothing, as PX4 (newer PX4 would send PARAM_ERROR).

    def _on_param_set(self, peer: Peer, msg, now: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self._counters["not_for_us"] += 1
            return
        name = self._param_name(msg.param_id)
        index = Params.index(name)
        if index < 0:
            return  # unknown parameter: ignored, as PX4
        spec = SPECS[index]
        want_int = spec.param_type == MAV_PARAM_TYPE_INT32
        if (msg.param_type == MAV_PARAM_TYPE_INT32) == want_int:
            self.params.set(name, decode_wire(msg.param_type, msg.param_value))
            # Every link hears the new value, so each ground station stays in sync.
            self.server.send(self._param_value(index))
        else:
            # Type mismatch: keep the value and tell the sender what it is (and its type).
            self.server.send(self._param_value(index), peer)

    # --- missions (always empty)

    def _on_mission_request_list(self, peer: Peer, msg, now: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self.server.send(self.server.encoder.mission_count_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type), peer)

    def _mission_ack(self, peer: Peer, msg, result: int) -> None:
        self.server.send(self.server.encoder.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type), peer)

    def _on_mission_clear_all(self, peer: Peer, msg, now: float) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            self._mission_ack(peer, msg, m2.MAV_MISSION_ACCEPTED)

    def _on_mission_count(self, peer: Peer, msg, now: float) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            self._mission_ack(peer, msg, m2.MAV_MISSION_ACCEPTED if msg.count == 0 else m2.MAV_MISSION_NO_SPACE)

    def _on_mission_request(self, peer: Peer, msg, now: float) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            self._mission_ack(peer, msg, m2.MAV_MISSION_INVALID_SEQUENCE)

    # --- time, ping, ftp

    def _on_timesync(self, peer: Peer, msg, now: float) -> None:
        if msg.tc1 == 0:
            self.server.send(self.server.encoder.timesync_encode(time.monotonic_ns(), msg.ts1), peer)

    def _on_ping(self, peer: Peer, msg, now: float) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            self.server.send(self.server.encoder.ping_encode(
                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), peer)

    def _on_ftp(self, peer: Peer, msg, now: float) -> None:
        if msg.target_system != self.sysid:
            return
        req = bytes(msg.payload)
        seq = int.from_bytes(req[0:2], "little")
        session, opcode = req[2], req[3]
        if opcode in (_FTP_TERMINATE, _FTP_RESET):
            reply, size, data = _FTP_ACK, 0, b""
        else:
            err = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_OPENS else _FTP_ERR_UNKNOWN_COMMAND
            reply, size, data = _FTP_NAK, 1, bytes([err])
        payload = ((seq + 1) & 0xFFFF).to_bytes(2, "little") + bytes([session, reply, size, opcode, 0, 0]) + bytes(4) + data
        self.server.send(self.server.encoder.file_transfer_protocol_encode(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload.ljust(251, b"\x00"))), peer)

    # --- setpoints

    def _setpoint_taken(self, ok: bool, now: float) -> None:
        if ok:
            self._counters["setpoints"] += 1
            if self._pending_sp_rx is None:
                self._pending_sp_rx = now
        else:
            self._counters["setpoints_rejected"] += 1

    def _on_set_attitude_target(self, peer: Peer, msg, now: float) -> None:
        self._trace("sp", msg.get_seq(), time.monotonic_ns())
        self._counters["attitude_targets"] += 1
        if not self._for_us(msg.target_system, msg.target_component):
            self._counters["not_for_us"] += 1
            return
        try:
            cmd = codec.decode_attitude_target(msg)
        except codec.CodecError:  # NaN/inf in a field in use, a zero quaternion: PX4 drops it too
            self._setpoint_taken(False, now)
            return
        sp = AttitudeSetpoint(quaternion_wxyz=cmd.quaternion_wxyz, body_rates_radps=cmd.body_rates_flu_radps,
                              thrust=cmd.thrust)
        self._setpoint_taken(self.ap.attitude_setpoint(now, sp), now)

    def _on_set_position_target_local_ned(self, peer: Peer, msg, now: float) -> None:
        self._trace("sp", msg.get_seq(), time.monotonic_ns())
        self._counters["position_targets"] += 1
        if not self._for_us(msg.target_system, msg.target_component):
            self._counters["not_for_us"] += 1
            return
        try:
            cmd = codec.decode_position_target(msg)
        except codec.CodecError:  # a frame PX4 does not take, nothing given, NaN in use
            self._setpoint_taken(False, now)
            return
        p_enu, v_enu, a_enu = cmd.position_m, cmd.velocity_mps, cmd.accel_mps2
        if cmd.coordinate_frame != m2.MAV_FRAME_LOCAL_NED:
            here = self.ap.position_m
            if here is None:  # body frames need to know where the vehicle is
                self._setpoint_taken(False, now)
                return
            p_enu, v_enu, a_enu = codec.from_body_frame(
                cmd.coordinate_frame, p_enu, v_enu, a_enu, here_m=here, yaw_rad=self.ap.rpy_rad[2]
            )
        sp = PositionSetpoint(
            position_m=p_enu,
            velocity_mps=v_enu,
            accel_mps2=a_enu,
            yaw_rad=cmd.yaw_rad,
            yaw_rate_radps=cmd.yaw_rate_radps,
        )
        self._setpoint_taken(self.ap.position_setpoint(now, sp), now)

    # --- vision

    def _vision(self, now: float, msg, decode) -> None:
        try:
            pose = decode(msg)
        except codec.CodecError:  # NaN, a zero quaternion, a frame that is no world frame
            self.ap.vision_rejected += 1
            return
        self.ap.vision(now, stamp_s=pose.stamp_s, position_m=pose.position_m, quaternion_wxyz=pose.quaternion_wxyz)
        self._counters["vision"] += 1

    def _on_vision_position_estimate(self, peer: Peer, msg, now: float) -> None:
        self._vision(now, msg, codec.decode_vision_position_estimate)

    def _on_odometry(self, peer: Peer, msg, now: float) -> None:
        self._vision(now, msg, codec.decode_odometry)

    def _on_att_pos_mocap(self, peer: Peer, msg, now: float) -> None:
        self._vision(now, msg, codec.decode_att_pos_mocap)

    def _on_ignore(self, peer: Peer, msg, now: float) -> None:
        pass


_HANDLERS = {
    "COMMAND_LONG": UavNode._on_command_long,
    "COMMAND_INT": UavNode._on_command_int,
    "SET_MODE": UavNode._on_set_mode,
    "PARAM_REQUEST_LIST": UavNode._on_param_request_list,
    "PARAM_REQUEST_READ": UavNode._on_param_request_read,
    "PARAM_SET": UavNode._on_param_set,
    "MISSION_REQUEST_LIST": UavNode._on_mission_request_list,
    "MISSION_CLEAR_ALL": UavNode._on_mission_clear_all,
    "MISSION_COUNT": UavNode._on_mission_count,
    "MISSION_REQUEST_INT": UavNode._on_mission_request,
    "MISSION_REQUEST": UavNode._on_mission_request,
    "TIMESYNC": UavNode._on_timesync,
    "PING": UavNode._on_ping,
    "FILE_TRANSFER_PROTOCOL": UavNode._on_ftp,
    "SET_ATTITUDE_TARGET": UavNode._on_set_attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": UavNode._on_set_position_target_local_ned,
    "VISION_POSITION_ESTIMATE": UavNode._on_vision_position_estimate,
    "ODOMETRY": UavNode._on_odometry,
    "ATT_POS_MOCAP": UavNode._on_att_pos_mocap,
    # Heard and deliberately not acted on (a GCS's own status, acks, legacy stream requests).
    "HEARTBEAT": UavNode._on_ignore,
    "SYSTEM_TIME": UavNode._on_ignore,
    "COMMAND_ACK": UavNode._on_ignore,
    "MISSION_ACK": UavNode._on_ignore,
    "REQUEST_DATA_STREAM": UavNode._on_ignore,
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vehicles_sim uav", description="simulated PX4-like quadrotor autopilot")
    p.add_argument("--config", type=pathlib.Path, default=None)
    p.add_argument("--name", default=None, help="the follower this process simulates (default: the first)")
    p.add_argument("--vision-from-truth", action="store_true",
                   help="feed the autopilot's vision input from the model's own pose (a perfect onboard mocap)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = p.parse_args(argv)
    cfg = load_config_or_exit(args.config, prog="uav")
    name = args.name or cfg.team.followers[0].name
    stop = install_stop_signals()
    try:
        node = UavNode(cfg, name, vision_from_truth=args.vision_from_truth)
    except NodeError as exc:
        print(f"uav: config error: {args.config or 'default config'}: {exc}", file=sys.stderr, flush=True)
        return 2
    try:
        return node.run(stop, duration_s=args.duration)
    except OSError as exc:
        print(f"uav {name}: {exc}", file=sys.stderr, flush=True)
        return 1
