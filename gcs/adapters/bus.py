"""The Zenoh adapter: one session per process, typed publishers and subscriptions.

Rules it keeps (ARCHITECTURE.md, and zenoh-python's own advice):

- Every sample goes through a handler and is taken with ``try_recv`` (a notifying
  subscription's with ``try_recv_stamped``) from the owner's loop; nothing calls Zenoh
  from a callback. The notifying subscriptions' callback
  (:class:`_NotifyingQueue`: stamp, append, set an event) runs on zenoh's network
  thread itself; every other subscription is a ``RingChannel``, the GCS's mocap poses
  (:class:`MocapPoses`) one that its loop blocks on.
- Command topics publish with ``Priority.REAL_TIME``, ``express=True`` and
  ``CongestionControl.DROP``; their receivers keep only the newest sample
  (``RingChannel(1)``): a late command is worse than none. DROP needs zenoh's
  transmit queue, so the low-latency transport (which writes each put synchronously,
  with no timeout) is never enabled: a receiver that stops reading must not block us.
- Payloads are the schemas of :mod:`gcs.adapters.schemas`, decoded strictly. A payload that does
  not decode (or has the wrong encoding) is dropped, counted, and logged at most every
  few seconds; the node keeps running.
- Each process holds a liveliness token ``tandem/<dep>/alive/<node>`` for as long as its
  session is open.
- Sessions open with explicit endpoints and multicast scouting off unless configured:
  nothing binds beyond the configured addresses (127.0.0.1 in the simulated setup).
- ``[zenoh.security]`` is zenoh's own authentication, access control and TLS, applied
  by :func:`zenoh_settings` per role (:mod:`gcs.adapters.zenoh_security`).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, Sequence, TypeVar

import msgspec
import zenoh

from gcs.adapters import schemas, zenoh_security
from gcs.config import Config

log = logging.getLogger("tandem.bus")

M = TypeVar("M", bound=msgspec.Struct)

# Malformed-payload warnings at most this often per subscription.
_WARN_EVERY_S = 5.0


@dataclass(frozen=True, kw_only=True)
class ZenohSettings:
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    cfg: Config | None = field(default=None, repr=False)
    """With ``role``: the config whose ``[zenoh.security]`` the session applies."""
    role: str = ""
    name: str | None = None
    """The instance of a role with one user per instance (a UAV); None: the Bus's node."""
    autoconnect: bool = True
    """False: never connect to what scouting or gossip finds, only to ``connect`` (the
    GCS with direct endpoints: its access rules trust its own outgoing links)."""

    def to_zenoh(self, *, node: str | None = None) -> zenoh.Config:
        conf = zenoh.Config()
        # insert_json5 takes JSON text, not Python values.
        conf.insert_json5("mode", json.dumps(self.mode))
        # A client only connects (to its router); it has nothing to listen on.
        listen = [] if self.mode == "client" else list(self.listen)
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if not self.autoconnect:
            off = json.dumps({"router": [], "peer": []})
            conf.insert_json5("scouting/multicast/autoconnect", off)
            conf.insert_json5("scouting/gossip/autoconnect", off)
        if self.mode == "router":
            # The hub may start after the vehicles (tandem run starts them first): keep
            # retrying, and soon, so a late hub costs ~0.5 s, not zenoh's 4 s backoff.
            conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 500, "period_increase_factor": 2}))
        for key, value in self._security_options(node):
            conf.insert_json5(key, value)
        return conf

    def _security_options(self, node: str | None) -> list[tuple[str, str]]:
        if self.cfg is None:
            return []
        sec = self.cfg.zenoh.security
        user = password = ""
        if sec.mode == "usrpwd" and self.role != zenoh_security.ROUTER:
            user = zenoh_security.username(self.role, self.name or node)
            # Each process reads only its own password file.
            password = zenoh_security.read_password(sec.credentials_dir, user)
        return zenoh_security.security_options(self.cfg, role=self.role, user=user, password=password)


