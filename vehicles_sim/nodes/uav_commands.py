"""What the simulated PX4-like autopilot does with what it hears: one handler per
MAVLink message type (:data:`HANDLERS`) and one per MAV_CMD (:data:`COMMANDS`).

A handler takes the node (:class:`~vehicles_sim.nodes.uav_node.UavNode`), the peer the
frame came from, the frame and the wall time; it replies to that peer through
``node.server``. Only frames addressed to our sysid (and component 1 or 0) are acted on;
others are ignored (and counted as ``not_for_us`` where a GCS could mistake silence for
loss). What it takes (PX4's behaviour unless noted):

- Commands (COMMAND_LONG and COMMAND_INT, ACK to the sender): COMPONENT_ARM_DISARM,
  DO_SET_MODE, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, REQUEST_MESSAGE,
  SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES,
  GET_HOME_POSITION; anything else UNSUPPORTED (PROTOCOL_VERSION is not in pymavlink's
  dialects, so REQUEST_PROTOCOL_VERSION is too); the legacy SET_MODE message as
  DO_SET_MODE (no ack, as PX4). A COMMAND_LONG retry (same command and parameters,
  confirmation > 0, within 3 s) is answered with the first result, not executed again.
- NAV_TAKEOFF: param7 is an AMSL altitude (PX4's meaning) against the vehicle's fixed
  origin (:data:`~vehicles_sim.nodes.uav_telemetry.ORIGIN_ALT_M`; GLOBAL_RELATIVE_ALT
  frames: above home); NaN, or an altitude less than 0.5 m above the vehicle, means
  ``MIS_TAKEOFF_ALT`` above it.
- Parameters (:mod:`vehicles_sim.autopilot.px4_params`, PX4 bytewise encoding); missions
  (always empty: lists answer MISSION_COUNT 0 per mission type, clear-all and an upload
  of 0 items are acked ACCEPTED, other uploads NO_SPACE); TIMESYNC (tc1 = our monotonic
  ns); PING; MAVLink FTP (an empty file system: every open NAKs FileNotFound, so
  MAVProxy falls back to the parameter protocol at once).
- Setpoints SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED;
  BODY_NED/BODY_OFFSET_NED velocities and offsets rotated by the heading), with type_mask;
  vision VISION_POSITION_ESTIMATE, ODOMETRY (MAV_FRAME_LOCAL_NED or LOCAL_FRD; pose only)
  and ATT_POS_MOCAP: all decoded by the shared
  :mod:`~gcs.adapters.links.mavlink.codec`, which refuses NaN in a field in use.
- ArduPilot flavour (the follower's ``autopilot = "ardupilot"``): DO_SET_MODE and SET_MODE
  carry ArduCopter mode numbers (GUIDED 4, LAND 9, BRAKE 17, GUIDED_NOGPS 20...);
  NAV_RETURN_TO_LAUNCH is RTL; parameters are ArduCopter's
  (:mod:`vehicles_sim.autopilot.ardupilot_params`, values cast to float, a PARAM_SET of
  any type taken and cast); SET_GPS_GLOBAL_ORIGIN sets the EKF origin (answered with
  GPS_GLOBAL_ORIGIN to every link); the heartbeat of SYSID_MYGCS feeds the GCS failsafe.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

# First: importing it sets MAVLINK20 before anything imports pymavlink.
from vehicles_sim.nodes.mavlink_server import Peer, mavlink2  # noqa: I001

from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.flavours import px4_main_sub
from vehicles_sim.autopilot import commander as ap_commander
from vehicles_sim.autopilot import types as ap_mod
from vehicles_sim.autopilot.commander import AttitudeSetpoint, PositionSetpoint, Result
from vehicles_sim.nodes import uav_telemetry as telemetry

if TYPE_CHECKING:
    from vehicles_sim.nodes.uav_node import UavNode

m2 = mavlink2

RETRY_WINDOW_S = 3.0

# MAVLink FTP (the subset needed to say "no such file").
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_TERMINATE, _FTP_RESET = 1, 2
_FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 7, 10
_FTP_OPENS = {3, 4, 6, 7, 14}  # ListDirectory, OpenFileRO, CreateFile, OpenFileWO, CalcFileCRC32

Handler = Callable[["UavNode", Peer, object, float], None]
"""``handler(node, peer, msg, now_s)``."""
Command = Callable[["UavNode", Peer, float, tuple, "int | None"], "int | None"]
"""``command(node, peer, now_s, params7, frame) -> MAV_RESULT``, None: no ACK (it
answered otherwise). ``frame`` is COMMAND_INT's, None for COMMAND_LONG."""


