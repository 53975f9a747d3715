"""One ROS 2 node on one Zenoh session, the way rmw_zenoh makes one: publishers,
subscriptions and the ROS graph as liveliness tokens.

Apart from the wire format (:mod:`.ros2_wire`, pure) because it owns a session and its
entities, and apart from the GCS's link (:mod:`.ros2`) because the simulated car
(vehicles_sim/nodes/ugv_node.py) is the same node from the other side. As everywhere in
tandem, no Zenoh call runs in a Zenoh callback: samples wait in queues that the owner's
loop drains.
"""

from __future__ import annotations

import json
import logging
import math
import secrets
import time
from collections import deque
from typing import Any

import zenoh

from gcs.adapters.links.ros2_wire import (
    ADMIN_SPACE,
    GID_LEN,
    Attachment,
    dds_type_name,
    deserialize,
    endpoint_token_key,
    mangle,
    node_token_key,
    serialize,
    token_node_name,
    topic_key,
    type_hash,
)

log = logging.getLogger("tandem.ros2")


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
        # On zenoh's network thread (no hand-off to a Python thread): the arrival stamp
        # is then the sample's, not a thread wake's later. The callback only appends.
        self._entities.append(self.session.declare_subscriber(key, zenoh.handlers.Callback(queue, indirect=False)))
        self._token(endpoint_token_key(self.domain_id, self.zid, self.node_id, self._entity_id(), "MS",
                                       self.node_name, topic, msgtype, namespace=self.namespace))
        return Ros2Subscription(queue, msgtype, key)

    def graph(self) -> Ros2Graph:
        sub = self.session.liveliness().declare_subscriber(
            f"{ADMIN_SPACE}/{self.domain_id}/**", zenoh.handlers.FifoChannel(1024), history=True
        )
        self._entities.append(sub)
        return Ros2Graph(sub)
