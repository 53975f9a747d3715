"""rmw_zenoh's wire format, without ROS 2 or Zenoh: key expressions, liveliness tokens,
the attachment (sequence number, source timestamp, publisher GID) and CDR messages.

Apart from the node (:mod:`.ros2_node`, the Zenoh session) and the link
(:mod:`.ros2`) because it is a codec: pure functions of names and bytes, tested on its
own against rmw_zenoh's design document and zenoh-ros2-sdk (tests/unit/test_ugv_wire.py),
and shared by the GCS's link and the simulated car.

Wire format (ros2/rmw_zenoh ``docs/design.md``; docs/ugv_links.md has the whole contract):

- data key expression ``<domain_id>/<fully qualified topic, no leading '/'>/<DDS type
  name>/<type hash>``, e.g. ``0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45…``;
  the type hash is REP-2016's RIHS01 of the type description;
- payload: the message in CDR (little-endian, 4-byte encapsulation header), by rosbags'
  typestore (``serialize_cdr`` / ``deserialize_cdr``, ``hash_rihs01``);
- attachment of every put: int64 sequence number, int64 source timestamp (ns since the
  UNIX epoch), both little-endian, then one length byte (16) and the 16-byte publisher
  GID;
- liveliness tokens that make the node and its endpoints visible in the ROS graph
  (``ros2 node list``, ``ros2 topic list``): node
  ``@ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/%/<ns>/<node>``, endpoint
  ``@ros2_lv/<domain>/<zid>/<node_id>/<entity_id>/<MP|MS>/%/<ns>/<node>/<mangled
  topic>/<type>/<hash>/<qos>`` (mangled: every ``/`` as ``%``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from gcs.core.control.steering import yaw_rate_from_steer
from gcs.core.interfaces import DriveCommand

TWIST = "geometry_msgs/msg/Twist"
ACKERMANN = "ackermann_msgs/msg/AckermannDriveStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
MSG_TYPES = {"twist": TWIST, "ackermann": ACKERMANN}
"""``[ugv.ros2] msg`` -> the ROS 2 type it publishes."""

# ackermann_msgs (ros-drivers/ackermann_msgs, ROS 2 branch) is not in rosbags' stock
# stores: its two definitions, field for field (the RIHS01 hash depends on them).
_ACKERMANN_MSGS = {
    "ackermann_msgs/msg/AckermannDrive": (
        "float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\n"
        "float32 acceleration\nfloat32 jerk\n"
    ),
    "ackermann_msgs/msg/AckermannDriveStamped": "std_msgs/Header header\nackermann_msgs/AckermannDrive drive\n",
}

ADMIN_SPACE = "@ros2_lv"
DEFAULT_QOS = "::,10:,:,:,,"
"""rmw_zenoh's compact QoS of a default profile (reliable, volatile, keep last 10)."""
GID_LEN = 16
_ATTACHMENT = struct.Struct("<qqB")


def typestore():
    """rosbags' ROS 2 Jazzy typestore with ackermann_msgs added (built once)."""
    global _STORE
    if _STORE is None:
        store = get_typestore(Stores.ROS2_JAZZY)
        types: dict = {}
        for name, text in _ACKERMANN_MSGS.items():
            types.update(get_types_from_msg(text, name))
        store.register(types)
        _STORE = store
    return _STORE


_STORE = None


