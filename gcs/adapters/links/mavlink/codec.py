"""MAVLink encode/decode of setpoints and vision poses: pure, no sockets, no state.

The one place where the project's ENU/FLU values become MAVLink's NED/FRD fields and
back (through :mod:`gcs.core.frames`). The GCS link encodes; the simulated autopilot
decodes; the unit tests run the round trip.

Encoders return pymavlink message objects (packed and signed by whoever sends them)
and raise :class:`CodecError` instead of putting a non-finite value where the receiver
would act on it. NaN goes on the wire only where the MAVLink spec defines it as
"unknown" (a covariance's first element, ODOMETRY's velocity and rates when not given).
Fields marked ignored in a type_mask are sent as 0.

Decoders return the values a receiving autopilot acts on, in ENU/FLU, with ``None``
for each field the sender's type_mask marks ignored, and raise :class:`CodecError`
(a ValueError) for a message an autopilot must drop: a non-finite value in a field in
use (PX4 drops those too), a zero quaternion, an unsupported frame.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import NamedTuple

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.core import frames
from gcs.core.control.position import AttitudeTarget, PositionReference

Vec3 = tuple[float, float, float]
OptVec3 = tuple[float | None, float | None, float | None]
Quat = tuple[float, float, float, float]

_NONE3: OptVec3 = (None, None, None)

# type_mask bits, from pymavlink's enums (POSITION_TARGET_TYPEMASK, ATTITUDE_TARGET_TYPEMASK).
PT_POS_IGNORE = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
PT_VEL_IGNORE = (
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)
PT_ACC_IGNORE = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
)
PT_FORCE_SET = mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET
PT_YAW_IGNORE = mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
PT_YAW_RATE_IGNORE = mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
AT_RATE_IGNORE = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
)
AT_THRUST_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
AT_ATTITUDE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

POSITION_TARGET_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_BODY_NED,
        mavlink2.MAV_FRAME_BODY_OFFSET_NED,
        mavlink2.MAV_FRAME_LOCAL_OFFSET_NED,
    }
)
"""The SET_POSITION_TARGET_LOCAL_NED frames PX4 takes."""
ODOMETRY_FRAMES = frozenset({mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_FRD})


class CodecError(ValueError):
    """A value that must not go on the wire, or a message a receiver must drop."""


def finite(*values: float) -> bool:
    """True when every value is a finite number."""
    # A NaN or inf anywhere makes the sum NaN or inf: one test instead of one per value
    # (values near 1e308 overflow and are refused too, which is fine for setpoints).
    try:
        return math.isfinite(sum(values))
    except TypeError:
        return False


# --- decoded values --------------------------------------------------------------------


class AttitudeCommand(NamedTuple):
    """SET_ATTITUDE_TARGET as an autopilot acts on it, ENU/FLU; None: ignored."""

    quaternion_wxyz: Quat | None
    body_rates_flu_radps: OptVec3
    thrust: float | None
    """Normalised collective thrust as sent (not range-checked here)."""


class PositionCommand(NamedTuple):
    """SET_POSITION_TARGET_LOCAL_NED in ENU; None per axis: ignored.

    For the body frames (``coordinate_frame`` other than LOCAL_NED) the vectors are
    the wire's after the same NED -> ENU swap, i.e. (right, forward, up) along the
    heading; :func:`from_body_frame` makes them world ENU with the vehicle's pose.
    """

    coordinate_frame: int
    position_m: OptVec3
    velocity_mps: OptVec3
    accel_mps2: OptVec3
    yaw_rad: float | None
    """ENU heading (counter-clockwise from east)."""
    yaw_rate_radps: float | None
    """ENU yaw rate (counter-clockwise positive)."""


class VisionPose(NamedTuple):
    """A mocap/vision pose as the autopilot's estimator takes it."""

    stamp_s: float | None
    """The sender's time stamp in s (its usec field); None when it sent 0 (unknown)."""
    position_m: Vec3
    """ENU."""
    quaternion_wxyz: Quat
    """ENU/FLU, unit, w >= 0."""


