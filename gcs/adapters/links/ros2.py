"""A ROS 2 robot reached over Zenoh the way ``rmw_zenoh`` does it, without ROS 2 installed.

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

:class:`Ros2Node` is one Zenoh session holding one ROS 2 node; :class:`Ros2UgvLink` is
the GCS's :class:`~gcs.core.interfaces.UgvLink` over it. The simulated car
(vehicles_sim/nodes/ugv_node.py) uses the same node from the other side. As everywhere
in tandem, no Zenoh call runs in a Zenoh callback: samples wait in channels that the
owner's loop drains.
"""

from __future__ import annotations

import json
import logging
import math
import secrets
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from gcs.core.control.steering import within_limits, yaw_rate_from_steer
from gcs.core.interfaces import DriveCommand, UgvStatus

log = logging.getLogger("tandem.ros2")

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
_REOPEN_EVERY_S = 0.5
"""The link's retry of a car's router that did not answer."""
STOP_REPEATS = 5
STOP_SPACING_S = 0.01
"""On close: this many drive messages of speed 0, this far apart."""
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


# --- the node ------------------------------------------------------------------------


class Received:
    """One sample taken from a subscription."""

    __slots__ = ("message", "attachment", "arrival_ns")

    def __init__(self, message, attachment: Attachment | None, arrival_ns: int) -> None:
        self.message = message
        self.attachment = attachment
        self.arrival_ns = arrival_ns


class _Queue:
    """Filled by a Zenoh callback that only appends (it calls nothing of Zenoh), with the
    arrival time on this host's monotonic clock."""

    def __init__(self, depth: int) -> None:
        self._q: deque = deque(maxlen=depth)

    def __call__(self, sample: zenoh.Sample) -> None:
        self._q.append((sample, time.monotonic_ns()))

    def pop(self):
        try:
            return self._q.popleft()
        except IndexError:
            return None


class Ros2Subscription:
    def __init__(self, queue: _Queue, msgtype: str, key: str) -> None:
        self._queue = queue
        self.msgtype = msgtype
        self.key = key
        self.received = 0
        self.malformed = 0
        self._last_warn = -math.inf

    def drain(self) -> list[Received]:
        """Every sample waiting now, decoded, oldest first; malformed ones dropped and
        counted (a bad payload or attachment)."""
        out = []
        while (item := self._queue.pop()) is not None:
            sample, arrival = item
            try:
                msg = deserialize(sample.payload.to_bytes(), self.msgtype)
                att = sample.attachment
                attachment = Attachment.decode(att.to_bytes()) if att is not None else None
            except ValueError as exc:
                self.malformed += 1
                now = time.monotonic()
                if now - self._last_warn > 5.0:
                    self._last_warn = now
                    log.warning("dropped malformed %s on %s (%d so far): %s", self.msgtype, self.key, self.malformed, exc)
                continue
            self.received += 1
            out.append(Received(msg, attachment, arrival))
        return out


class Ros2Publisher:
    def __init__(self, pub, msgtype: str, gid: bytes, *, session: zenoh.Session, key: str) -> None:
        self._pub = pub
        self._session = session
        self.key = key
        self.msgtype = msgtype
        self.gid = gid
        self.seq = 0

    def publish(self, message, *, block: bool = False) -> None:
        """One sample. ``block``: this one waits for room rather than being dropped under
        congestion, at real-time priority (a stop must arrive; it is not late by then)."""
        self.seq += 1
        att = Attachment(self.seq, time.time_ns(), self.gid).encode()
        payload = serialize(message, self.msgtype)
        if block:
            # Same key, GID and sequence as the publisher's samples: one ROS 2 publisher.
            self._session.put(self.key, payload, attachment=att, congestion_control=zenoh.CongestionControl.BLOCK,
                              priority=zenoh.Priority.REAL_TIME, express=True)
        else:
            self._pub.put(payload, attachment=att)


