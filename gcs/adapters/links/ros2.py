"""The UGV as a ROS 2 robot reached over Zenoh the way ``rmw_zenoh`` does it, without
ROS 2 installed (docs/ugv_links.md has the whole contract).

:class:`Ros2UgvLink` is the GCS's :class:`~gcs.core.interfaces.UgvLink`: drive commands
out, the car's liveness and speed in, one Odometry publisher trusted. It stands on
:mod:`.ros2_node` (:class:`Ros2Node`: one Zenoh session holding one ROS 2 node, which
the simulated car in vehicles_sim/nodes/ugv_node.py uses from the other side) and
:mod:`.ros2_wire` (rmw_zenoh's key expressions, liveliness tokens, attachment and CDR
messages). Their public names are re-exported here: ``ros2.Ros2Node``, ``ros2.TWIST``,
``ros2.topic_key`` and the rest are imported from this module.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import zenoh

from gcs.adapters.links.ros2_node import (
    Received,
    Ros2Graph,
    Ros2Node,
    Ros2Publisher,
    Ros2Subscription,
)
from gcs.adapters.links.ros2_wire import (
    ACKERMANN,
    ADMIN_SPACE,
    DEFAULT_QOS,
    GID_LEN,
    MSG_TYPES,
    ODOMETRY,
    TWIST,
    Attachment,
    dds_type_name,
    deserialize,
    drive_message,
    endpoint_token_key,
    mangle,
    node_token_key,
    odometry_message,
    serialize,
    token_node_name,
    topic_key,
    type_hash,
    typestore,
)
from gcs.adapters.links.ugv import DriveLimits
from gcs.core.interfaces import DriveCommand, UgvStatus

__all__ = [
    "ACKERMANN", "ADMIN_SPACE", "DEFAULT_QOS", "GID_LEN", "MSG_TYPES", "ODOMETRY", "STOP_REPEATS",
    "STOP_SPACING_S", "TWIST", "Attachment", "Received", "Ros2Graph", "Ros2Node", "Ros2Publisher",
    "Ros2Subscription", "Ros2UgvLink", "dds_type_name", "deserialize", "drive_message", "endpoint_token_key",
    "mangle", "node_token_key", "odometry_message", "serialize", "token_node_name", "topic_key", "type_hash",
    "typestore",
]

log = logging.getLogger("tandem.ros2")

_REOPEN_EVERY_S = 0.5
"""The link's retry of a car's router that did not answer."""
STOP_REPEATS = 5
STOP_SPACING_S = 0.01
"""On close: this many drive messages of speed 0, this far apart."""


class Ros2UgvLink(DriveLimits):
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
        DriveLimits.__init__(self, u)
        self.name = u.name
        self.msg = r.msg
        self.msgtype = MSG_TYPES[r.msg]
        self.topic = r.topic
        self.odom_topic = r.odom_topic
        self.car_node_name = r.car_node_name
        self.wheelbase_m = u.wheelbase_m
        self.odom_timeout_ns = int(r.odom_timeout_s * 1e9)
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
        limited = self.limit(cmd)
        if limited is None:
            return
        speed, steer = limited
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