def _finite(*vs: float) -> bool:
    return all(math.isfinite(v) for v in vs)


def _int_param(v: float) -> int:
    """A message id (or similar) param: -1 when NaN/inf, which no table holds."""
    return int(v) if math.isfinite(v) else -1


def for_us(node: UavNode, target_system: int, target_component: int, *, broadcast_ok: bool = False) -> bool:
    if target_system == 0 and broadcast_ok:
        return True
    return target_system == node.sysid and target_component in (node.compid, 0)


def _addressed(node: UavNode, msg) -> bool:
    """For us, else counted as not_for_us (parameter and setpoint traffic)."""
    if for_us(node, msg.target_system, msg.target_component):
        return True
    node.counters["not_for_us"] += 1
    return False


# --- the retry cache --------------------------------------------------------------------


@dataclass
class _Cached:
    params: tuple
    result: int
    t_s: float


class RetryCache:
    """The first result of each (link, sender, command), so that a COMMAND_LONG resent
    with confirmation > 0 (its ACK was lost) is answered again, not executed twice."""

    def __init__(self, window_s: float = RETRY_WINDOW_S, max_size: int = 256) -> None:
        self.window_s = window_s
        self.max_size = max_size
        self._cache: dict[tuple, _Cached] = {}

    def retry_result(self, key: tuple, params: tuple, now_s: float) -> int | None:
        """The result of the same command with the same params within the window, or None."""
        prev = self._cache.get(key)
        if prev is not None and prev.params == params and now_s - prev.t_s < self.window_s:
            return prev.result
        return None

    def put(self, key: tuple, params: tuple, result: int, now_s: float) -> None:
        self._cache[key] = _Cached(params, int(result), now_s)
        if len(self._cache) > self.max_size:
            for k in [k for k, c in self._cache.items() if now_s - c.t_s > self.window_s]:
                del self._cache[k]


# --- COMMAND_LONG / COMMAND_INT -----------------------------------------------------------


def _ack(node: UavNode, peer: Peer, msg, command: int, result: int) -> None:
    enc = node.server.encoder
    node.server.send(enc.command_ack_encode(command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), peer)


def on_command_long(node: UavNode, peer: Peer, msg, now: float) -> None:
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    _command(node, peer, msg, now, p, confirmation=msg.confirmation, frame=None)


def on_command_int(node: UavNode, peer: Peer, msg, now: float) -> None:
    # x, y are degE7 (INT32_MAX: unset); as floats they line up with COMMAND_LONG's 5, 6.
    x = math.nan if msg.x == 0x7FFFFFFF else msg.x * 1e-7
    y = math.nan if msg.y == 0x7FFFFFFF else msg.y * 1e-7
    p = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
    _command(node, peer, msg, now, p, confirmation=0, frame=msg.frame)


