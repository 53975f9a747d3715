"""The UGV links' wire formats, checked against sources other than tandem's encoders:
rmw_zenoh's design doc (its literal key expressions and token examples), the
independent zenoh-ros2-sdk (attachment and key builders), CDR decoded by hand, and
the MAVLink rover setpoint decoded field by field."""

import math
import struct

import pytest

from gcs.adapters.links import ros2
from gcs.core.control.steering import steer_from_yaw_rate, yaw_rate_from_steer
from gcs.adapters.links.ugv_mavlink import SPEED_YAW_RATE_MASK, decode_speed_yaw_rate, speed_yaw_rate_message
from gcs.config import ConfigError, load_config
from gcs.core.interfaces import DriveCommand

STRING = "std_msgs/msg/String"
# rmw_zenoh docs/design.md, "Topic and Service name mapping" and "Graph Cache" examples.
DOC_STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DOC_CHATTER_KEY = f"0/chatter/std_msgs::msg::dds_::String_/{DOC_STRING_HASH}"
DOC_TALKER_TOKEN = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                    f"std_msgs::msg::dds_::String_/{DOC_STRING_HASH}/::,7:,:,:,,")
DOC_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"


def test_key_expressions_are_the_design_docs_examples():
    assert ros2.type_hash(STRING) == DOC_STRING_HASH
    assert ros2.topic_key(0, "/chatter", STRING) == DOC_CHATTER_KEY
    assert ros2.topic_key(0, "/robot1/chatter", STRING).startswith("0/robot1/chatter/std_msgs::msg::dds_::String_/")
    assert ros2.endpoint_token_key(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "talker", "/chatter",
                                   STRING, qos="::,7:,:,:,,") == DOC_TALKER_TOKEN
    assert ros2.node_token_key(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener") == DOC_LISTENER_NODE


def test_key_builders_agree_with_zenoh_ros2_sdk():
    from zenoh_ros2_sdk.entity import EndpointEntity, EntityKind, NodeEntity
    from zenoh_ros2_sdk.keyexpr import endpoint_liveliness_keyexpr, topic_keyexpr

    h = ros2.type_hash(ros2.TWIST)
    assert ros2.topic_key(3, "/cmd_vel", ros2.TWIST) == topic_keyexpr(3, "/cmd_vel", "geometry_msgs::msg::dds_::Twist_", h)
    node = NodeEntity(domain_id=3, session_id="abc", node_id=0, node_name="tandem_gcs", namespace="/")
    ep = EndpointEntity(node=node, entity_id=4, kind=EntityKind.PUBLISHER, name="/cmd_vel",
                        dds_type_name="geometry_msgs::msg::dds_::Twist_", type_hash=h, qos=ros2.DEFAULT_QOS)
    ours = ros2.endpoint_token_key(3, "abc", 0, 4, "MP", "tandem_gcs", "/cmd_vel", ros2.TWIST)
    # The SDK spells the root namespace "/" as "%" too, the same token.
    assert ours == endpoint_liveliness_keyexpr(ep)


def test_attachment_layout_as_the_design_doc_and_the_sdk_read_it():
    from zenoh_ros2_sdk.attachment import Attachment as SdkAttachment

    gid = bytes(range(16))
    raw = ros2.Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    # 8 bytes seq LE, 8 bytes timestamp LE, 1 length byte (16), 16 bytes GID.
    assert len(raw) == 33
    assert raw[:8] == (7).to_bytes(8, "little") and raw[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert raw[16] == 16 and raw[17:] == gid
    sdk = SdkAttachment.from_bytes(raw)
    assert (sdk.sequence_id, sdk.timestamp_ns, sdk.gid) == (7, 1_700_000_000_123_456_789, gid)
    assert ros2.Attachment.decode(SdkAttachment(9, 5, gid).to_bytes()) == ros2.Attachment(9, 5, gid)
    for bad in (raw[:20], raw[:16] + b"\x08" + gid[:8]):
        with pytest.raises(ValueError):
            ros2.Attachment.decode(bad)


def test_twist_is_the_steering_law_in_plain_cdr():
    cmd = DriveCommand(0.3, 0.2)
    raw = ros2.serialize(ros2.drive_message("twist", cmd, wheelbase_m=0.256, t_unix_ns=0), ros2.TWIST)
    # CDR little-endian encapsulation header, then six float64 (linear xyz, angular xyz).
    assert raw[:4] == b"\x00\x01\x00\x00" and len(raw) == 4 + 48
    lx, ly, lz, ax, ay, az = struct.unpack("<6d", raw[4:])
    assert (lx, ly, lz, ax, ay) == (0.3, 0.0, 0.0, 0.0, 0.0)
    assert az == pytest.approx(0.3 * math.tan(0.2) / 0.256, rel=1e-15)


def test_ackermann_carries_speed_and_steering_angle_in_cdr():
    t = 1_700_000_001_250_000_000
    raw = ros2.serialize(ros2.drive_message("ackermann", DriveCommand(0.4, -0.1), wheelbase_m=0.256, t_unix_ns=t),
                         ros2.ACKERMANN)
    # header: stamp (int32 sec, uint32 nanosec), frame_id (uint32 length incl. NUL, bytes),
    # then AckermannDrive's five float32 aligned to 4.
    sec, nsec, n = struct.unpack_from("<iII", raw, 4)
    assert (sec, nsec) == (1_700_000_001, 250_000_000)
    frame = raw[16:16 + n]
    assert frame == b"base_link\x00"
    off = 16 + n + (-(12 + n) % 4)
    steer, steer_vel, speed, acc, jerk = struct.unpack_from("<5f", raw, off)
    assert (steer, speed) == (pytest.approx(-0.1), pytest.approx(0.4)) and steer_vel == acc == jerk == 0.0


def test_malformed_cdr_is_a_value_error():
    with pytest.raises(ValueError):
        ros2.deserialize(b"\x00\x01\x00\x00\x01", ros2.TWIST)


@pytest.mark.parametrize("speed", [0.05, 0.3, -0.2, 1.5])
@pytest.mark.parametrize("steer", [-0.5, -0.1, 0.0, 0.3, 0.5])
def test_steering_law_inverts(speed, steer):
    w = yaw_rate_from_steer(speed, steer, 0.256)
    assert steer_from_yaw_rate(speed, w, 0.256, held_steer_rad=9.0) == pytest.approx(steer, abs=1e-12)


def test_steering_at_rest_is_the_held_one():
    assert steer_from_yaw_rate(0.0, 1.0, 0.256, held_steer_rad=0.25) == 0.25


def test_rover_setpoint_is_body_speed_and_ned_yaw_rate():
    cmd = DriveCommand(0.3, 0.2)
    m = speed_yaw_rate_message(cmd, wheelbase_m=0.256, target_system=2, target_component=1, time_boot_ms=5)
    # Position, vz, acceleration and yaw ignored (bits 1,2,3,6,7,8,9,11): 1511.
    assert m.type_mask == 0b101_1110_0111 == SPEED_YAW_RATE_MASK
    assert m.coordinate_frame == 8  # MAV_FRAME_BODY_NED
    assert (m.vx, m.vy, m.target_system) == (0.3, 0.0, 2)
    # A left turn (ENU counter-clockwise) is a negative NED yaw rate.
    assert m.yaw_rate == pytest.approx(-0.3 * math.tan(0.2) / 0.256)
    sp = decode_speed_yaw_rate(m)
    assert sp.speed_mps == 0.3 and sp.yaw_rate_radps == pytest.approx(0.3 * math.tan(0.2) / 0.256)


def test_rover_decoder_refuses_other_setpoints():
    m = speed_yaw_rate_message(DriveCommand(0.3, 0.0), wheelbase_m=0.256, target_system=2, target_component=1,
                               time_boot_ms=0)
    m.type_mask = 0b110_1111_1000  # a position setpoint
    with pytest.raises(ValueError, match="type_mask"):
        decode_speed_yaw_rate(m)
    m.type_mask, m.coordinate_frame = SPEED_YAW_RATE_MASK, 1
    with pytest.raises(ValueError, match="frame"):
        decode_speed_yaw_rate(m)
    m.coordinate_frame, m.yaw_rate = 8, math.nan
    with pytest.raises(ValueError, match="non-finite"):
        decode_speed_yaw_rate(m)


@pytest.mark.parametrize(
    "override, key",
    [
        ({"ugv": {"link": "dds"}}, "ugv.link"),
        ({"ugv": {"ros2": {"topic": "cmd_vel"}}}, "ugv.ros2.topic"),
        ({"ugv": {"ros2": {"topic": "/cmd//vel"}}}, "ugv.ros2.topic"),
        ({"ugv": {"ros2": {"odom_topic": "/odom/"}}}, "ugv.ros2.odom_topic"),
        ({"ugv": {"ros2": {"msg": "pose"}}}, "ugv.ros2.msg"),
        ({"ugv": {"ros2": {"router": "127.0.0.1:7447"}}}, "ugv.ros2.router"),
        ({"ugv": {"ros2": {"domain_id": 300}}}, "ugv.ros2.domain_id"),
        ({"ugv": {"ros2": {"car_node_name": "ugv/base"}}}, "ugv.ros2.car_node_name"),
        ({"ugv": {"mavlink": {"url": "udp:127.0.0.1"}}}, "ugv.mavlink.url"),
        ({"ugv": {"mavlink": {"sysid": 0}}}, "ugv.mavlink.sysid"),
    ],
)
def test_bad_ugv_link_config_names_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=override)
    assert e.value.key == key and e.value.path.endswith("default.toml") and e.value.reason


def test_default_config_keeps_the_zenoh_link():
    cfg = load_config()
    assert cfg.ugv.link == "zenoh" and cfg.ugv.ros2.topic == "/cmd_vel" and cfg.ugv.mavlink.sysid == 2