# --- SET_ATTITUDE_TARGET ------------------------------------------------------------------


def _attitude_target_wire(
    quaternion_wxyz: Sequence[float] | None, body_rates_flu_radps: Sequence[float | None], thrust: float | None
) -> tuple[int, Sequence[float], list[float], float]:
    """SET_ATTITUDE_TARGET's type_mask, NED/FRD quaternion, FRD body rates and thrust
    (see :func:`encode_attitude_target`); raises CodecError."""
    mask = 0
    used: list[float] = []
    if quaternion_wxyz is None:
        mask |= AT_ATTITUDE_IGNORE
        q_ned: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
    else:
        if len(quaternion_wxyz) != 4 or not finite(*quaternion_wxyz):
            raise CodecError("attitude target: quaternion not finite")
        try:
            q_ned = frames.quat_enu_flu_to_ned_frd(quaternion_wxyz)
        except ValueError:
            raise CodecError("attitude target: zero quaternion") from None
    rates_frd = [0.0, 0.0, 0.0]
    flu_to_frd_sign = (1.0, -1.0, -1.0)
    for i, r in enumerate(body_rates_flu_radps):
        if r is None:
            mask |= AT_RATE_IGNORE[i]
        else:
            used.append(r)
            rates_frd[i] = flu_to_frd_sign[i] * r
    if thrust is None:
        mask |= AT_THRUST_IGNORE
        thrust_wire = 0.0
    else:
        used.append(thrust)
        thrust_wire = float(thrust)
        if finite(thrust) and not 0.0 <= thrust <= 1.0:
            raise CodecError("attitude target: thrust outside 0..1")
    if not finite(*used):
        raise CodecError("attitude target: a value is not finite")
    return mask, q_ned, rates_frd, thrust_wire


def encode_attitude_target(
    *,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    quaternion_wxyz: Sequence[float] | None,
    body_rates_flu_radps: Sequence[float | None] = _NONE3,
    thrust: float | None,
) -> mavlink2.MAVLink_set_attitude_target_message:
    """SET_ATTITUDE_TARGET from an ENU/FLU attitude (None: ATTITUDE_IGNORE), FLU body
    rates (None per axis: that rate ignored) and thrust 0..1 (None: ignored)."""
    mask, q_ned, rates_frd, thrust_wire = _attitude_target_wire(quaternion_wxyz, body_rates_flu_radps, thrust)
    return mavlink2.MAVLink_set_attitude_target_message(
        time_boot_ms, target_system, target_component, mask, list(q_ned), *rates_frd, thrust_wire
    )


def _outer_loop_wire(target: AttitudeTarget) -> tuple[int, Sequence[float], list[float], float]:
    """The outer loop's :class:`AttitudeTarget` on the wire: the ENU/FLU ZYX attitude
    as a NED/FRD quaternion, thrust, and body yaw rate = -ENU yaw rate (FRD z points
    down; exact when level, where the heading rate and the body z rate agree); roll
    and pitch rates ignored."""
    r, p, y = target.roll_rad, target.pitch_rad, target.yaw_rad
    if not finite(r, p, y):
        raise CodecError("attitude target: an angle is not finite")
    return _attitude_target_wire(frames.quat_from_euler(r, p, y), (None, None, target.yaw_rate_radps), target.thrust)


def attitude_target_message(
    target: AttitudeTarget, *, time_boot_ms: int, target_system: int, target_component: int
) -> mavlink2.MAVLink_set_attitude_target_message:
    """SET_ATTITUDE_TARGET of the outer loop's :class:`AttitudeTarget` (see
    :func:`_outer_loop_wire`)."""
    mask, q, rates, thrust = _outer_loop_wire(target)
    return mavlink2.MAVLink_set_attitude_target_message(
        time_boot_ms, target_system, target_component, mask, list(q), *rates, thrust
    )