def _command(node: UavNode, peer: Peer, msg, now: float, p: tuple, *, confirmation: int, frame) -> None:
    command = msg.command
    broadcast_ok = command == m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    if not for_us(node, msg.target_system, msg.target_component, broadcast_ok=broadcast_ok):
        node.counters["not_for_us"] += 1
        return
    node.counters["commands"] += 1
    key = (peer.address, msg.get_srcSystem(), msg.get_srcComponent(), command)
    if confirmation > 0:
        prev = node.retries.retry_result(key, p, now)
        if prev is not None:
            _ack(node, peer, msg, command, prev)  # a retry: the first answer again
            return
    run = COMMANDS.get(command)
    result = Result.UNSUPPORTED if run is None else run(node, peer, now, p, frame)
    if result is None:
        return
    node.retries.put(key, p, int(result), now)
    _ack(node, peer, msg, command, result)


def _arm_disarm(node: UavNode, peer: Peer, now: float, p: tuple, frame) -> int:
    force = abs(p[1] - ap_mod.FORCE_MAGIC) < 0.5
    if p[0] == 1.0:
        return node.ap.arm(now, force=force)
    if p[0] == 0.0:
        return node.ap.disarm(now, force=force)
    return Result.DENIED


def _do_set_mode(node: UavNode, peer: Peer, now: float, p: tuple, frame) -> int:
    if not _finite(p[0], p[1], p[2]):
        return Result.DENIED
    if not int(p[0]) & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return Result.DENIED
    if node.ap.flavour == "ardupilot":
        return node.ap.set_ardupilot_mode(now, int(p[1]))  # param2: the ArduCopter mode number
    return node.ap.set_mode(now, int(p[1]), int(p[2]))


def _return_to_launch(node: UavNode, peer: Peer, now: float, p: tuple, frame) -> int:
    if node.ap.flavour == "ardupilot":
        return node.ap.set_ardupilot_mode(now, ap_commander.AP_RTL)
    return node.ap.set_mode(now, ap_mod.MAIN_AUTO, ap_mod.SUB_RTL)