class Ros2Graph:
    """The ROS graph as liveliness tokens under ``@ros2_lv/<domain>/**``: which entity
    keys are present now."""

    def __init__(self, sub) -> None:
        self._sub = sub
        self.tokens: set[str] = set()

    def poll(self) -> set[str]:
        while (s := self._sub.try_recv()) is not None:
            key = str(s.key_expr)
            if s.kind == zenoh.SampleKind.PUT:
                self.tokens.add(key)
            else:
                self.tokens.discard(key)
        return self.tokens

    def endpoints(self, kind: str, topic: str, msgtype: str, *, node: str | None = None) -> list[str]:
        """Present tokens of ``kind`` (MP/MS) on ``topic`` with ``msgtype`` (and its hash);
        ``node``: of the node of that name only."""
        tail = f"/{mangle(topic)}/{dds_type_name(msgtype)}/{type_hash(msgtype)}/"
        found = [k for k in self.poll() if f"/{kind}/" in k and tail in k]
        if node is not None:
            found = [k for k in found if token_node_name(k) == node]
        return found


class Ros2Node:
    """One Zenoh session with one ROS 2 node on it; a context manager (on exit every
    token, publisher and subscriber is undeclared and the session closed).

    ``mode="client"`` connects to ``endpoint`` (the GCS to a robot's rmw_zenohd, as
    rmw_zenoh's README has a remote host's RViz do) and listens nowhere: the router
    forwards everything between a client and the robot's nodes. A peer would not do:
    rmw_zenohd does not broker between peers (``peers_failover_brokering`` off, ros2/rmw_zenoh
    #341; zenoh 1.x does not either), and the robot's nodes listen on its localhost only,
    so a peer elsewhere would hear nothing. A client's open fails while the router is
    down (the caller retries: :class:`Ros2UgvLink`). ``mode="peer"`` connects there too
    and keeps retrying (a node on the router's host). ``mode="router"`` listens there
    (the simulated car stands in for its own router)."""

    def __init__(self, *, endpoint: str, mode: str, domain_id: int, node_name: str, namespace: str = "") -> None:
        if mode not in ("router", "peer", "client"):
            raise ValueError(f"mode {mode!r}")
        self.endpoint = endpoint
        self.mode = mode
        self.domain_id = domain_id
        self.node_name = node_name
        self.namespace = namespace
        self.node_id = 0
        self._next_entity = 1
        self._entities: list[Any] = []
        self._session: zenoh.Session | None = None

    def _config(self) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.mode == "router":
            conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
            conf.insert_json5("connect/endpoints", "[]")
        else:
            conf.insert_json5("listen/endpoints", "[]")
            conf.insert_json5("connect/endpoints", json.dumps([self.endpoint]))
            # A car that boots after the GCS: keep trying, soon (not zenoh's 4 s backoff).
            conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000,
                                                           "period_increase_factor": 2}))
            # A peer opens even when the router is not up yet and keeps retrying (with a
            # timeout of 0 zenoh 1.x tried only once); a client's open fails after this.
            conf.insert_json5("connect/timeout_ms", "300")
            if self.mode == "peer":
                conf.insert_json5("connect/exit_on_failure", "false")
        return conf

    def __enter__(self) -> Ros2Node:
        self._session = zenoh.open(self._config())
        try:
            self.zid = str(self._session.info.zid())
            self._token(node_token_key(self.domain_id, self.zid, self.node_id, self.node_name, self.namespace))
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._session is None:
            return
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except zenoh.ZError:
                pass
        self._entities.clear()
        self._session.close()
        self._session = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("Ros2Node is not open (use it as a context manager)")
        return self._session

    def _token(self, key: str) -> None:
        self._entities.append(self.session.liveliness().declare_token(key))

    def _entity_id(self) -> int:
        n = self._next_entity
        self._next_entity += 1
        return n

    def publisher(self, topic: str, msgtype: str, *, command: bool = False) -> Ros2Publisher:
        """A ROS 2 publisher (MP token, attachment on every put). ``command``: real-time
        priority, express, dropped under congestion (a late drive command is worse than
        none)."""
        key = topic_key(self.domain_id, topic, msgtype)
        opts: dict[str, Any] = {"congestion_control": zenoh.CongestionControl.DROP}
        if command:
            opts.update(priority=zenoh.Priority.REAL_TIME, express=True)
        pub = self.session.declare_publisher(key, **opts)
        self._entities.append(pub)
        self._token(endpoint_token_key(self.domain_id, self.zid, self.node_id, self._entity_id(), "MP",
                                       self.node_name, topic, msgtype, namespace=self.namespace))
        return Ros2Publisher(pub, msgtype, secrets.token_bytes(GID_LEN), session=self.session, key=key)

    def subscribe(self, topic: str, msgtype: str, *, depth: int = 16) -> Ros2Subscription:
        """A ROS 2 subscription (MS token); keeps the newest ``depth`` samples."""
        key = topic_key(self.domain_id, topic, msgtype)
        queue = _Queue(depth)
        self._entities.append(self.session.declare_subscriber(key, queue))
        self._token(endpoint_token_key(self.domain_id, self.zid, self.node_id, self._entity_id(), "MS",
                                       self.node_name, topic, msgtype, namespace=self.namespace))
        return Ros2Subscription(queue, msgtype, key)

    def graph(self) -> Ros2Graph:
        sub = self.session.liveliness().declare_subscriber(
            f"{ADMIN_SPACE}/{self.domain_id}/**", zenoh.handlers.FifoChannel(1024), history=True
        )
        self._entities.append(sub)
        return Ros2Graph(sub)