_AT = mavlink2.MAVLink_set_attitude_target_message
AT_MSG_ID: int = _AT.id
AT_CRC_EXTRA: int = _AT.crc_extra
# attitude_target_payload packs this wire layout by hand; a pymavlink whose message
# differs (a new extension field) sends through the message object instead.
AT_PAYLOAD_PACKED: bool = (
    _AT.unpacker.format == "<I4fffffBBB"
    and list(_AT.ordered_fieldnames) == ["time_boot_ms", "q", "body_roll_rate", "body_pitch_rate",
                                         "body_yaw_rate", "thrust", "target_system", "target_component", "type_mask"]
)


def attitude_target_payload(
    target: AttitudeTarget, *, time_boot_ms: int, target_system: int, target_component: int
) -> bytes:
    """The payload of :func:`attitude_target_message`'s message, packed without building
    the message object (the setpoint's hot path: :meth:`Transport.send_payload` frames
    it). On this VM, work of a few µs takes 20-50x as long after the loop's sleep
    between frames (cold caches): the message object and pymavlink's generic packing
    took 125 µs there against 80 µs for this (micro-benchmark), and the GCS cycle stage
    ~0.06 ms less in traced runs. Only when :data:`AT_PAYLOAD_PACKED`;
    tests/unit/test_mavlink_framing.py checks the bytes against pymavlink's."""
    mask, q, rates, thrust = _outer_loop_wire(target)
    # The wire order of MAVLink_set_attitude_target_message.pack (fields by size).
    return _AT.unpacker.pack(
        time_boot_ms, q[0], q[1], q[2], q[3], rates[0], rates[1], rates[2], thrust,
        target_system, target_component, mask,
    )


def _opt(values: Sequence[float], ignore_bits: Sequence[int], mask: int) -> OptVec3:
    return tuple(None if mask & bit else float(v) for v, bit in zip(values, ignore_bits))  # type: ignore[return-value]


def decode_attitude_target(msg) -> AttitudeCommand:
    """SET_ATTITUDE_TARGET -> what the autopilot acts on, ENU/FLU (None: ignored).
    Raises CodecError for a non-finite value in a field in use or a zero quaternion."""
    mask = msg.type_mask
    wire_rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    rates = _opt(wire_rates, AT_RATE_IGNORE, mask)
    used = [r for r in rates if r is not None]
    if not mask & AT_THRUST_IGNORE:
        used.append(msg.thrust)
    if not mask & AT_ATTITUDE_IGNORE:
        used.extend(msg.q)
    if not finite(*used):
        raise CodecError("SET_ATTITUDE_TARGET: a field in use is not finite")
    q = None
    if not mask & AT_ATTITUDE_IGNORE:
        try:
            q = frames.quat_ned_frd_to_enu_flu(tuple(msg.q))
        except ValueError:
            raise CodecError("SET_ATTITUDE_TARGET: zero quaternion") from None
    rates_flu = (rates[0], None if rates[1] is None else -rates[1], None if rates[2] is None else -rates[2])
    thrust = None if mask & AT_THRUST_IGNORE else float(msg.thrust)
    return AttitudeCommand(quaternion_wxyz=q, body_rates_flu_radps=rates_flu, thrust=thrust)


# --- SET_POSITION_TARGET_LOCAL_NED ---------------------------------------------------------


def _enu_opt_to_ned(v: Sequence[float | None]) -> OptVec3:
    return (v[1], v[0], None if v[2] is None else -v[2])


_ned_opt_to_enu = _enu_opt_to_ned  # the same swap, its own inverse


