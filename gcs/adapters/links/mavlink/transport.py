"""The byte side of one MAVLink 2 link: the URL, the pymavlink connection, the one
reader thread, the parser and signing.

The reader thread is the only consumer of incoming bytes (pymavlink's ``recv_match``
throws away messages of other types, so nothing else may read). It parses everything
and hands each message to ``on_message``; between reads it calls ``on_tick`` (the
owner's timers: heartbeat, command retries), which returns when it wants to run next.

All sends share one lock: pymavlink's sender (sequence number, signing timestamp) is
not thread-safe. No lock is held across a blocking call.

With ``tlog_path`` every frame received and sent is also appended to a telemetry log
(:class:`Tlog`), the format QGroundControl, MAVProxy and MAVExplorer open.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import hashlib
import logging
import math
import pathlib
import select
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.mavlink.signing import (
    ReplayGuard,
    enable_signing,
    new_parser,
    reset_parser,
    stamp_outgoing,
)
from gcs.adapters.links.url import MavlinkUrl, parse_mavlink_url

log = logging.getLogger("tandem.mavlink")

try:  # pymavlink's own choice of CRC (a dependency of pymavlink 2.4.50)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pymavlink falls back the same way
    _mcrf4xx = None

_V2_HEADER = struct.Struct("<BBBBBBBHB")
_V2_CRC = struct.Struct("<H")
_V2_LINK_TS = struct.Struct("<BQ")


def frame_v2(mav: Any, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """One MAVLink 2 frame of ``payload`` from ``mav`` (a pymavlink ``MAVLink``), byte for
    byte what ``mav.send`` of the message would write: pymavlink's
    ``MAVLink_message._pack`` and ``sign_packet`` (trailing zeros of the payload cut,
    CRC-16/MCRF4XX with the message's CRC extra, a signature of the link id, the
    signing timestamp, then that timestamp advanced) and ``MAVLink.send``'s sequence and
    counters. Built with fewer objects, for the setpoint's hot path (tests check the
    bytes against pymavlink's, signed and unsigned)."""
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    signing = mav.signing
    signed = signing.sign_outgoing
    body = _V2_HEADER.pack(0xFD, n, 1 if signed else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                           msg_id & 0xFFFF, msg_id >> 16) + payload[:n]
    if _mcrf4xx is not None:
        crc = _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(body[1:], 0xFFFF))
    else:  # pragma: no cover
        x = mavlink2.x25crc(body[1:])
        x.accumulate(bytes((crc_extra,)))
        crc = x.crc
    frame = body + _V2_CRC.pack(crc)
    if signed:
        frame += _V2_LINK_TS.pack(signing.link_id, signing.timestamp)[:7]
        frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
        signing.timestamp += 1
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(frame)
    return frame


SELECT_S = 0.02
"""Longest the reader waits for bytes: bounds close() latency and timer jitter."""
_WARN_EVERY_S = 5.0


class RateLimitedLog:
    """log.warning at most every few seconds per key (a flood of bad frames must not
    flood the log)."""

    def __init__(self, every_s: float = _WARN_EVERY_S) -> None:
        self.every_s = every_s
        self._last: dict[str, float] = {}

    def warn(self, key: str, fmt: str, *args: object, exc_info: bool = False) -> bool:
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < self.every_s:
            return False
        self._last[key] = now
        log.warning(fmt, *args, exc_info=exc_info)
        return True