class _NotifyingQueue:
    """A bounded queue filled by a Zenoh callback that only stamps, appends and wakes
    (it calls nothing of Zenoh), so a loop can wake the moment a sample arrives
    instead of at its next tick. Each sample is queued with its arrival
    (``time.monotonic_ns()``); the newest arrival is kept in ``last_arrival_ns``."""

    def __init__(self, depth: int, wake: threading.Event | None) -> None:
        self._q: deque = deque(maxlen=depth)
        self._wake = wake
        self.last_arrival_ns = 0

    def __call__(self, sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        self.last_arrival_ns = t
        self._q.append((t, sample))
        if self._wake is not None:
            self._wake.set()

    def try_recv_stamped(self) -> tuple[int, zenoh.Sample] | None:
        """The oldest ``(arrival_ns, sample)``, or None when empty."""
        try:
            return self._q.popleft()
        except IndexError:
            return None


_MALFORMED = (msgspec.DecodeError, msgspec.ValidationError, ValueError)
"""What :func:`_decode_sample` raises for a sample to drop and count."""


def _decode_sample(sample: zenoh.Sample, schema: type[M], expected_encoding: str) -> M:
    """``sample``'s payload as ``schema``, strictly, or one of :data:`_MALFORMED`
    (a wrong encoding string is a ValueError)."""
    enc = str(sample.encoding)
    if enc != expected_encoding:
        raise ValueError(f"encoding {enc!r}, expected {expected_encoding!r}")
    return schemas.decode(sample.payload.to_bytes(), schema)  # type: ignore[return-value]


@dataclass
class Subscription(Generic[M]):
    """Samples of one key expression, decoded into ``schema``; poll with :meth:`drain`."""

    key: str
    schema: type[M]
    _sub: object
    received: int = 0
    malformed: int = 0
    _last_warn: float = field(default=-1e9, repr=False)

    def drain(self) -> list[M]:
        """Every sample waiting now, decoded, oldest first; malformed ones dropped."""
        return self._take(False)  # type: ignore[return-value]

    def drain_stamped(self) -> list[tuple[int, M]]:
        """:meth:`drain`, each message with its own arrival (``time.monotonic_ns()`` in
        the callback; 0 for a subscription that does not notify)."""
        return self._take(True)  # type: ignore[return-value]

    def _take(self, stamps: bool) -> list:
        out: list = []
        expected = self.schema.encoding()  # type: ignore[attr-defined]
        queue = self._sub if isinstance(self._sub, _NotifyingQueue) else None
        while True:
            if queue is not None:
                got = queue.try_recv_stamped()
                if got is None:
                    return out
                arrival, sample = got
            else:
                sample = self._sub.try_recv()  # type: ignore[attr-defined]
                if sample is None:
                    return out
                arrival = 0
            try:
                msg = _decode_sample(sample, self.schema, expected)
            except _MALFORMED as exc:
                self.malformed += 1
                now = time.monotonic()
                if now - self._last_warn >= _WARN_EVERY_S:
                    self._last_warn = now
                    log.warning("dropped malformed sample on %s (%d so far): %s", sample.key_expr, self.malformed, exc)
                continue
            self.received += 1
            out.append((arrival, msg) if stamps else msg)

    def latest(self) -> M | None:
        got = self.drain()
        return got[-1] if got else None

    @property
    def last_arrival_ns(self) -> int:
        """Arrival time of the newest sample (notifying subscriptions only; else 0)."""
        return getattr(self._sub, "last_arrival_ns", 0)


class MocapPoses:
    """Every body's pose (``tandem/<dep>/mocap/*/pose``) for the one loop thread that
    waits on them: the GCS's. :meth:`wait` blocks in zenoh's own channel (a
    ``RingChannel``: when the loop falls behind, the oldest pose is dropped, never the
    sender blocked), with the GIL released, so zenoh's network thread runs no Python for
    a pose (no callback to take the GIL for and hand it back) and the one thread a pose
    wakes is the loop itself. Against a callback that stamped, queued and set an event
    for the loop (its thread then waiting for the GIL the callback held), in eight
    interleaved pairs of traced ``tandem run``s: mocap-to-setpoint p50 0.520-0.701 ->
    0.448-0.556 ms, lower in seven (issue 12; README "Benchmarks").

    Arrival, on our clock: each pose is stamped when the loop takes it. Blocked in
    :meth:`wait`, that is the moment it arrives; a pose that came while the loop was
    busy is stamped when the loop next takes (:meth:`take` before each wait), up to one
    loop iteration late (a cycle, ~0.3 ms; at most a few ms for the once-a-second
    statistics or a viewer frame). A stamp is never before the arrival, so no pose
    passes the estimator's future-stamp check that its true arrival would fail; but a
    pose taken late looks younger by that much, so its staleness (and a lost mocap) is
    judged that much later: a few ms against timeouts of hundreds.

    A deadline: zenoh's ``recv`` has no timeout, so a thread of ours (asleep until the
    armed deadline) puts an empty sample, session-local, on ``wake_key``, a key inside
    the wildcard that no body can have (vehicle names match ``[a-z][a-z0-9_]*``). Anyone
    who puts there only wakes the loop early, which then finds nothing due. A
    session-local put never reaches zenoh's routing, where the access rules of
    ``[zenoh.security]`` apply (the GCS may not put poses): under ``tandem run``'s
    per-run rules the watchdog still cycles (tests/integration/test_faults.py, a frozen
    mocap). Should the timer thread ever die, :meth:`wait` polls instead of blocking.

    Per body: ``received`` and ``malformed`` (a payload that does not decode, or a pose
    whose ``body`` is not its key's); ``foreign`` counts poses on a key of no body of
    ours (dropped). A stranger flooding any mocap key pushes our poses out of the ring:
    on an open network, ``[zenoh.security]`` is what keeps strangers off these keys."""

    def __init__(self, session: zenoh.Session, keys: schemas.Keys, bodies: Sequence[str], *, depth: int) -> None:
        self._body_of = {keys.mocap_pose(b): b for b in bodies}
        self._wake_key = keys.mocap_pose(_WAKE_CHUNK)
        self._expected = schemas.MocapPose.encoding()
        self._sub = session.declare_subscriber(keys.mocap_pose("*"), zenoh.handlers.RingChannel(depth))
        self._handler = self._sub.handler
        self._wake_pub = session.declare_publisher(self._wake_key, express=True,
                                                   allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self.received = {b: 0 for b in bodies}
        self.malformed = {b: 0 for b in bodies}
        self.foreign = 0
        self.wakes = 0
        """Deadlines our timer thread woke the loop for."""
        self._last_warn = -1e9
        self._cond = threading.Condition()
        self._deadline_ns = _NEVER  # armed by wait()
        self._target_ns = _NEVER  # what the timer thread sleeps toward
        self._fired_ns = _NEVER
        self._closed = False
        self._last_put_warn = -1e9
        self._timer_lost_said = False
        self._timer = threading.Thread(target=self._run_timer, name="mocap-deadline", daemon=True)
        self._timer.start()

    def take(self) -> list[tuple[int, schemas.MocapPose]]:
        """Every pose waiting now, oldest first, each ``(arrival_ns, pose)``; never blocks."""
        out: list[tuple[int, schemas.MocapPose]] = []
        h = self._handler
        while (sample := h.try_recv()) is not None:
            self._accept(time.monotonic_ns(), sample, out)
        return out

    def wait(self, deadline_ns: int) -> list[tuple[int, schemas.MocapPose]]:
        """Until a pose arrives (at once if one waits) or ``deadline_ns`` (monotonic)
        passes: :meth:`take`'s list, empty at the deadline or for a wake of no pose.

        The deadline stays armed after a pose ends the wait; the loop's next wait arms
        its own, normally later (the watchdog's, after a cycle), which the timer then
        sleeps on toward without being woken. Only an earlier one (a partial frame's
        1 ms) wakes the timer to re-arm it. A deadline that passes while the loop is
        busy elsewhere leaves one empty wake in the ring: one extra turn of the loop."""
        if not self._timer.is_alive():
            return self._poll_until(deadline_ns)
        cond = self._cond
        with cond:
            self._deadline_ns = deadline_ns
            if deadline_ns < self._target_ns:
                cond.notify()  # the timer sleeps toward a later one (or none): re-arm it
        sample = self._handler.recv()
        out: list[tuple[int, schemas.MocapPose]] = []
        self._accept(time.monotonic_ns(), sample, out)
        out.extend(self.take())
        return out

    def _poll_until(self, deadline_ns: int) -> list[tuple[int, schemas.MocapPose]]:
        """:meth:`wait` without the timer thread: ``try_recv`` every 0.5 ms."""
        if not self._timer_lost_said:
            self._timer_lost_said = True
            log.error("the mocap deadline timer stopped; polling for poses every 0.5 ms instead")
        while True:
            got = self.take()
            if got or time.monotonic_ns() >= deadline_ns:
                return got
            time.sleep(0.0005)

    def _accept(self, arrival_ns: int, sample: zenoh.Sample, out: list) -> None:
        key = str(sample.key_expr)
        body = self._body_of.get(key)
        if body is None:
            if key != self._wake_key:
                self.foreign += 1
            return
        try:
            msg = _decode_sample(sample, schemas.MocapPose, self._expected)
            if msg.body != body:
                raise ValueError(f"body {msg.body!r} on the key of {body!r}")
        except _MALFORMED as exc:
            self.malformed[body] += 1
            now = time.monotonic()
            if now - self._last_warn >= _WARN_EVERY_S:
                self._last_warn = now
                log.warning("dropped malformed pose on %s (%d so far): %s", key, self.malformed[body], exc)
            return
        self.received[body] += 1
        out.append((arrival_ns, msg))

    def _run_timer(self) -> None:
        cond = self._cond
        with cond:
            while not self._closed:
                d = self._deadline_ns
                now = time.monotonic_ns()
                if d == self._fired_ns or d == _NEVER:
                    self._target_ns = _NEVER
                    cond.wait()  # until a new deadline is armed (or close)
                    continue
                if now < d:
                    self._target_ns = d
                    cond.wait((d - now) / 1e9)
                    continue
                # Due, and not yet woken for: the loop may be in recv() (if it took a pose
                # meanwhile, this wake only makes one extra turn of it).
                try:
                    self._wake_pub.put(b"")
                except Exception as exc:  # never die: a loop blocked in recv() needs us
                    if self._closed:
                        return
                    if time.monotonic() - self._last_put_warn >= _WARN_EVERY_S:
                        self._last_put_warn = time.monotonic()
                        log.warning("mocap deadline: the wake put failed (%s); retrying", exc)
                    self._target_ns = now + _PUT_RETRY_NS
                    cond.wait(_PUT_RETRY_NS / 1e9)
                    continue
                self._fired_ns = d
                self._target_ns = _NEVER
                self.wakes += 1

    def undeclare(self) -> None:
        """Stop the timer thread, then undeclare (the Bus does this on close)."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._timer.join(timeout=2.0)
        for e in (self._wake_pub, self._sub):
            try:
                e.undeclare()
            except zenoh.ZError:
                pass


# The key chunk of MocapPoses' wake samples: no vehicle name starts with "_".
_WAKE_CHUNK = "_wake"
_NEVER = 1 << 62
_PUT_RETRY_NS = 1_000_000


class Publisher(Generic[M]):
    def __init__(self, pub: zenoh.Publisher, schema: type[M]) -> None:
        self._pub = pub
        self._encoding = zenoh.Encoding(schema.encoding())  # type: ignore[attr-defined]
        self.schema = schema
        self.sent = 0

    def put(self, msg: M) -> None:
        self._pub.put(schemas.encode(msg), encoding=self._encoding)  # type: ignore[arg-type]
        self.sent += 1


class FramePublisher(Generic[M]):
    """The bodies of one mocap frame, put back to back so that they leave together:
    every body but the frame's last is put batched (not express) and the last express,
    at one priority (DATA_HIGH), so zenoh sends what waits in the batch with it. The
    GCS cycles on a frame's last body; sent one express put per body, the last arrived
    p50 93-102 us after the first here, sent this way 65-70 us (two interleaved pairs of
    traced tandem runs, issue 12). If the last put raised, the batched ones before it
    still leave with zenoh's next batch. Each body's key has one publisher of each kind."""

    def __init__(self, batched: dict[str, Publisher[M]], express: dict[str, Publisher[M]]) -> None:
        self._batched = batched
        self._express = express

    def put_frame(self, poses: Sequence[tuple[str, M]]) -> None:
        """Put ``(body, message)`` pairs in order, the last one express."""
        last = len(poses) - 1
        for i, (body, msg) in enumerate(poses):
            (self._express if i == last else self._batched)[body].put(msg)


class AliveWatch:
    """Liveliness of the nodes under a key expression (``tandem/<dep>/alive/*``)."""

    def __init__(self, sub: object) -> None:
        self._sub = sub
        self._alive: set[str] = set()

    def poll(self) -> set[str]:
        while True:
            s = self._sub.try_recv()  # type: ignore[attr-defined]
            if s is None:
                return self._alive
            node = str(s.key_expr).rsplit("/", 1)[-1]
            if s.kind == zenoh.SampleKind.PUT:
                self._alive.add(node)
            else:
                self._alive.discard(node)

    def is_alive(self, node: str) -> bool:
        return node in self.poll()


class Bus:
    """One process's Zenoh session. A context manager: on exit every publisher,
    subscriber and token is undeclared and the session closed."""

    def __init__(self, settings: ZenohSettings, *, deployment: str, node: str) -> None:
        self.settings = settings
        self.keys = schemas.Keys(deployment)
        self.node = node
        self._session: zenoh.Session | None = None
        self._entities: list[object] = []

    def __enter__(self) -> Bus:
        self._session = zenoh.open(self.settings.to_zenoh(node=self.node))
        try:
            self._token = self._session.liveliness().declare_token(self.keys.alive(self.node))
        except BaseException:
            self._session.close()  # a half-open bus must not leave its session behind
            self._session = None
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("Bus is not open (use it as a context manager)")
        return self._session

    def close(self) -> None:
        if self._session is None:
            return
        for e in reversed(self._entities):
            try:
                e.undeclare()  # type: ignore[attr-defined]
            except zenoh.ZError:
                pass
        self._entities.clear()
        try:
            self._token.undeclare()
        except zenoh.ZError:
            pass
        self._session.close()
        self._session = None

    def publisher(self, key: str, schema: type[M], *, command: bool = False, express: bool = False) -> Publisher[M]:
        """``command=True``: real-time priority, express, dropped under congestion.
        ``express=True``: sent at once rather than batched (measurements a control
        loop waits for, such as mocap poses), high data priority."""
        if command:
            pub = self.session.declare_publisher(
                key,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
                congestion_control=zenoh.CongestionControl.DROP,
            )
        elif express:
            pub = self.session.declare_publisher(
                key,
                priority=zenoh.Priority.DATA_HIGH,
                express=True,
                congestion_control=zenoh.CongestionControl.DROP,
            )
        else:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self._entities.append(pub)
        return Publisher(pub, schema)

    def frame_publisher(self, keys: dict[str, str], schema: type[M]) -> FramePublisher[M]:
        """Publishers for the bodies of one mocap frame (``keys``: body -> key), sent
        together by :meth:`FramePublisher.put_frame`."""
        def declare(key: str, express: bool) -> Publisher[M]:
            pub = self.session.declare_publisher(key, priority=zenoh.Priority.DATA_HIGH, express=express,
                                                 congestion_control=zenoh.CongestionControl.DROP)
            self._entities.append(pub)
            return Publisher(pub, schema)

        return FramePublisher({b: declare(k, False) for b, k in keys.items()},
                              {b: declare(k, True) for b, k in keys.items()})

    def subscribe(self, key: str, schema: type[M], *, depth: int = 1) -> Subscription[M]:
        """Keep the newest ``depth`` samples (``RingChannel``): older ones are overwritten."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(depth))
        self._entities.append(sub)
        return Subscription(key=key, schema=schema, _sub=sub)

    def subscribe_notify(self, key: str, schema: type[M], wake: threading.Event | None, *,
                         depth: int = 16) -> Subscription[M]:
        """Like :meth:`subscribe`, each sample stamped with its arrival on our clock
        (:meth:`Subscription.drain_stamped`; the newest in ``last_arrival_ns``), and
        ``wake`` set when one arrives (None: stamping only)."""
        queue = _NotifyingQueue(depth, wake)
        # indirect=False: called on zenoh's network thread itself, not handed to a Python
        # thread of zenoh-python's first (one thread wake less per sample: traced tandem
        # runs' mocap -> setpoint p50 -6 %, p99 -9 %). Safe because the callback only
        # stamps, appends and sets the event; it never calls zenoh or blocks.
        sub = self.session.declare_subscriber(key, zenoh.handlers.Callback(queue, indirect=False))
        self._entities.append(sub)
        return Subscription(key=key, schema=schema, _sub=queue)

    def mocap_poses(self, bodies: Sequence[str], *, depth: int) -> MocapPoses:
        """Every body's pose, for a loop that blocks on them (:class:`MocapPoses`)."""
        poses = MocapPoses(self.session, self.keys, bodies, depth=depth)
        self._entities.append(poses)
        return poses

    def watch_alive(self, key: str | None = None) -> AliveWatch:
        sub = self.session.liveliness().declare_subscriber(
            key or self.keys.alive_all(), zenoh.handlers.FifoChannel(256), history=True
        )
        self._entities.append(sub)
        return AliveWatch(sub)


def zenoh_settings(cfg: Config, *, role: str, name: str | None = None) -> ZenohSettings:
    """Session settings of a process: the hub (``zenoh.hub``: ``gcs`` or ``supervisor``)
    listens on ``gcs_listen`` where the others connect; any other role is a node. With
    ``hub = "router"`` the hub is an outside router (``tandem router``, a lab's zenohd)
    and every tandem process is a node of it.
    ``role`` (gcs, ugv, mocap, uav, viewer, supervisor) also picks the process's Zenoh
    user under ``[zenoh.security]`` (a UAV's user is
    ``uav-<name>``, ``name`` defaulting to the Bus's node name); only the hub holds the
    dictionary and the access rules (see :mod:`gcs.adapters.zenoh_security`)."""
    z = cfg.zenoh
    if z.security.mode == "per_run":
        log.warning("zenoh: security mode per_run but no credentials were provisioned (a process started "
                    "outside tandem run/sim): this session is unauthenticated")
    common = dict(mode=z.mode, multicast_scouting=z.multicast_scouting, cfg=cfg, role=role, name=name)
    if role == z.hub:
        return ZenohSettings(listen=tuple(z.gcs_listen), connect=(), **common)
    # zenoh.direct_endpoints: the mocap's poses and the GCS's drive commands skip the hub
    # (zenoh_security.direct_access_control keeps the hub's rules on that link). The GCS
    # then listens on the direct endpoints only: its rules take any link of another
    # protocol for the one it opened to the hub (the config refuses node_listen beside
    # direct_endpoints; this holds even for a Config built around that check).
    if role == "gcs" and z.direct_endpoints:
        return ZenohSettings(listen=tuple(z.direct_endpoints), connect=tuple(z.connect), autoconnect=False, **common)
    if role in zenoh_security.DIRECT_USERS:
        return ZenohSettings(listen=tuple(z.node_listen), connect=(*z.connect, *z.direct_endpoints), **common)
    return ZenohSettings(listen=tuple(z.node_listen), connect=tuple(z.connect), **common)


def router_settings(cfg: Config, *, listen: tuple[str, ...] | None = None) -> ZenohSettings:
    """The session of ``tandem router``: zenoh's own router mode on ``listen`` (default
    ``gcs_listen``), connecting nowhere, multicast scouting off. Under
    ``[zenoh.security]`` it is the hub: it checks every client against the
    ``dictionary_file`` and enforces the access rules, as the supervisor does in
    ``tandem run`` (:mod:`gcs.adapters.zenoh_security`)."""
    return ZenohSettings(mode="router", listen=tuple(listen or cfg.zenoh.gcs_listen), connect=(),
                         multicast_scouting=False, cfg=cfg, role=zenoh_security.ROUTER)