def takeoff_height(node: UavNode, alt: float, frame) -> float | None:
    """NAV_TAKEOFF's climb in m from param7 (AMSL, or above home in a RELATIVE_ALT
    frame); None (the autopilot's MIS_TAKEOFF_ALT) for NaN or less than 0.5 m."""
    ap = node.ap
    here = ap.position_m[2] if ap.position_m is not None else 0.0
    if not math.isfinite(alt):
        return None
    if frame in (m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        home = ap.home_m[2] if ap.home_m is not None else 0.0
        h = home + alt - here
    else:
        h = alt - telemetry.ORIGIN_ALT_M - here
    return h if h >= 0.5 else None


def _takeoff(node: UavNode, peer: Peer, now: float, p: tuple, frame) -> int:
    return node.ap.takeoff(now, takeoff_height(node, p[6], frame))


def _send_requested(node: UavNode, peer: Peer, msg_id: int, now: float) -> int:
    if msg_id not in telemetry.BUILDERS:
        return Result.DENIED  # PX4: no such stream -> DENIED
    msg = telemetry.build(node, msg_id, now)
    if msg is None:
        return Result.DENIED  # e.g. HOME_POSITION before there is a home
    node.server.send(msg, peer)
    return Result.ACCEPTED


def _set_message_interval(node: UavNode, peer: Peer, now: float, p: tuple, frame) -> int:
    msg_id = _int_param(p[0])
    if msg_id not in telemetry.STREAM_IDS or not math.isfinite(p[1]):
        return Result.FAILED  # PX4: unknown stream (or HEARTBEAT) -> FAILED
    interval_us = p[1]
    if interval_us == 0:
        interval = node.default_intervals_s.get(msg_id, 0.0)
    elif interval_us < 0:
        interval = 0.0
    else:
        interval = interval_us * 1e-6
    node.server.set_interval(peer, msg_id, interval, now)
    return Result.ACCEPTED


def _get_message_interval(node: UavNode, peer: Peer, now: float, p: tuple, frame) -> int:
    msg_id = _int_param(p[0])
    if msg_id == m2.MAVLINK_MSG_ID_HEARTBEAT:
        us = int(telemetry.HEARTBEAT_PERIOD_S * 1e6)
    elif msg_id in telemetry.STREAM_IDS:
        iv = peer.intervals_s.get(msg_id, 0.0)
        us = int(round(iv * 1e6)) if iv > 0 else -1
    else:
        us = 0  # "not available"
    node.server.send(node.server.encoder.message_interval_encode(max(0, msg_id), us), peer)
    return Result.ACCEPTED


COMMANDS: dict[int, Command] = {
    m2.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    m2.MAV_CMD_DO_SET_MODE: _do_set_mode,
    m2.MAV_CMD_NAV_TAKEOFF: _takeoff,
    m2.MAV_CMD_NAV_LAND: lambda node, peer, now, p, frame: node.ap.land(now),
    m2.MAV_CMD_NAV_RETURN_TO_LAUNCH: _return_to_launch,
    m2.MAV_CMD_REQUEST_MESSAGE: lambda node, peer, now, p, frame: _send_requested(
        node, peer, _int_param(p[0]), now),
    m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda node, peer, now, p, frame: _send_requested(
        node, peer, m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now),
    m2.MAV_CMD_GET_HOME_POSITION: lambda node, peer, now, p, frame: _send_requested(
        node, peer, m2.MAVLINK_MSG_ID_HOME_POSITION, now),
    m2.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    m2.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
}
"""Every MAV_CMD this autopilot executes; any other is answered UNSUPPORTED."""


def on_set_mode(node: UavNode, peer: Peer, msg, now: float) -> None:
    if msg.target_system != node.sysid:
        node.counters["not_for_us"] += 1
        return
    if msg.base_mode & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if node.ap.flavour == "ardupilot":
            node.ap.set_ardupilot_mode(now, msg.custom_mode)
        else:
            node.ap.set_mode(now, *px4_main_sub(msg.custom_mode))


# --- parameters ------------------------------------------------------------------------


def _param_value(node: UavNode, index: int):
    params = node.params
    spec = params.specs[index]
    value = params[spec.name]
    return node.server.encoder.param_value_encode(
        spec.name.encode("ascii"), params.wire_value(spec, value), spec.param_type, len(params.specs), index
    )


def _param_name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


def on_param_request_list(node: UavNode, peer: Peer, msg, now: float) -> None:
    if _addressed(node, msg):
        # Queued, drained a few per tick: a burst of a few hundred frames would overflow
        # the client's socket.
        peer.outbox.extend(_param_value(node, i) for i in range(len(node.params.specs)))


def on_param_request_read(node: UavNode, peer: Peer, msg, now: float) -> None:
    if not _addressed(node, msg):
        return
    index = msg.param_index if msg.param_index >= 0 else node.params.index(_param_name(msg.param_id))
    if 0 <= index < len(node.params.specs):
        node.server.send(_param_value(node, index), peer)
    # Unknown: nothing, as PX4 (newer PX4 would send PARAM_ERROR).


def on_param_set(node: UavNode, peer: Peer, msg, now: float) -> None:
    if not _addressed(node, msg):
        return
    name = _param_name(msg.param_id)
    params = node.params
    index = params.index(name)
    if index < 0:
        return  # unknown parameter: ignored, as PX4 and ArduPilot
    spec = params.specs[index]
    value = params.value_from_set(spec, msg.param_type, msg.param_value)
    if value is not None:
        params.set(name, value)
        # Every link hears the new value, so each ground station stays in sync.
        node.server.send(_param_value(node, index))
    else:
        # Type mismatch: keep the value and tell the sender what it is (and its type).
        node.server.send(_param_value(node, index), peer)


# --- missions (always empty) -------------------------------------------------------------


def on_mission_request_list(node: UavNode, peer: Peer, msg, now: float) -> None:
    if for_us(node, msg.target_system, msg.target_component):
        node.server.send(node.server.encoder.mission_count_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type), peer)


