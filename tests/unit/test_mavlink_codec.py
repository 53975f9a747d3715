"""The MAVLink codec as a round trip: ENU/FLU value -> encoder -> packed frame on the
wire -> parsed by a second pymavlink object -> decoder -> the same ENU/FLU value.

Frames really go through pymavlink's pack/parse (float32 fields), so tolerances are
float32's. The expected NED/FRD numbers in the physical-meaning tests are written out
by hand, not through gcs.core.frames.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.mavlink.codec import CodecError
from gcs.adapters.links.flavours import (
    PX4_AUTO_LAND,
    PX4_MAIN_AUTO,
    decode_mode,
    mode_accepts_setpoints,
    px4_custom_mode,
    px4_main_sub,
    set_mode_params,
)
from gcs.adapters.links.mavlink.signing import new_parser
from gcs.core import frames
from gcs.core.control.position import AttitudeTarget, PositionReference

TX = new_parser(255, 190)
IDS = dict(target_system=1, target_component=1)


def wire(msg):
    """Pack with one MAVLink object and parse with another: what the autopilot gets."""
    rx = new_parser(1, 1)
    out = rx.parse_buffer(bytes(msg.pack(TX)))
    assert out and len(out) == 1 and out[0].get_type() == msg.get_type(), out
    return out[0]


def same_rotation(q1, q2, tol=1e-5) -> bool:
    dot = abs(sum(a * b for a, b in zip(q1, q2)))
    return abs(dot - 1.0) < tol


angle = st.floats(-math.pi, math.pi)
tilt = st.floats(-1.4, 1.4)
small = st.floats(-50.0, 50.0)
opt = st.one_of(st.none(), small)
opt3 = st.tuples(opt, opt, opt)


# --- SET_ATTITUDE_TARGET ---------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(roll=tilt, pitch=tilt, yaw=angle, thrust=st.floats(0.0, 1.0), yaw_rate=st.floats(-5.0, 5.0))
def test_attitude_target_round_trip(roll, pitch, yaw, thrust, yaw_rate):
    msg = codec.attitude_target_message(AttitudeTarget(roll, pitch, yaw, thrust, yaw_rate), time_boot_ms=7, **IDS)
    got = codec.decode_attitude_target(wire(msg))
    assert same_rotation(got.quaternion_wxyz, frames.quat_from_euler(roll, pitch, yaw))
    assert got.body_rates_flu_radps[:2] == (None, None)  # roll/pitch rates ignored
    assert got.body_rates_flu_radps[2] == pytest.approx(yaw_rate, abs=1e-5)
    assert got.thrust == pytest.approx(thrust, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(
    q=st.one_of(st.none(), st.tuples(tilt, tilt, angle)),
    rates=opt3,
    thrust=st.one_of(st.none(), st.floats(0.0, 1.0)),
)
def test_attitude_target_ignored_fields_round_trip(q, rates, thrust):
    quat = None if q is None else frames.quat_from_euler(*q)
    msg = codec.encode_attitude_target(time_boot_ms=0, **IDS, quaternion_wxyz=quat, body_rates_flu_radps=rates, thrust=thrust)
    got = codec.decode_attitude_target(wire(msg))
    assert (got.quaternion_wxyz is None) == (quat is None)
    if quat is not None:
        assert same_rotation(got.quaternion_wxyz, quat)
    for sent, back in zip(rates, got.body_rates_flu_radps):
        assert (back is None) == (sent is None)
        if sent is not None:
            assert back == pytest.approx(sent, rel=1e-6, abs=1e-5)
    assert (got.thrust is None) == (thrust is None)


def test_attitude_target_on_the_wire_is_ned_frd():
    # ENU yaw 0 (facing east) is NED heading +90 deg; an ENU yaw rate of +1 (turning
    # left, counter-clockwise seen from above) is FRD body z rate -1.
    msg = wire(codec.attitude_target_message(AttitudeTarget(0.1, 0.0, 0.0, 0.5, 1.0), time_boot_ms=0, **IDS))
    w, x, y, z = msg.q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert roll == pytest.approx(0.1, abs=1e-6) and yaw == pytest.approx(math.pi / 2, abs=1e-6)
    assert msg.body_yaw_rate == pytest.approx(-1.0)
    assert msg.type_mask == mav2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | mav2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE


@pytest.mark.parametrize(
    "target",
    [
        AttitudeTarget(math.nan, 0.0, 0.0, 0.5),
        AttitudeTarget(0.0, math.inf, 0.0, 0.5),
        AttitudeTarget(0.0, 0.0, 0.0, math.nan),
        AttitudeTarget(0.0, 0.0, 0.0, 0.5, math.nan),
        AttitudeTarget(0.0, 0.0, 0.0, 1.5),
        AttitudeTarget(0.0, 0.0, 0.0, -0.1),
    ],
)
def test_attitude_target_encoder_refuses_non_finite_and_out_of_range(target):
    with pytest.raises(CodecError):
        codec.attitude_target_message(target, time_boot_ms=0, **IDS)


def raw_attitude(mask, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), thrust=0.5):
    return wire(mav2.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust))


def test_attitude_decoder_nan_rules():
    ign_att, ign_thr = mav2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, mav2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    ign_rates = 1 | 2 | 4
    nan = math.nan
    # NaN where the mask says "ignored" is fine (some senders put NaN there)...
    got = codec.decode_attitude_target(raw_attitude(ign_rates | ign_thr, rates=(nan, nan, nan), thrust=nan))
    assert got.body_rates_flu_radps == (None, None, None) and got.thrust is None
    got = codec.decode_attitude_target(raw_attitude(ign_att, q=(nan, nan, nan, nan), rates=(0.1, 0.2, 0.3)))
    assert got.quaternion_wxyz is None and got.body_rates_flu_radps == pytest.approx((0.1, -0.2, -0.3))
    # ...where it is used, the whole message is dropped.
    for bad in (
        raw_attitude(0, thrust=nan),
        raw_attitude(ign_rates, q=(nan, 0.0, 0.0, 0.0)),
        raw_attitude(2 | 4, rates=(nan, 0.0, 0.0)),
        raw_attitude(ign_rates, q=(0.0, 0.0, 0.0, 0.0)),  # a zero quaternion is no attitude
    ):
        with pytest.raises(CodecError):
            codec.decode_attitude_target(bad)


# --- SET_POSITION_TARGET_LOCAL_NED -------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(p=st.one_of(st.none(), opt3), v=st.one_of(st.none(), opt3), a=st.one_of(st.none(), opt3),
       yaw=st.one_of(st.none(), angle), yaw_rate=st.one_of(st.none(), st.floats(-5.0, 5.0)))
def test_position_target_round_trip_with_ignored_fields(p, v, a, yaw, yaw_rate):
    given_any = any(x is not None for vec in (p, v, a) if vec is not None for x in vec) or yaw is not None or yaw_rate is not None
    kw = dict(position_m=p, velocity_mps=v, accel_mps2=a, yaw_rad=yaw, yaw_rate_radps=yaw_rate)
    if not given_any:
        with pytest.raises(CodecError):
            codec.encode_position_target(time_boot_ms=0, **IDS, **kw)
        return
    got = codec.decode_position_target(wire(codec.encode_position_target(time_boot_ms=0, **IDS, **kw)))
    assert got.coordinate_frame == mav2.MAV_FRAME_LOCAL_NED
    for sent, back in ((p, got.position_m), (v, got.velocity_mps), (a, got.accel_mps2)):
        sent = sent if sent is not None else (None, None, None)
        for s, b in zip(sent, back):
            assert (b is None) == (s is None)
            if s is not None:
                assert b == pytest.approx(s, rel=1e-6, abs=1e-5)
    assert (got.yaw_rad is None) == (yaw is None)
    if yaw is not None:
        assert frames.wrap_pi(got.yaw_rad - yaw) == pytest.approx(0.0, abs=1e-5)
    assert (got.yaw_rate_radps is None) == (yaw_rate is None)
    if yaw_rate is not None:
        assert got.yaw_rate_radps == pytest.approx(yaw_rate, abs=1e-5)


def test_position_reference_on_the_wire_is_ned_with_everything_used():
    ref = PositionReference((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.01, 0.02, 0.03), 0.0, 0.5)
    m = wire(codec.position_target_message(ref, time_boot_ms=0, **IDS))
    assert m.type_mask == 0 and m.coordinate_frame == mav2.MAV_FRAME_LOCAL_NED
    assert (m.x, m.y, m.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (m.vx, m.vy, m.vz) == pytest.approx((0.2, 0.1, -0.3))
    assert (m.afx, m.afy, m.afz) == pytest.approx((0.02, 0.01, -0.03))
    assert m.yaw == pytest.approx(math.pi / 2) and m.yaw_rate == pytest.approx(-0.5)
    with pytest.raises(CodecError):
        codec.position_target_message(ref._replace(yaw_rad=math.nan), time_boot_ms=0, **IDS)
    with pytest.raises(CodecError):
        codec.position_target_message(ref._replace(position_m=(0.0, math.inf, 0.0)), time_boot_ms=0, **IDS)


def raw_position(mask, frame=mav2.MAV_FRAME_LOCAL_NED, values=(1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0)):
    return wire(mav2.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *values))


def test_position_decoder_rejects_and_force_set():
    everything = 0xDFF & ~mav2.POSITION_TARGET_TYPEMASK_FORCE_SET
    with pytest.raises(CodecError):
        codec.decode_position_target(raw_position(everything))  # nothing to fly to
    with pytest.raises(CodecError):
        codec.decode_position_target(raw_position(0, frame=mav2.MAV_FRAME_GLOBAL_INT))
    nan = math.nan
    only_z = everything & ~mav2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    got = codec.decode_position_target(raw_position(only_z, values=(nan, nan, -3.0, nan, nan, nan, nan, nan, nan, nan, nan)))
    assert got.position_m == (None, None, 3.0) and got.velocity_mps == (None, None, None) and got.yaw_rad is None
    with pytest.raises(CodecError):
        codec.decode_position_target(raw_position(0, values=(1.0, nan, 0, 0, 0, 0, 0, 0, 0, 0, 0)))
    # FORCE_SET: the acceleration fields are a force, which is not taken: ignored.
    got = codec.decode_position_target(raw_position(mav2.POSITION_TARGET_TYPEMASK_FORCE_SET))
    assert got.accel_mps2 == (None, None, None) and got.position_m == pytest.approx((2.0, 1.0, 3.0))


def test_from_body_frame():
    here, yaw = (10.0, 20.0, 1.0), math.pi / 2  # facing north
    # BODY_OFFSET_NED: 1 m forward (wire x) and 2 m right (wire y), after the NED->ENU
    # swap (right, forward, up) = (2, 1, 0). Facing north: forward is +y, right is +x.
    cmd = codec.decode_position_target(
        raw_position(0, frame=mav2.MAV_FRAME_BODY_OFFSET_NED, values=(1.0, 2.0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))
    )
    p, v, _ = codec.from_body_frame(cmd.coordinate_frame, cmd.position_m, cmd.velocity_mps, cmd.accel_mps2, here_m=here, yaw_rad=yaw)
    assert p == pytest.approx((12.0, 21.0, 1.0)) and v == pytest.approx((0.0, 1.0, 0.0))
    # LOCAL_OFFSET_NED: world axes, relative position.
    p, v, _ = codec.from_body_frame(mav2.MAV_FRAME_LOCAL_OFFSET_NED, (1.0, 2.0, 0.5), (1.0, 0.0, 0.0), (None,) * 3, here_m=here, yaw_rad=yaw)
    assert p == pytest.approx((11.0, 22.0, 1.5)) and v == (1.0, 0.0, 0.0)


# --- VISION_POSITION_ESTIMATE / ODOMETRY ---------------------------------------------------


unit_quat = st.tuples(tilt, tilt, angle).map(lambda e: frames.quat_from_euler(*e))
position = st.tuples(small, small, small)


@settings(max_examples=200, deadline=None)
@given(p=position, q=unit_quat, t_ns=st.integers(1000, 2**60))
def test_vision_position_estimate_round_trip(p, q, t_ns):
    got = codec.decode_vision_position_estimate(wire(codec.vision_position_estimate_message(t_ns, p, q)))
    assert got.position_m == pytest.approx(p, rel=1e-6, abs=1e-5)
    assert same_rotation(got.quaternion_wxyz, q)
    assert got.stamp_s == pytest.approx((t_ns // 1000) * 1e-6)


@settings(max_examples=200, deadline=None)
@given(p=position, q=unit_quat, frame=st.sampled_from([mav2.MAV_FRAME_LOCAL_FRD, mav2.MAV_FRAME_LOCAL_NED]))
def test_odometry_round_trip(p, q, frame):
    got = codec.decode_odometry(wire(codec.odometry_message(5_000, p, q, frame_id=frame)))
    assert got.position_m == pytest.approx(p, rel=1e-6, abs=1e-5)
    assert same_rotation(got.quaternion_wxyz, q)


def test_vision_covariance_and_odometry_unknowns():
    q = frames.quat_from_euler(0.0, 0.0, math.pi / 2)  # ENU: facing north
    m = wire(codec.vision_position_estimate_message(1_000_000, (1.0, 2.0, 3.0), q))
    assert math.isnan(m.covariance[0])  # "unknown" per the spec
    assert (m.x, m.y, m.z) == pytest.approx((2.0, 1.0, -3.0)) and m.yaw == pytest.approx(0.0, abs=1e-6)
    m = wire(codec.vision_position_estimate_message(0, (1.0, 2.0, 3.0), q, position_variance_m2=1e-4, angle_variance_rad2=1e-3))
    assert [m.covariance[i] for i in (0, 6, 11, 15, 18, 20)] == pytest.approx([1e-4] * 3 + [1e-3] * 3)
    assert codec.decode_vision_position_estimate(m).stamp_s is None  # usec 0: unknown
    # Velocity east while facing north: moving to the right (FRD +y).
    m = wire(codec.odometry_message(0, (0.0, 0.0, 0.0), q, (1.0, 0.0, 0.0), (0.1, 0.2, 0.3)))
    assert (m.vx, m.vy, m.vz) == pytest.approx((0.0, 1.0, 0.0), abs=1e-6)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((0.1, -0.2, -0.3))
    m = wire(codec.odometry_message(0, (0.0, 0.0, 0.0), q))
    assert all(math.isnan(x) for x in (m.vx, m.vy, m.vz, m.rollspeed, m.pitchspeed, m.yawspeed))
    assert math.isnan(m.velocity_covariance[0])


def test_vision_encoders_and_decoders_refuse_bad_poses():
    q = (1.0, 0.0, 0.0, 0.0)
    for args in (((math.nan, 0.0, 0.0), q), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)), ((0.0, 0.0), q)):
        with pytest.raises(CodecError):
            codec.vision_position_estimate_message(0, *args)
        with pytest.raises(CodecError):
            codec.odometry_message(0, *args)
    with pytest.raises(CodecError):
        codec.vision_position_estimate_message(-1, (0.0, 0.0, 0.0), q)
    with pytest.raises(CodecError):
        codec.vision_position_estimate_message(0, (0.0, 0.0, 0.0), q, position_variance_m2=-1.0)
    with pytest.raises(CodecError):
        codec.odometry_message(0, (0.0, 0.0, 0.0), q, velocity_mps=(math.nan, 0.0, 0.0))
    nan = math.nan
    bad_vpe = wire(mav2.MAVLink_vision_position_estimate_message(1, 0.0, 0.0, 0.0, nan, 0.0, 0.0, [0.0] * 21, 0))
    with pytest.raises(CodecError):
        codec.decode_vision_position_estimate(bad_vpe)
    bad_pos = wire(mav2.MAVLink_vision_position_estimate_message(1, nan, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 21, 0))
    with pytest.raises(CodecError):
        codec.decode_vision_position_estimate(bad_pos)
    odo = codec.odometry_message(0, (0.0, 0.0, 0.0), q, frame_id=mav2.MAV_FRAME_BODY_FRD)
    with pytest.raises(CodecError):
        codec.decode_odometry(wire(odo))  # a body-frame pose is no world pose


# --- flavours -------------------------------------------------------------------------


def test_px4_modes_round_trip_and_set_mode_params():
    cm = px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LAND)
    assert cm == (4 << 16) | (6 << 24) and px4_main_sub(cm) == (4, 6)
    px4, quad = mav2.MAV_AUTOPILOT_PX4, mav2.MAV_TYPE_QUADROTOR
    assert decode_mode(px4, quad, cm) == "AUTO_LAND"
    assert mode_accepts_setpoints(px4, quad, px4_custom_mode(6)) and not mode_accepts_setpoints(px4, quad, cm)
    base = float(mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    assert set_mode_params(px4, quad, "AUTO_LAND") == (base, 4.0, 6.0)
    assert set_mode_params(mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, quad, "GUIDED_NOGPS") == (base, 20.0, 0.0)
    with pytest.raises(ValueError, match="unknown PX4 mode"):
        set_mode_params(px4, quad, "GUIDED")
    with pytest.raises(ValueError, match="no heartbeat"):
        set_mode_params(-1, -1, "OFFBOARD")