def dds_type_name(msgtype: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_`` (the name a
    type has in DDS, which rmw_zenoh puts in its key expressions)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(msgtype: str) -> str:
    """REP-2016's ``RIHS01_<sha256>`` of the type description."""
    return typestore().hash_rihs01(msgtype)


def mangle(name: str) -> str:
    """rmw_zenoh's mangling for liveliness keys: every ``/`` as ``%`` (empty: ``%``)."""
    return name.replace("/", "%") if name else "%"


def topic_key(domain_id: int, topic: str, msgtype: str) -> str:
    """The data key expression of ``topic`` (fully qualified, e.g. ``/cmd_vel``)."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash(msgtype)}"


def node_token_key(domain_id: int, zid: str, node_id: int, node: str, namespace: str = "") -> str:
    return f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{node_id}/NN/%/{mangle(namespace)}/{node}"


def endpoint_token_key(
    domain_id: int, zid: str, node_id: int, entity_id: int, kind: str, node: str, topic: str, msgtype: str,
    *, namespace: str = "", qos: str = DEFAULT_QOS,
) -> str:
    """``kind``: ``MP`` (publisher) or ``MS`` (subscription)."""
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(namespace)}/{node}/"
            f"{mangle(topic)}/{dds_type_name(msgtype)}/{type_hash(msgtype)}/{qos}")


def token_node_name(key: str) -> str | None:
    """The node name of an endpoint or node liveliness token (the chunk after the
    mangled namespace: ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<ns>/<node>/...``)."""
    parts = key.split("/")
    return parts[8] if len(parts) > 8 and parts[0] == ADMIN_SPACE else None


@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to every sample it publishes."""

    sequence_number: int
    source_timestamp_ns: int
    """ns since the UNIX epoch, on the publisher's clock (never trusted for freshness)."""
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_LEN:
            raise ValueError(f"gid must be {GID_LEN} bytes, not {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp_ns, GID_LEN) + self.gid

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) < _ATTACHMENT.size:
            raise ValueError(f"attachment of {len(data)} bytes, expected {_ATTACHMENT.size + GID_LEN}")
        seq, ts, n = _ATTACHMENT.unpack_from(data)
        gid = bytes(data[_ATTACHMENT.size:])
        if n != GID_LEN or len(gid) != GID_LEN:
            raise ValueError(f"attachment gid of length byte {n} with {len(gid)} bytes, expected {GID_LEN}")
        return cls(seq, ts, gid)


# --- messages ------------------------------------------------------------------------


def _stamp(store, t_unix_ns: int):
    Time = store.types["builtin_interfaces/msg/Time"]
    return Time(sec=t_unix_ns // 1_000_000_000, nanosec=t_unix_ns % 1_000_000_000)


def drive_message(msg: str, cmd: DriveCommand, *, wheelbase_m: float, t_unix_ns: int, frame_id: str = "base_link"):
    """The ROS 2 message of a drive command: ``twist`` -> Twist (linear.x = v, angular.z =
    v tan(δ) / L, eq. 1); ``ackermann`` -> AckermannDriveStamped (speed, steering_angle)."""
    s = typestore()
    if msg == "twist":
        V = s.types["geometry_msgs/msg/Vector3"]
        wz = yaw_rate_from_steer(cmd.speed_mps, cmd.steer_rad, wheelbase_m)
        return s.types[TWIST](linear=V(x=cmd.speed_mps, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=wz))
    if msg == "ackermann":
        header = s.types["std_msgs/msg/Header"](stamp=_stamp(s, t_unix_ns), frame_id=frame_id)
        drive = s.types["ackermann_msgs/msg/AckermannDrive"](
            steering_angle=cmd.steer_rad, steering_angle_velocity=0.0, speed=cmd.speed_mps, acceleration=0.0, jerk=0.0
        )
        return s.types[ACKERMANN](header=header, drive=drive)
    raise ValueError(f"unknown drive message {msg!r} (twist, ackermann)")


def odometry_message(*, t_unix_ns: int, x_m: float, y_m: float, yaw_rad: float, speed_mps: float,
                     yaw_rate_radps: float, frame_id: str = "odom", child_frame_id: str = "base_link"):
    """nav_msgs/Odometry of a planar car: pose in ``odom`` (ENU, REP-103), twist in the
    body frame (linear.x = forward speed)."""
    s = typestore()
    T = s.types
    header = T["std_msgs/msg/Header"](stamp=_stamp(s, t_unix_ns), frame_id=frame_id)
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x_m, y=y_m, z=0.0), orientation=q)
    zero36 = np.zeros(36, dtype=np.float64)  # covariance unknown (REP-103 allows zeros)
    V = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](linear=V(x=speed_mps, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=yaw_rate_radps))
    return T[ODOMETRY](
        header=header,
        child_frame_id=child_frame_id,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zero36),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zero36.copy()),
    )


def serialize(message, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(message, msgtype))


def deserialize(data: bytes, msgtype: str):
    """The message, or ValueError for bytes that are not one (the caller counts it)."""
    try:
        return typestore().deserialize_cdr(data, msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on garbage
        raise ValueError(f"not a {msgtype} in CDR: {exc}") from None