def _mission_ack(node: UavNode, peer: Peer, msg, result: int) -> None:
    if for_us(node, msg.target_system, msg.target_component):
        node.server.send(node.server.encoder.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type), peer)


def on_mission_clear_all(node: UavNode, peer: Peer, msg, now: float) -> None:
    _mission_ack(node, peer, msg, m2.MAV_MISSION_ACCEPTED)


def on_mission_count(node: UavNode, peer: Peer, msg, now: float) -> None:
    _mission_ack(node, peer, msg, m2.MAV_MISSION_ACCEPTED if msg.count == 0 else m2.MAV_MISSION_NO_SPACE)


def on_mission_request(node: UavNode, peer: Peer, msg, now: float) -> None:
    _mission_ack(node, peer, msg, m2.MAV_MISSION_INVALID_SEQUENCE)


# --- time, ping, ftp ---------------------------------------------------------------------


def on_timesync(node: UavNode, peer: Peer, msg, now: float) -> None:
    if msg.tc1 == 0:
        node.server.send(node.server.encoder.timesync_encode(time.monotonic_ns(), msg.ts1), peer)


def on_ping(node: UavNode, peer: Peer, msg, now: float) -> None:
    if msg.target_system == 0 and msg.target_component == 0:
        node.server.send(node.server.encoder.ping_encode(
            msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), peer)


def on_ftp(node: UavNode, peer: Peer, msg, now: float) -> None:
    if msg.target_system != node.sysid:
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
    node.server.send(node.server.encoder.file_transfer_protocol_encode(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload.ljust(251, b"\x00"))), peer)


# --- setpoints ---------------------------------------------------------------------------


def _setpoint_heard(node: UavNode, msg, counter: str) -> bool:
    """Trace and count a setpoint frame; True when it is addressed to us. The trace
    stamp is its datagram's arrival (``_rx_ns``, see MavlinkServer.receive), as the
    UGV stamps a drive command in Zenoh's callback and the floor's receiver at recv."""
    node.trace("sp", msg.get_seq(), getattr(msg, "_rx_ns", 0) or time.monotonic_ns())
    node.counters[counter] += 1
    return _addressed(node, msg)


def _setpoint_taken(node: UavNode, ok: bool, now: float) -> None:
    if ok:
        node.counters["setpoints"] += 1
        if node.pending_sp_rx is None:
            node.pending_sp_rx = now  # for setpoint_to_motor_ms
    else:
        node.counters["setpoints_rejected"] += 1


def on_set_attitude_target(node: UavNode, peer: Peer, msg, now: float) -> None:
    if not _setpoint_heard(node, msg, "attitude_targets"):
        return
    try:
        cmd = codec.decode_attitude_target(msg)
    except codec.CodecError:  # NaN/inf in a field in use, a zero quaternion: PX4 drops it too
        _setpoint_taken(node, False, now)
        return
    sp = AttitudeSetpoint(quaternion_wxyz=cmd.quaternion_wxyz, body_rates_radps=cmd.body_rates_flu_radps,
                          thrust=cmd.thrust)
    _setpoint_taken(node, node.ap.attitude_setpoint(now, sp), now)


def on_set_position_target_local_ned(node: UavNode, peer: Peer, msg, now: float) -> None:
    if not _setpoint_heard(node, msg, "position_targets"):
        return
    try:
        cmd = codec.decode_position_target(msg)
    except codec.CodecError:  # a frame PX4 does not take, nothing given, NaN in use
        _setpoint_taken(node, False, now)
        return
    p_enu, v_enu, a_enu = cmd.position_m, cmd.velocity_mps, cmd.accel_mps2
    if cmd.coordinate_frame != m2.MAV_FRAME_LOCAL_NED:
        here = node.ap.position_m
        if here is None:  # body frames need to know where the vehicle is
            _setpoint_taken(node, False, now)
            return
        p_enu, v_enu, a_enu = codec.from_body_frame(
            cmd.coordinate_frame, p_enu, v_enu, a_enu, here_m=here, yaw_rad=node.ap.rpy_rad[2]
        )
    sp = PositionSetpoint(
        position_m=p_enu,
        velocity_mps=v_enu,
        accel_mps2=a_enu,
        yaw_rad=cmd.yaw_rad,
        yaw_rate_radps=cmd.yaw_rate_radps,
    )
    _setpoint_taken(node, node.ap.position_setpoint(now, sp), now)


