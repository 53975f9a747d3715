"""A multi-peer MAVLink 2 endpoint on one UDP socket, as PX4 SITL serves a ground
station and an offboard API at the same time.

The server binds one address and serves every peer that sends it a valid frame: each
peer (by source address) gets its own pymavlink ``MAVLink`` object, i.e. its own
parser state, its own outgoing sequence numbers, its own signing state and its own
stream rates (``SET_MESSAGE_INTERVAL`` is per link, as on PX4). A peer silent for
``peer_timeout_s`` is forgotten. Telemetry goes to every live peer; replies go to the
peer that asked.

Robustness: a datagram is parsed on its own (UDP frames never span datagrams), so a
truncated or garbage datagram cannot swallow the next one; whatever does not decode
is dropped and counted by kind. With a signing key every outgoing frame is signed and
an incoming frame that is unsigned, badly signed or replayed is rejected and counted; a
peer that never sent a correctly signed frame gets nothing. Replay protection is per
(link id, system id, component id) across every peer: one
:class:`~gcs.adapters.links.mavlink.signing.ReplayGuard` for the socket, shared by the
peers' parsers, so a signed frame captured from one peer and sent again from a new
source address is a replay, not a new stream.

There is no thread here: the owner polls :meth:`receive` when :meth:`fileno` is
readable (one reader per socket) and calls :meth:`send` from the same loop.
"""

from __future__ import annotations

import os

# Before any pymavlink import: mavutil and the dialects read it at import time.
os.environ["MAVLINK20"] = "1"

import errno
import socket
import time
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from gcs.adapters.links.mavlink.signing import (
    ReplayGuard,
    enable_signing,
    new_parser,
    reset_parser,
    signing_timestamp_now,
    stamp_outgoing,
)

__all__ = ["MavlinkServer", "Peer", "ServerCounters", "mavlink2", "signing_timestamp_now"]

_MAX_DATAGRAM = 65535


@dataclass
class Peer:
    """One client link, keyed by its UDP source address."""

    address: tuple[str, int]
    mav: mavlink2.MAVLink
    link_id: int
    first_s: float
    last_rx_s: float
    valid: bool = False
    """Sent at least one frame that decoded (and, with signing, verified)."""
    received: int = 0
    sent: int = 0
    intervals_s: dict[int, float] = field(default_factory=dict)
    """Stream interval per message id (0: off)."""
    next_due_s: dict[int, float] = field(default_factory=dict)
    outbox: deque = field(default_factory=deque)
    """Messages queued for this peer (e.g. a parameter list), drained a few per tick."""