# --- the GCS's link ------------------------------------------------------------------


class Ros2UgvLink:
    """The UGV as a ROS 2 robot (:class:`~gcs.core.interfaces.UgvLink`), from ``[ugv.ros2]``.

    A Zenoh client of the car's router (:class:`Ros2Node`), opened at construction and,
    while the router does not answer, again every half second (the car counts lost
    meanwhile). Drive commands go out as Twist or AckermannDriveStamped on ``topic``, speed clipped to
    ``[ugv] speed_max_mps`` and steering to ``steer_limit_rad``. The car is judged alive
    on this host's clock: with ``odom_topic``, while its Odometry keeps arriving (within
    ``odom_timeout_s``), and its speed is the odometry's forward speed; without, while a
    subscription of our type to ``topic`` by the node ``car_node_name`` is in the ROS
    graph (the car's node is up and listening), and its speed is unknown (NaN: mocap's is
    used). The car's own deadman (it stops when commands stop) is the car's: ROS 2
    messages carry no validity.

    The odometry is locked to one publisher: the GID in the attachment of the first
    sample. A sample from another GID, or a second publisher's token on ``odom_topic``,
    is a refusal (:attr:`refusal`, logged once): the car counts lost from then on, as
    the MAVLink links refuse two vehicles with one sysid, since which of them is the car
    is unknown. Unauthenticated (the robot's own network): it guards against mistakes (a
    replayed bag, a second robot, a test publisher), not against an attacker.
    """

    def __init__(self, cfg) -> None:
        u = cfg.ugv
        r = u.ros2
        self.name = u.name
        self.msg = r.msg
        self.msgtype = MSG_TYPES[r.msg]
        self.topic = r.topic
        self.odom_topic = r.odom_topic
        self.car_node_name = r.car_node_name
        self.wheelbase_m = u.wheelbase_m
        self.steer_limit_rad = u.steer_limit_rad
        self.speed_max_mps = u.speed_max_mps
        self.odom_timeout_ns = int(r.odom_timeout_s * 1e9)
        self.rejected = 0
        """Non-finite commands, not sent."""
        self.clipped = 0
        """Commands sent with their speed or steering clipped to the car's limits."""
        self.odom_unattributed = 0
        """Odometry samples without an rmw_zenoh attachment (no GID): not used."""
        self.refusal: str | None = None
        self.unsent = 0
        """Commands dropped while the car's router did not answer yet."""
        self._odom_gid: bytes | None = None
        self._odom_speed = math.nan
        self._odom_arrival_ns: int | None = None
        self._router, self._domain_id, self._node_name = r.router, r.domain_id, r.node_name
        self.ready = False
        """The session to the car's router is open (set once, by whichever thread opened it)."""
        self._closed = threading.Event()
        self._opener: threading.Thread | None = None
        if not self._open():
            log.warning("ugv %s: the car's router %s does not answer: retrying every %.1f s, the car counts lost",
                        self.name, r.router, _REOPEN_EVERY_S)
            self._opener = threading.Thread(target=self._keep_opening, name=f"ros2-open-{self.name}", daemon=True)
            self._opener.start()

    def _open(self) -> bool:
        """One attempt at the client session and its entities; True once open."""
        node = Ros2Node(endpoint=self._router, mode="client", domain_id=self._domain_id, node_name=self._node_name)
        try:
            node.__enter__()
        except zenoh.ZError:
            return False
        try:
            pub = node.publisher(self.topic, self.msgtype, command=True)
            odom = node.subscribe(self.odom_topic, ODOMETRY, depth=8) if self.odom_topic else None
            graph = node.graph()
        except BaseException:
            node.close()
            raise
        self.node, self._pub, self._odom, self._graph = node, pub, odom, graph
        self.ready = True  # last: the loop's thread reads the entities only after this
        return True

    def _keep_opening(self) -> None:
        while not self._closed.wait(_REOPEN_EVERY_S):
            if self._open():  # close() joins this thread before it looks at `ready`
                log.info("ugv %s: the car's router %s answered", self.name, self._router)
                return

    @property
    def seq(self) -> int:
        return self._pub.seq if self.ready else 0

    def close(self) -> None:
        """Stops first, whatever the car's state: a few, blocking rather than dropped
        under congestion (the car's deadman is the last resort, not the plan)."""
        self._closed.set()
        if self._opener is not None:
            self._opener.join(5.0)
        if not self.ready:
            return  # never reached the car: nothing to stop, nothing to close
        try:
            for i in range(STOP_REPEATS):
                if i:
                    time.sleep(STOP_SPACING_S)
                self._pub.publish(self._message(DriveCommand(0.0, 0.0)), block=True)
        except zenoh.ZError:
            log.exception("ugv %s: the stop commands could not be sent", self.name)
        finally:
            self.node.close()

    def _message(self, cmd: DriveCommand):
        return drive_message(self.msg, cmd, wheelbase_m=self.wheelbase_m, t_unix_ns=time.time_ns())

    def send_drive(self, t_ns: int, cmd: DriveCommand) -> None:
        limited = within_limits(cmd.speed_mps, cmd.steer_rad, self.speed_max_mps, self.steer_limit_rad)
        if limited is None:
            self.rejected += 1
            return
        speed, steer = limited
        if speed != cmd.speed_mps or steer != cmd.steer_rad:
            self.clipped += 1
        if not self.ready:
            self.unsent += 1
            return
        self._pub.publish(self._message(DriveCommand(speed, steer)))

    def _refuse(self, reason: str) -> None:
        if self.refusal is None:
            self.refusal = reason
            log.error("ugv %s: refused: %s; the car counts lost", self.name, reason)

    def ugv_status(self, now_ns: int) -> UgvStatus:
        if not self.ready:
            return UgvStatus(alive=False, speed_mps=math.nan)
        if self._odom is not None:
            for r in self._odom.drain():
                if r.attachment is None:
                    self.odom_unattributed += 1  # no GID: cannot be told from a stranger's
                    continue
                if self._odom_gid is None:
                    self._odom_gid = r.attachment.gid
                elif r.attachment.gid != self._odom_gid:
                    self._refuse(f"two publishers of Odometry on {self.odom_topic} (GIDs {self._odom_gid.hex()} "
                                 f"and {r.attachment.gid.hex()}): which one is the car is unknown")
                v = float(r.message.twist.twist.linear.x)
                if math.isfinite(v):
                    self._odom_speed, self._odom_arrival_ns = v, r.arrival_ns
            publishers = self._graph.endpoints("MP", self.odom_topic, ODOMETRY)
            if len(publishers) > 1:
                nodes = sorted({token_node_name(k) or "?" for k in publishers})
                self._refuse(f"{len(publishers)} Odometry publishers on {self.odom_topic} in the ROS graph "
                             f"(nodes {', '.join(nodes)}): which one is the car is unknown")
            if self.refusal is not None:
                return UgvStatus(alive=False, speed_mps=math.nan)
            fresh = self._odom_arrival_ns is not None and now_ns - self._odom_arrival_ns <= self.odom_timeout_ns
            return UgvStatus(alive=fresh, speed_mps=self._odom_speed if fresh else math.nan)
        # Only the car's own node listening counts: `ros2 topic echo` subscribes too.
        alive = bool(self._graph.endpoints("MS", self.topic, self.msgtype, node=self.car_node_name))
        return UgvStatus(alive=alive, speed_mps=math.nan)

    @property
    def odom_malformed(self) -> int:
        return self._odom.malformed if self.ready and self._odom is not None else 0
