"""What the simulated PX4-like autopilot sends: one builder per MAVLink message id.

Every builder takes the node (:class:`~vehicles_sim.nodes.uav_node.UavNode`: its
autopilot ``ap``, its ``server`` encoder and counters) and the wall time, and returns
the message as of now, or None when there is nothing true to say yet (e.g.
LOCAL_POSITION_NED before any vision, HOME_POSITION before a home): such a stream stays
silent and a REQUEST_MESSAGE for it is DENIED. The builders are the only place the
node's ENU/FLU state becomes NED/FRD fields (through :mod:`gcs.core.frames`, and the
shared :mod:`~gcs.adapters.links.mavlink.codec` for the two setpoint reports).

- HEARTBEAT 1 Hz (MAV_TYPE from the MAV_TYPE parameter, MAV_AUTOPILOT_PX4, PX4 custom
  modes; in ArduPilot flavour MAV_AUTOPILOT_ARDUPILOTMEGA and ArduCopter mode numbers).
- GPS_GLOBAL_ORIGIN (ArduPilot flavour, :func:`gps_global_origin`): to every link as the
  answer to SET_GPS_GLOBAL_ORIGIN.
- :data:`STREAMS`, per link at ``[sim.uav].telemetry_hz`` (SET_MESSAGE_INTERVAL per
  link): SYS_STATUS, SYSTEM_TIME, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
  GLOBAL_POSITION_INT, VFR_HUD, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED,
  BATTERY_STATUS, HOME_POSITION, EXTENDED_SYS_STATE; on request only (REQUEST_MESSAGE):
  AUTOPILOT_VERSION and HEARTBEAT. SYS_STATUS carries the drop counters: errors_comm
  (malformed and badly signed frames), errors_count1..4 (setpoints rejected, vision
  rejected, unknown/unhandled frames, loop overruns).
- STATUSTEXT for the autopilot's events (arming refusals, failsafes, auto-disarm).
- Geodetic fields (GLOBAL_POSITION_INT, HOME_POSITION, VFR_HUD's altitude) against a
  fixed origin, :data:`ORIGIN_LAT_DEG` ...: the local frame on a spherical Earth.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

# First: importing it sets MAVLINK20 before anything imports pymavlink.
from vehicles_sim.nodes.mavlink_server import mavlink2  # noqa: I001

from gcs.core import frames
from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.flavours import px4_custom_mode
from vehicles_sim.autopilot import types as ap_mod

if TYPE_CHECKING:
    from vehicles_sim.nodes.uav_node import UavNode

m2 = mavlink2

# The local frame's geodetic origin (PX4 SITL's default home, Zurich): GLOBAL_POSITION_INT,
# HOME_POSITION and NAV_TAKEOFF's AMSL altitude are relative to it.
ORIGIN_LAT_DEG = 47.397742
ORIGIN_LON_DEG = 8.545594
ORIGIN_ALT_M = 488.0
_EARTH_RADIUS_M = 6_371_000.0

FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
"""Reported as PX4 v1.15.0 'official' (major, minor, patch, FIRMWARE_VERSION_TYPE)."""
ARDUPILOT_FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255
"""ArduPilot flavour: reported as ArduCopter 4.5.7 'official'."""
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
# ArduPilot casts parameter values to float (C_CAST) rather than copying their bytes.
ARDUPILOT_CAPABILITIES = (CAPABILITIES & ~m2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) | (
    m2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
_UID_BASE = int.from_bytes(b"TANDEM\x00\x00", "big")

HEARTBEAT_PERIOD_S = 1.0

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
STREAM_IDS = frozenset(STREAMS.values())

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

Builder = Callable[["UavNode", float], object]
"""``builder(node, now_s) -> message or None``."""


# --- helpers ------------------------------------------------------------------------------


def boot_ms(node: UavNode, now_s: float) -> int:
    """time_boot_ms of the wall time ``now_s`` (wraps as the uint32 field does)."""
    return int((now_s - node.boot_s) * 1000.0) & 0xFFFFFFFF


def geodetic(p_enu: Sequence[float]) -> tuple[int, int, int]:
    """(lat 1e-7 deg, lon 1e-7 deg, alt mm AMSL) of an ENU point against the origin
    (small-offset equirectangular: metres are a few hundred at most in a lab)."""
    lat = ORIGIN_LAT_DEG + math.degrees(p_enu[1] / _EARTH_RADIUS_M)
    lon = ORIGIN_LON_DEG + math.degrees(p_enu[0] / (_EARTH_RADIUS_M * math.cos(math.radians(ORIGIN_LAT_DEG))))
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((ORIGIN_ALT_M + p_enu[2]) * 1000.0))


def statustext_bytes(s: str) -> bytes:
    """STATUSTEXT's 50-byte ASCII field."""
    return s.encode("ascii", "replace")[:50]