# --- vision ------------------------------------------------------------------------------


def _vision(decode: Callable[[object], codec.VisionPose]) -> Handler:
    """The handler of one vision message type, decoded by ``decode``."""

    def on_vision(node: UavNode, peer: Peer, msg, now: float) -> None:
        try:
            pose = decode(msg)
        except codec.CodecError:  # NaN, a zero quaternion, a frame that is no world frame
            node.ap.vision_rejected += 1
            return
        node.ap.vision(now, stamp_s=pose.stamp_s, position_m=pose.position_m, quaternion_wxyz=pose.quaternion_wxyz)
        node.counters["vision"] += 1

    return on_vision


def _ignore(node: UavNode, peer: Peer, msg, now: float) -> None:
    pass


def on_heartbeat(node: UavNode, peer: Peer, msg, now: float) -> None:
    # ArduPilot's GCS failsafe watches the heartbeat of its GCS (SYSID_MYGCS) only: a
    # companion's or the mocap's frames (their own sysid) do not keep it quiet.
    if node.ap.flavour == "ardupilot" and msg.get_srcSystem() == int(node.params["SYSID_MYGCS"]):
        node.ap.gcs_heartbeat(now)


def on_set_gps_global_origin(node: UavNode, peer: Peer, msg, now: float) -> None:
    if node.ap.flavour != "ardupilot" or msg.target_system not in (0, node.sysid):
        node.counters["not_for_us"] += 1
        return
    node.ap.set_ekf_origin(now, msg.latitude, msg.longitude, msg.altitude)
    reply = telemetry.gps_global_origin(node, now)
    if reply is not None:
        node.server.send(reply)  # every link learns the origin (ArduPilot announces it)


HANDLERS: dict[str, Handler] = {
    "COMMAND_LONG": on_command_long,
    "COMMAND_INT": on_command_int,
    "SET_MODE": on_set_mode,
    "PARAM_REQUEST_LIST": on_param_request_list,
    "PARAM_REQUEST_READ": on_param_request_read,
    "PARAM_SET": on_param_set,
    "MISSION_REQUEST_LIST": on_mission_request_list,
    "MISSION_CLEAR_ALL": on_mission_clear_all,
    "MISSION_COUNT": on_mission_count,
    "MISSION_REQUEST_INT": on_mission_request,
    "MISSION_REQUEST": on_mission_request,
    "TIMESYNC": on_timesync,
    "PING": on_ping,
    "FILE_TRANSFER_PROTOCOL": on_ftp,
    "SET_ATTITUDE_TARGET": on_set_attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": on_set_position_target_local_ned,
    "VISION_POSITION_ESTIMATE": _vision(codec.decode_vision_position_estimate),
    "ODOMETRY": _vision(codec.decode_odometry),
    "ATT_POS_MOCAP": _vision(codec.decode_att_pos_mocap),
    "SET_GPS_GLOBAL_ORIGIN": on_set_gps_global_origin,
    "HEARTBEAT": on_heartbeat,
    # Heard and deliberately not acted on (a GCS's own status, acks, legacy stream requests).
    "SYSTEM_TIME": _ignore,
    "COMMAND_ACK": _ignore,
    "MISSION_ACK": _ignore,
    "REQUEST_DATA_STREAM": _ignore,
}
"""Every message type the autopilot acts on (or deliberately ignores), by name; any
other is counted ``unhandled``."""