class Tlog:
    """A MAVLink telemetry log (``.tlog``): each frame's bytes as on the wire (signature
    included), prefixed by the 8-byte big-endian UNIX time in microseconds, the format
    pymavlink's ``mavlogfile`` reads. Written from the reader thread and the senders
    (one lock), flushed at least every ``flush_every_s`` so a SIGKILL loses at most that.
    """

    def __init__(self, path: str | pathlib.Path, *, flush_every_s: float = 0.5) -> None:
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab")
        self._lock = threading.Lock()
        self._flush_every_ns = int(flush_every_s * 1e9)
        self._next_flush_ns = time.monotonic_ns() + self._flush_every_ns
        self.frames = 0

    def write(self, frame: bytes | None) -> None:
        if not frame:
            return
        stamp = struct.pack(">Q", time.time_ns() // 1000)
        with self._lock:
            if self._f.closed:
                return
            self._f.write(stamp + bytes(frame))
            self.frames += 1
            now = time.monotonic_ns()
            if now >= self._next_flush_ns:
                self._next_flush_ns = now + self._flush_every_ns
                self._f.flush()

    def tick(self, now_ns: int) -> None:
        """Flush what waits when no frame came for a while (the reader calls it)."""
        if now_ns < self._next_flush_ns:
            return
        with self._lock:
            if not self._f.closed:
                self._next_flush_ns = now_ns + self._flush_every_ns
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.close()


class Transport:
    """One pymavlink connection with its reader thread; ``open``/``close`` or ``with``.

    ``on_message(msg, rx_ns)`` runs on the reader thread for every parsed frame,
    BAD_DATA included; ``on_truncated()`` when a UDP datagram ended in a partial frame;
    ``on_tick(now_ns) -> next_ns`` before every wait. ``tlog_path``: also log every
    frame received and sent there (:class:`Tlog`).
    """

    def __init__(
        self,
        url: str | MavlinkUrl,
        *,
        source_system: int,
        source_component: int,
        signing_key: bytes | None,
        name: str,
        on_message: Callable[[Any, int], None],
        on_tick: Callable[[int], int],
        on_truncated: Callable[[], None],
        warn: RateLimitedLog,
        tlog_path: str | pathlib.Path | None = None,
    ) -> None:
        self.url = url if isinstance(url, MavlinkUrl) else parse_mavlink_url(url)
        self.name = name
        self.source_system = source_system
        self.source_component = source_component
        self.guard = ReplayGuard(signing_key) if signing_key is not None else None
        """Replay protection of what this link receives (None: unsigned link)."""
        self._on_message = on_message
        self._on_tick = on_tick
        self._on_truncated = on_truncated
        self._warn = warn
        self._conn: Any = None
        self._datagrams = False
        # The encoder exists from the start so that a send before open() is a refused
        # send, not an AttributeError; open() gives it the connection.
        self.tx = new_parser(source_system, source_component)
        self._rx: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self.last_tx_seq = 0
        """The MAVLink seq of the newest frame sent (for tracing)."""
        self.sent = 0
        self.tlog_path = pathlib.Path(tlog_path) if tlog_path is not None else None
        self._tlog: Tlog | None = None
        self.rx_source: tuple[str, int] | None = None
        """A listening UDP link (udpin): the address of the datagram being handed to
        ``on_message`` (None on other transports)."""
        self.peer: tuple[str, int] | None = None
        """A listening UDP link sends only here once set (:meth:`lock_peer`)."""

    @property
    def listening(self) -> bool:
        """A UDP link that listens (udpin): pymavlink would answer every sender."""
        return bool(getattr(self._conn, "udp_server", False))

    def lock_peer(self, addr: tuple[str, int]) -> None:
        """From now on a listening UDP link sends only to ``addr`` (pymavlink's server
        mode sends to every address that ever sent it a datagram). Datagrams from other
        addresses are still handed on, with ``rx_source`` saying whose. Called again, it
        moves the lock (the owner decides when: a vehicle that changed address)."""
        with self._send_lock:
            self.peer = addr
            if self.listening:
                self._conn.clients = {addr}
                self._conn.clients_last_alive = {addr: time.time()}

    @property
    def running(self) -> bool:
        return self._thread is not None

    def open(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"link {self.name} is already open")
        device, baud = self.url.pymavlink_device()
        conn = mavutil.mavlink_connection(
            device, baud=baud or 115200, source_system=self.source_system, source_component=self.source_component
        )
        try:
            # Our own MAVLink 2 sender and parser, whatever dialect mavutil loaded; the
            # connection object is only the transport.
            tx = new_parser(self.source_system, self.source_component, conn)
            rx = new_parser(self.source_system, self.source_component)
            if self.guard is not None:
                enable_signing(tx, self.guard, link_id=0, sign_outgoing=True)
                enable_signing(rx, self.guard, link_id=0, sign_outgoing=False)
            self._conn, self.tx, self._rx = conn, tx, rx
            self._datagrams = isinstance(conn, mavutil.mavudp)
            if self.tlog_path is not None:
                self._tlog = Tlog(self.tlog_path)
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"mavlink-{self.name}", daemon=True)
            self._thread.start()
        except BaseException:
            self._thread = None
            self._conn = None
            conn.close()
            if self._tlog is not None:
                self._tlog.close()
            raise

    def close(self) -> None:
        """Stop and join the reader thread, then close the connection (idempotent)."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout=2.0)
        if thread.is_alive():
            log.error("link %s: reader thread did not stop within 2 s", self.name)
        with self._send_lock:
            try:
                self._conn.close()
            except OSError:
                pass
            if self._tlog is not None:
                self._tlog.close()

    @property
    def closed(self) -> bool:
        """True once the connection was closed (or never opened)."""
        port = getattr(self._conn, "port", None)
        if port is not None:
            return port.fileno() == -1
        return self._thread is None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The local (host, port) of a UDP/TCP link, for diagnostics."""
        port = getattr(self._conn, "port", None)
        try:
            return port.getsockname() if port is not None else None
        except (OSError, AttributeError):
            return None

    # --- sending -------------------------------------------------------------------------

    def send(self, msg: Any) -> int:
        """Pack (sign) and send one message; monotonic_ns after it left, 0 when closed."""
        return self._send_locked(msg, None)[0]

    def send_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> tuple[int, int]:
        """:meth:`send` of a message given as its packed payload (:func:`frame_v2`): the
        same bytes on the wire and in the tlog, without a message object. Returns
        (monotonic_ns after it left, 0 when closed; the frame's seq)."""
        return self._send_locked(None, (msg_id, crc_extra, payload))

    def _send_locked(self, msg: Any, packed: tuple[int, int, bytes] | None) -> tuple[int, int]:
        with self._send_lock:
            tx = self.tx
            if self._thread is None:
                return 0, 0
            stamp_outgoing(tx)
            seq = tx.seq  # the frame's: pymavlink (and frame_v2) advance it past it
            if packed is None:
                tx.send(msg)
                frame = msg.get_msgbuf()  # the bytes just sent, signature included
            else:
                frame = frame_v2(tx, *packed)
                tx.file.write(frame)
            if self._tlog is not None:
                self._tlog.write(frame)
            self.last_tx_seq = seq
            self.sent += 1
            return time.monotonic_ns(), seq

    # --- the reader thread ---------------------------------------------------------------

    def _run(self) -> None:
        conn = self._conn
        fd = getattr(conn, "fd", None)
        stream = isinstance(conn, mavutil.mavtcp)
        eof = False
        while not self._stop.is_set():
            try:
                now_ns = time.monotonic_ns()
                next_ns = self._on_tick(now_ns)
                if self._tlog is not None:
                    self._tlog.tick(now_ns)
                wait_s = min(SELECT_S, max(0.0, (next_ns - time.monotonic_ns()) * 1e-9))
                if fd is None or eof:
                    self._stop.wait(wait_s)
                    continue
                readable, _, _ = select.select([fd], [], [], wait_s)
                if readable and not self._drain() and stream:
                    eof = True
                    log.warning("link %s: TCP connection closed by the autopilot", self.name)
            except Exception:  # noqa: BLE001 - the reader must survive anything a peer sends
                self._warn.warn("reader", "link %s: reader error", self.name, exc_info=True)
                self._stop.wait(SELECT_S)

    def _recv_from(self, conn: Any) -> bytes:
        """mavudp.recv for a listening link, keeping the sender's address
        (``rx_source``), and adding it to the send list only until :meth:`lock_peer`."""
        try:
            data, addr = conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return b""
        self.rx_source = addr
        if self.peer is None and addr not in conn.clients:
            with self._send_lock:  # mavudp.write iterates the clients under this lock
                if self.peer is None:
                    conn.clients.add(addr)
        if addr in conn.clients:
            conn.clients_last_alive[addr] = time.time()
        return data

    def _drain(self) -> bool:
        """Read what is there; returns False when a readable transport gave no bytes."""
        conn, rx = self._conn, self._rx
        got = False
        for _ in range(256):
            try:
                data = self._recv_from(conn) if self._datagrams and conn.udp_server else conn.recv(4096)
            except OSError as exc:
                self._warn.warn("recv", "link %s: receive error: %s", self.name, exc)
                return got
            if not data:
                return got
            got = True
            now = time.monotonic_ns()
            tlog = self._tlog
            for m in rx.parse_buffer(data) or ():
                if tlog is not None and m.get_type() != "BAD_DATA":
                    tlog.write(m.get_msgbuf())
                self._on_message(m, now)
            if self._datagrams and reset_parser(rx):
                self._on_truncated()
        return got