def heartbeat(node: UavNode, now_s: float | None = None):
    ap = node.ap
    if ap.flavour == "ardupilot":
        return node.server.encoder.heartbeat_encode(
            node.mav_type, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, ap.base_mode, ap.ardupilot_mode, ap.system_status
        )
    main, sub = ap.custom_mode
    return node.server.encoder.heartbeat_encode(
        node.mav_type, m2.MAV_AUTOPILOT_PX4, ap.base_mode, px4_custom_mode(main, sub), ap.system_status
    )


def send_events(node: UavNode) -> None:
    """Each pending autopilot event as STATUSTEXT to every link, oldest first."""
    ev = node.ap.events
    while ev:
        severity, text = ev.pop(0)
        node.server.send(node.server.encoder.statustext_encode(severity, statustext_bytes(text)))


def _att_ned(node: UavNode):
    roll, pitch, yaw = node.ap.rpy_rad
    q = frames.quat_enu_flu_to_ned_frd(frames.quat_from_euler(roll, pitch, yaw))
    return q, frames.flu_to_frd(node.ap.rates_radps)


def _heading_ned_deg(node: UavNode) -> float:
    return math.degrees(frames.yaw_enu_to_ned(node.ap.rpy_rad[2]))


# --- builders ------------------------------------------------------------------------------


def _sys_status(node: UavNode, now: float):
    ap = node.ap
    bat = ap.battery
    health = _SENSORS if ap.position_valid else _SENSORS & ~_POSITION_SENSORS
    if not ap.armed and ap.arming_blocker(now) is not None:
        health &= ~m2.MAV_SYS_STATUS_PREARM_CHECK  # MAVSDK's is_armable
    load = int(min(1000.0, 10.0 * (node.cpu_windows[-1] if node.cpu_windows else 0.0)))
    c, sc = node.counters, node.server.counters

    def u16(v: int) -> int:
        return min(int(v), 0xFFFF)

    # errors_comm: frames dropped (malformed, bad signature); errors_count1..4 (the
    # autopilot-specific ones): setpoints rejected, vision rejected, frames of
    # unknown or unhandled types, loop overruns.
    return node.server.encoder.sys_status_encode(
        _SENSORS, _SENSORS, health, load, int(bat.voltage_v * 1000), int(bat.current_a * 100),
        int(round(bat.remaining * 100)), 0, u16(sc.malformed + sc.bad_signature),
        u16(c["setpoints_rejected"] + ap.setpoints_rejected), u16(ap.vision_rejected),
        u16(sc.unknown_id + c["unhandled"] + c["handler_errors"]), u16(c["overruns"]),
    )


def _system_time(node: UavNode, now: float):
    return node.server.encoder.system_time_encode(int(time.time() * 1e6), boot_ms(node, now))


def _attitude(node: UavNode, now: float):
    q, w = _att_ned(node)
    roll, pitch, yaw = frames.euler_from_quat(q)
    return node.server.encoder.attitude_encode(boot_ms(node, now), roll, pitch, yaw, *w)


def _attitude_quaternion(node: UavNode, now: float):
    q, w = _att_ned(node)
    return node.server.encoder.attitude_quaternion_encode(boot_ms(node, now), *q, *w, (0.0, 0.0, 0.0, 0.0))


def _local_position_ned(node: UavNode, now: float):
    ap = node.ap
    if ap.position_m is None:
        return None
    pn, vn = frames.enu_to_ned(ap.position_m), frames.enu_to_ned(ap.velocity_mps)
    return node.server.encoder.local_position_ned_encode(boot_ms(node, now), *pn, *vn)


def _global_position_int(node: UavNode, now: float):
    ap = node.ap
    if ap.position_m is None:
        return None
    lat, lon, alt = geodetic(ap.position_m)
    home_z = ap.home_m[2] if ap.home_m is not None else 0.0
    vn = frames.enu_to_ned(ap.velocity_mps)
    hdg = int(round(_heading_ned_deg(node) % 360.0 * 100)) % 36000
    return node.server.encoder.global_position_int_encode(
        boot_ms(node, now), lat, lon, alt, int(round((ap.position_m[2] - home_z) * 1000)),
        *(int(round(v * 100)) for v in vn), hdg,
    )