def encode_position_target(
    *,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    position_m: Sequence[float | None] | None = None,
    velocity_mps: Sequence[float | None] | None = None,
    accel_mps2: Sequence[float | None] | None = None,
    yaw_rad: float | None = None,
    yaw_rate_radps: float | None = None,
    coordinate_frame: int = mavlink2.MAV_FRAME_LOCAL_NED,
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED from ENU values; None (a whole vector or one axis)
    is marked ignored in type_mask. Yaw goes out as NED heading, yaw rate negated.
    Raises CodecError when nothing is given or a value in use is not finite."""
    mask = 0
    used: list[float] = []
    wire: list[float] = []
    for vec, bits in ((position_m, PT_POS_IGNORE), (velocity_mps, PT_VEL_IGNORE), (accel_mps2, PT_ACC_IGNORE)):
        ned = _enu_opt_to_ned(vec if vec is not None else _NONE3)
        for v, bit in zip(ned, bits):
            if v is None:
                mask |= bit
                wire.append(0.0)
            else:
                used.append(v)
                wire.append(v)
    if yaw_rad is None:
        mask |= PT_YAW_IGNORE
        yaw_wire = 0.0
    else:
        used.append(yaw_rad)
        yaw_wire = frames.yaw_enu_to_ned(yaw_rad) if finite(yaw_rad) else yaw_rad
    if yaw_rate_radps is None:
        mask |= PT_YAW_RATE_IGNORE
        yaw_rate_wire = 0.0
    else:
        used.append(yaw_rate_radps)
        yaw_rate_wire = -yaw_rate_radps
    if not used:
        raise CodecError("position target: every field ignored")
    if not finite(*used):
        raise CodecError("position target: a value is not finite")
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target_system, target_component, coordinate_frame, mask, *wire, yaw_wire, yaw_rate_wire
    )


def position_target_message(
    ref: PositionReference, *, time_boot_ms: int, target_system: int, target_component: int
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) of a :class:`PositionReference`:
    position, velocity and acceleration feed-forward in NED, NED heading, yaw rate."""
    return encode_position_target(
        time_boot_ms=time_boot_ms,
        target_system=target_system,
        target_component=target_component,
        position_m=ref.position_m,
        velocity_mps=ref.velocity_mps,
        accel_mps2=ref.accel_mps2,
        yaw_rad=ref.yaw_rad,
        yaw_rate_radps=ref.yaw_rate_radps,
    )


def decode_position_target(msg) -> PositionCommand:
    """SET_POSITION_TARGET_LOCAL_NED -> ENU per-axis optional values (see
    :class:`PositionCommand`). FORCE_SET marks the acceleration as a force, which this
    autopilot does not take: it is then ignored. Raises CodecError for a frame PX4 does
    not take, a message with every field ignored, or a non-finite value in use."""
    frame = msg.coordinate_frame
    if frame not in POSITION_TARGET_FRAMES:
        raise CodecError(f"SET_POSITION_TARGET_LOCAL_NED: frame {frame} not supported")
    mask = msg.type_mask
    p_ned = _opt((msg.x, msg.y, msg.z), PT_POS_IGNORE, mask)
    v_ned = _opt((msg.vx, msg.vy, msg.vz), PT_VEL_IGNORE, mask)
    a_ned = _NONE3 if mask & PT_FORCE_SET else _opt((msg.afx, msg.afy, msg.afz), PT_ACC_IGNORE, mask)
    yaw = None if mask & PT_YAW_IGNORE else float(msg.yaw)
    yaw_rate = None if mask & PT_YAW_RATE_IGNORE else float(msg.yaw_rate)
    values = [v for v in (*p_ned, *v_ned, *a_ned, yaw, yaw_rate) if v is not None]
    if not values:
        raise CodecError("SET_POSITION_TARGET_LOCAL_NED: every field ignored")
    if not finite(*values):
        raise CodecError("SET_POSITION_TARGET_LOCAL_NED: a field in use is not finite")
    return PositionCommand(
        coordinate_frame=frame,
        position_m=_ned_opt_to_enu(p_ned),
        velocity_mps=_ned_opt_to_enu(v_ned),
        accel_mps2=_ned_opt_to_enu(a_ned),
        yaw_rad=None if yaw is None else frames.yaw_ned_to_enu(yaw),
        yaw_rate_radps=None if yaw_rate is None else -yaw_rate,
    )


def from_body_frame(
    frame: int, p: OptVec3, v: OptVec3, a: OptVec3, *, here_m: Sequence[float], yaw_rad: float
) -> tuple[OptVec3, OptVec3, OptVec3]:
    """World ENU vectors of a :class:`PositionCommand` in one of PX4's other frames,
    given the vehicle's ENU position and heading: BODY_NED (position absolute as
    LOCAL_NED, velocity/acceleration along the heading), BODY_OFFSET_NED (all along the
    heading, position relative to the vehicle), LOCAL_OFFSET_NED (world axes, position
    relative to the vehicle). LOCAL_NED comes back unchanged."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    along_heading = frame in (mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_BODY_OFFSET_NED)
    offset = frame in (mavlink2.MAV_FRAME_BODY_OFFSET_NED, mavlink2.MAV_FRAME_LOCAL_OFFSET_NED)

    def rotate(vec: OptVec3) -> OptVec3:
        # A body vector after the NED -> ENU swap reads (right, forward, up).
        if vec[0] is None or vec[1] is None:
            return vec
        right, fwd = vec[0], vec[1]
        return (c * fwd + s * right, s * fwd - c * right, vec[2])

    if offset:
        pr = rotate(p) if along_heading else p
        p = tuple(None if x is None else x + here_m[i] for i, x in enumerate(pr))  # type: ignore[assignment]
    if along_heading:
        v, a = rotate(v), rotate(a)
    return p, v, a


# --- VISION_POSITION_ESTIMATE / ODOMETRY -------------------------------------------------


def _pose_ned(position_m: Sequence[float], quaternion_wxyz: Sequence[float]) -> tuple[Vec3, Quat]:
    if len(position_m) != 3 or len(quaternion_wxyz) != 4 or not finite(*position_m, *quaternion_wxyz):
        raise CodecError("pose: not three finite coordinates and a finite quaternion")
    try:
        q = frames.quat_enu_flu_to_ned_frd(frames.quat_normalize(quaternion_wxyz))
    except ValueError:
        raise CodecError("pose: zero quaternion") from None
    return frames.enu_to_ned(position_m), q


def pose_covariance(position_variance_m2: float | None, angle_variance_rad2: float | None) -> list[float]:
    """The 21-element upper triangle of a 6x6 pose covariance (x, y, z, roll, pitch,
    yaw), row-major; both None: "unknown" (NaN first element, per the MAVLink spec)."""
    cov = [0.0] * 21
    if position_variance_m2 is None and angle_variance_rad2 is None:
        cov[0] = math.nan
        return cov
    pv = position_variance_m2 if position_variance_m2 is not None else 0.0
    av = angle_variance_rad2 if angle_variance_rad2 is not None else 0.0
    if not finite(pv, av) or pv < 0 or av < 0:
        raise CodecError("pose covariance: variances must be finite and >= 0")
    for i, idx in enumerate((0, 6, 11, 15, 18, 20)):  # the diagonal's indices
        cov[idx] = pv if i < 3 else av
    return cov


def vision_position_estimate_message(
    t_ns: int,
    position_m: Sequence[float],
    quaternion_wxyz: Sequence[float],
    *,
    position_variance_m2: float | None = None,
    angle_variance_rad2: float | None = None,
    reset_counter: int = 0,
) -> mavlink2.MAVLink_vision_position_estimate_message:
    """VISION_POSITION_ESTIMATE of a pose (ENU position, ENU/FLU wxyz) taken at ``t_ns``
    (usec = t_ns // 1000): NED position, NED/FRD ZYX roll/pitch/yaw."""
    if t_ns < 0:
        raise CodecError("vision pose: negative time stamp")
    pn, q = _pose_ned(position_m, quaternion_wxyz)
    roll, pitch, yaw = frames.euler_from_quat(q)
    cov = pose_covariance(position_variance_m2, angle_variance_rad2)
    return mavlink2.MAVLink_vision_position_estimate_message(
        t_ns // 1000, pn[0], pn[1], pn[2], roll, pitch, yaw, cov, reset_counter & 0xFF
    )


def odometry_message(
    t_ns: int,
    position_m: Sequence[float],
    quaternion_wxyz: Sequence[float],
    velocity_mps: Sequence[float] | None = None,
    body_rates_flu_radps: Sequence[float] | None = None,
    *,
    frame_id: int = mavlink2.MAV_FRAME_LOCAL_FRD,
    position_variance_m2: float | None = None,
    angle_variance_rad2: float | None = None,
    reset_counter: int = 0,
    quality_percent: int = 100,
) -> mavlink2.MAVLink_odometry_message:
    """ODOMETRY of a pose: pose in ``frame_id`` (LOCAL_FRD: the project's world turned
    to z-down, i.e. NED axes; MAV_FRAME_LOCAL_NED when the mocap's +x is surveyed to
    true east), velocity (ENU world, optional) and rates (FLU, optional) in
    MAV_FRAME_BODY_FRD; unknown velocity/rates go out as NaN, the spec's "unknown"."""
    if t_ns < 0:
        raise CodecError("odometry: negative time stamp")
    pn, q = _pose_ned(position_m, quaternion_wxyz)
    nan3 = (math.nan, math.nan, math.nan)
    if velocity_mps is not None:
        if len(velocity_mps) != 3 or not finite(*velocity_mps):
            raise CodecError("odometry: velocity not finite")
        v_body = frames.quat_rotate(frames.quat_conjugate(q), frames.enu_to_ned(velocity_mps))
    else:
        v_body = nan3
    if body_rates_flu_radps is not None:
        if len(body_rates_flu_radps) != 3 or not finite(*body_rates_flu_radps):
            raise CodecError("odometry: body rates not finite")
        w = frames.flu_to_frd(body_rates_flu_radps)
    else:
        w = nan3
    cov = pose_covariance(position_variance_m2, angle_variance_rad2)
    vel_cov = [0.0] * 21
    vel_cov[0] = math.nan
    return mavlink2.MAVLink_odometry_message(
        t_ns // 1000,
        frame_id,
        mavlink2.MAV_FRAME_BODY_FRD,
        pn[0],
        pn[1],
        pn[2],
        list(q),
        *v_body,
        *w,
        cov,
        vel_cov,
        reset_counter & 0xFF,
        mavlink2.MAV_ESTIMATOR_TYPE_MOCAP,
        max(-1, min(100, int(quality_percent))),
    )


def _vision_pose(usec: int, p_ned: Sequence[float], q_ned_frd: Sequence[float], what: str) -> VisionPose:
    try:
        q = frames.quat_ned_frd_to_enu_flu(q_ned_frd)
    except ValueError:
        raise CodecError(f"{what}: zero or non-finite quaternion") from None
    if not finite(*p_ned):
        raise CodecError(f"{what}: position not finite")
    return VisionPose(stamp_s=usec * 1e-6 if usec > 0 else None, position_m=frames.ned_to_enu(p_ned), quaternion_wxyz=q)


def decode_vision_position_estimate(msg) -> VisionPose:
    """VISION_POSITION_ESTIMATE -> ENU position and ENU/FLU wxyz."""
    if not finite(msg.roll, msg.pitch, msg.yaw):
        raise CodecError("VISION_POSITION_ESTIMATE: angles not finite")
    q = frames.quat_from_euler(msg.roll, msg.pitch, msg.yaw)
    return _vision_pose(msg.usec, (msg.x, msg.y, msg.z), q, "VISION_POSITION_ESTIMATE")


def decode_odometry(msg) -> VisionPose:
    """ODOMETRY (pose in LOCAL_NED or LOCAL_FRD) -> ENU position and ENU/FLU wxyz."""
    if msg.frame_id not in ODOMETRY_FRAMES:
        raise CodecError(f"ODOMETRY: frame_id {msg.frame_id} not supported")
    return _vision_pose(msg.time_usec, (msg.x, msg.y, msg.z), tuple(msg.q), "ODOMETRY")


def decode_att_pos_mocap(msg) -> VisionPose:
    """ATT_POS_MOCAP (NED position, NED/FRD quaternion) -> ENU position and wxyz."""
    return _vision_pose(msg.time_usec, (msg.x, msg.y, msg.z), tuple(msg.q), "ATT_POS_MOCAP")