@dataclass
class ServerCounters:
    datagrams: int = 0
    messages: int = 0
    malformed: int = 0
    """Bytes that are not a MAVLink frame: bad CRC, length, prefix, truncated frames."""
    bad_signature: int = 0
    """Frames rejected by signing: unsigned, badly signed, or replayed."""
    replayed: int = 0
    """Of those, correctly signed frames refused for their timestamp (not after the
    stream's last one, or a new stream over a minute old)."""
    unknown_id: int = 0
    """Well-formed frames of message ids outside the dialect."""
    send_errors: int = 0
    peers_seen: int = 0
    peers_expired: int = 0
    peers_refused: int = 0
    """Datagrams from new addresses dropped because the peer table was full."""

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class MavlinkServer:
    """UDP MAVLink 2 endpoint for many peers; a context manager (closes its socket)."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        sysid: int,
        compid: int,
        signing_key: bytes | None = None,
        default_intervals_s: Mapping[int, float] | None = None,
        peer_timeout_s: float = 10.0,
        max_peers: int = 16,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.signing_key = signing_key
        self.guard = ReplayGuard(signing_key) if signing_key is not None else None
        """The socket's one signing state for every peer (raises on a bad key length)."""
        self.default_intervals_s = dict(default_intervals_s or {})
        self.peer_timeout_s = peer_timeout_s
        self.max_peers = max_peers
        self.counters = ServerCounters()
        self._peers: dict[tuple[str, int], Peer] = {}
        self._next_link_id = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        # A GCS burst (parameter list, mission) must not overflow the socket queue.
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.encoder = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        """Builds message objects (``*_encode``); packing is per peer."""

    # ------------------------------------------------------------------ lifetime

    def __enter__(self) -> MavlinkServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._sock.fileno() >= 0:
            self._sock.close()
        self._peers.clear()

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); the port the OS chose when asked for 0."""
        return self._sock.getsockname()

    # ------------------------------------------------------------------ peers

    def peers(self) -> list[Peer]:
        """Live peers that have sent a valid frame."""
        return [p for p in self._peers.values() if p.valid]

    def _new_peer(self, addr: tuple[str, int], now_s: float) -> Peer | None:
        if len(self._peers) >= self.max_peers:
            # Make room by dropping a peer that never sent anything valid, else refuse.
            stale = [a for a, p in self._peers.items() if not p.valid]
            if not stale:
                self.counters.peers_refused += 1
                return None
            del self._peers[min(stale, key=lambda a: self._peers[a].last_rx_s)]
        mav = new_parser(self.sysid, self.compid, dialect=mavlink2)
        link_id = self._next_link_id
        self._next_link_id = (self._next_link_id + 1) % 256
        if self.guard is not None:
            enable_signing(mav, self.guard, link_id=link_id)
        peer = Peer(address=addr, mav=mav, link_id=link_id, first_s=now_s, last_rx_s=now_s)
        for msg_id, interval in self.default_intervals_s.items():
            peer.intervals_s[msg_id] = interval
            peer.next_due_s[msg_id] = now_s
        self._peers[addr] = peer
        return peer

    def expire(self, now_s: float) -> list[Peer]:
        """Forget peers silent for ``peer_timeout_s``; returns them."""
        gone = [p for p in self._peers.values() if now_s - p.last_rx_s > self.peer_timeout_s]
        for p in gone:
            del self._peers[p.address]
            if p.valid:
                self.counters.peers_expired += 1
        return gone

    # ------------------------------------------------------------------ receive

    def receive(self, now_s: float) -> list[tuple[Peer, object]]:
        """Every datagram waiting now, parsed: (peer, message) for each valid frame.

        Each message carries ``_rx_ns``, ``time.monotonic_ns()`` when its datagram was
        read, before parsing (an attribute on the message, like the ``_timestamp``
        pymavlink's mavutil sets after parsing): the arrival the benchmark's trace
        stamps, not the moment a handler ran after the frames queued before it."""
        out: list[tuple[Peer, object]] = []
        c = self.counters
        while True:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
                rx_ns = time.monotonic_ns()
            except BlockingIOError:
                return out
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.EINTR):
                    continue
                raise
            c.datagrams += 1
            peer = self._peers.get(addr)
            if peer is None:
                peer = self._new_peer(addr, now_s)
                if peer is None:
                    continue
            mav = peer.mav
            try:
                msgs = mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - pymavlink raises several kinds on garbage
                msgs = []
                c.malformed += 1
            if reset_parser(mav):  # a partial frame left at the end of the datagram
                c.malformed += 1
            for m in msgs:
                kind = m.get_type()
                if kind == "BAD_DATA":
                    if "signature" in str(getattr(m, "reason", "")).lower():
                        self._count_signing()
                    else:
                        c.malformed += 1
                    continue
                if isinstance(m, mavlink2.MAVLink_unknown):
                    c.unknown_id += 1
                    continue
                if not peer.valid:
                    peer.valid = True
                    c.peers_seen += 1
                peer.last_rx_s = now_s
                peer.received += 1
                c.messages += 1
                m._rx_ns = rx_ns
                out.append((peer, m))

    def _count_signing(self) -> None:
        g = self.guard
        if g is None:
            return
        self.counters.bad_signature = g.counters.rejected
        self.counters.replayed = g.counters.replayed + g.counters.stale_new_stream

    # ------------------------------------------------------------------ send

    def send(self, msg: object, peer: Peer | None = None) -> int:
        """Pack and send to one peer, or to every valid peer; returns datagrams sent."""
        targets: Iterable[Peer] = (peer,) if peer is not None else self.peers()
        n = 0
        for p in targets:
            mav = p.mav
            stamp_outgoing(mav)
            try:
                buf = msg.pack(mav)  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001 - a field out of range must not stop the node
                self.counters.send_errors += 1
                continue
            mav.seq = (mav.seq + 1) % 256
            try:
                self._sock.sendto(buf, p.address)
            except OSError:
                self.counters.send_errors += 1
                continue
            p.sent += 1
            n += 1
        return n

    # ------------------------------------------------------------------ streams

    def set_interval(self, peer: Peer, msg_id: int, interval_s: float, now_s: float) -> None:
        """A stream's interval on one link (0: off)."""
        peer.intervals_s[msg_id] = max(0.0, interval_s)
        peer.next_due_s[msg_id] = now_s

    def due(self, peer: Peer, now_s: float) -> list[int]:
        """Message ids whose stream is due on this link now (schedules advance)."""
        out = []
        for msg_id, interval in peer.intervals_s.items():
            if interval <= 0.0:
                continue
            due = peer.next_due_s.get(msg_id, now_s)
            if now_s >= due:
                out.append(msg_id)
                due += interval
                # Behind by more than a period (e.g. the rate was just raised): restart.
                peer.next_due_s[msg_id] = due if due > now_s else now_s + interval
        return out