def _vfr_hud(node: UavNode, now: float):
    ap = node.ap
    v = ap.velocity_mps
    z = ap.position_m[2] if ap.position_m is not None else 0.0
    heading = int(round(_heading_ned_deg(node))) % 360
    gs = math.hypot(v[0], v[1])
    return node.server.encoder.vfr_hud_encode(gs, gs, heading, int(round(100 * ap.thrust)), ORIGIN_ALT_M + z, v[2])


def _attitude_target(node: UavNode, now: float):
    """ATTITUDE_TARGET: the setpoint the attitude loop flies, with the fields (and
    type_mask) the codec gives the SET_ATTITUDE_TARGET of the same target, so the
    report reads exactly as the GCS's command would."""
    t = node.ap.attitude_target
    if t is None:
        return None
    try:
        sp = codec.attitude_target_message(t, time_boot_ms=boot_ms(node, now), target_system=0, target_component=0)
    except codec.CodecError:  # a non-finite target: nothing true to report
        return None
    return node.server.encoder.attitude_target_encode(
        sp.time_boot_ms, sp.type_mask, sp.q, sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate, sp.thrust
    )


def _position_target_local_ned(node: UavNode, now: float):
    """POSITION_TARGET_LOCAL_NED: the position controller's reference, encoded as the
    codec encodes SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, every field used)."""
    t = node.ap.position_target
    if t is None:
        return None
    try:
        sp = codec.position_target_message(t, time_boot_ms=boot_ms(node, now), target_system=0, target_component=0)
    except codec.CodecError:
        return None
    return node.server.encoder.position_target_local_ned_encode(
        sp.time_boot_ms, sp.coordinate_frame, sp.type_mask, sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz,
        sp.afx, sp.afy, sp.afz, sp.yaw, sp.yaw_rate,
    )


def _battery_status(node: UavNode, now: float):
    ap = node.ap
    bat = ap.battery
    cell_mv = int(bat.voltage_v / ap_mod.BATTERY_CELLS * 1000)
    cells = [cell_mv] * ap_mod.BATTERY_CELLS + [0xFFFF] * (10 - ap_mod.BATTERY_CELLS)
    return node.server.encoder.battery_status_encode(
        0, m2.MAV_BATTERY_FUNCTION_ALL, m2.MAV_BATTERY_TYPE_LIPO, 0x7FFF, cells,
        int(bat.current_a * 100), int(bat.consumed_mah), -1, int(round(bat.remaining * 100)),
        0, m2.MAV_BATTERY_CHARGE_STATE_OK,
    )


def _home_position(node: UavNode, now: float):
    h = node.ap.home_m
    if h is None:
        return None
    lat, lon, alt = geodetic(h)
    hn = frames.enu_to_ned(h)
    return node.server.encoder.home_position_encode(
        lat, lon, alt, *hn, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(time.time() * 1e6)
    )


def _extended_sys_state(node: UavNode, now: float):
    return node.server.encoder.extended_sys_state_encode(m2.MAV_VTOL_STATE_MC, int(node.ap.landed_state))


def gps_global_origin(node: UavNode, now: float):
    """GPS_GLOBAL_ORIGIN: the EKF origin, once set (ArduPilot flavour)."""
    origin = node.ap.ekf_origin
    if origin is None:
        return None
    return node.server.encoder.gps_global_origin_encode(*origin, int(time.time() * 1e6))


def _autopilot_version(node: UavNode, now: float):
    uid = _UID_BASE | node.sysid
    custom = list(b"tandem\x00\x00")
    ardupilot = node.ap.flavour == "ardupilot"
    return node.server.encoder.autopilot_version_encode(
        ARDUPILOT_CAPABILITIES if ardupilot else CAPABILITIES,
        ARDUPILOT_FLIGHT_SW_VERSION if ardupilot else FLIGHT_SW_VERSION, 0, 0, 0, custom, [0] * 8, [0] * 8, 0, 0, uid,
        list(uid.to_bytes(8, "big")) + [0] * 10,
    )


BUILDERS: dict[int, Builder] = {
    m2.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    m2.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    m2.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
    m2.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    m2.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    m2.MAVLINK_MSG_ID_ATTITUDE_TARGET: _attitude_target,
    m2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target_local_ned,
    m2.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    m2.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
}
"""Every message this autopilot sends on a schedule or on request, by id: the streams
(:data:`STREAMS`) plus HEARTBEAT and AUTOPILOT_VERSION (on request only)."""
assert STREAM_IDS <= BUILDERS.keys()


def build(node: UavNode, msg_id: int, now_s: float):
    """The message ``msg_id`` as of now; None when unknown or nothing to say yet."""
    builder = BUILDERS.get(msg_id)
    return None if builder is None else builder(node, now_s)
