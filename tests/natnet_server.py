"""A minimal OptiTrack Motive NatNet server on 127.0.0.1, for tests of the optitrack path.

It speaks the packets as libmotioncapture's client (src/optitrack.cpp, IMRCLab/
libmotioncapture) sends and parses them, in the NatNet SDK's little-endian layout:

- command port (UDP): ``NAT_CONNECT`` (0) is answered with ``NAT_SERVERINFO`` (1): the
  client's ``sResponse`` struct, 284 bytes (ids, app name[256], app version[4], NatNet
  version[4], high-resolution clock frequency (8), data port (u16), multicast flag,
  multicast group[4], one byte of padding); ``NAT_REQUEST_MODELDEF`` (4) with
  ``NAT_MODELDEF`` (5): one rigid-body description per body (type 1, with the 4.1+
  byte count, name, id, parent id, pivot offset, no markers);
- data (UDP, unicast to 127.0.0.1:data_port where the client listens): ``NAT_FRAMEOFDATA``
  (7) at ``rate_hz``: frame number, no marker sets, no other markers, the rigid bodies
  (id, x, y, z, qx, qy, qz, qw, mean error, params with bit 0 = tracking valid), no
  skeletons / assets / labeled markers / force plates / devices, timecode, timestamp,
  the three high-resolution stamps, frame params, end-of-data tag. Every list carries
  the NatNet 4.1 byte count after its length.

Poses are set in Motive's own frame (Y-up by default: ``set_body(name, (x, y_up, z),
(qx, qy, qz, qw))``). ``silent=True`` makes a server that never answers the handshake.
Binds only 127.0.0.1; a context manager that joins its thread and closes its sockets.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
VERSION = (4, 1, 0, 0)
CLOCK_HZ = 10_000_000


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def server_info(data_port: int) -> bytes:
    """``NAT_SERVERINFO`` as the client's ``sResponse`` struct (natural alignment, 284 bytes)."""
    body = (b"Motive".ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes(VERSION)
            + struct.pack("<QH?4s", CLOCK_HZ, data_port, False, bytes(4)) + b"\0")
    return struct.pack("<HH", NAT_SERVERINFO, len(body)) + body


def model_def(bodies: list[tuple[int, str]]) -> bytes:
    out = [struct.pack("<i", len(bodies))]
    for rb_id, name in bodies:
        desc = name.encode() + b"\0" + struct.pack("<ii3fi", rb_id, -1, 0.0, 0.0, 0.0, 0)  # no markers
        out.append(struct.pack("<ii", 1, len(desc)) + desc)
    payload = b"".join(out)
    return struct.pack("<HH", NAT_MODELDEF, len(payload)) + payload


def frame_of_data(frame: int, bodies: list[tuple[int, tuple, tuple, bool]], t_ticks: int) -> bytes:
    """One frame: ``bodies`` as (id, (x, y, z), (qx, qy, qz, qw), tracking_valid)."""
    rbs = b"".join(struct.pack("<i3f4ffh", rb_id, *p, *q, 0.0001, 1 if valid else 0) for rb_id, p, q, valid in bodies)
    empty = struct.pack("<ii", 0, 0)  # a count and its 4.1 byte count
    payload = b"".join([
        struct.pack("<i", frame),
        empty,                                    # marker sets
        empty,                                    # other (unlabeled) markers
        struct.pack("<ii", len(bodies), len(rbs)), rbs,
        empty,                                    # skeletons
        empty,                                    # assets
        empty,                                    # labeled markers
        empty,                                    # force plates
        empty,                                    # devices
        struct.pack("<II", 0, 0),                 # timecode, subframe
        struct.pack("<d", t_ticks / CLOCK_HZ),    # timestamp
        struct.pack("<QQQ", t_ticks, t_ticks + 20_000, t_ticks + 30_000),  # mid-exposure, received, transmit
        struct.pack("<h", 0),                     # frame params
        struct.pack("<i", 0),                     # end of data
    ])
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(payload)) + payload


class NatNetServer:
    """Motive on loopback: ``command_port`` for the client's ``port_command`` option."""

    def __init__(self, *, rate_hz: float = 120.0, silent: bool = False) -> None:
        self.rate_hz = rate_hz
        self.silent = silent
        self.data_port = _free_udp_port()
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cmd.bind(("127.0.0.1", 0))
        self.command_port = self._cmd.getsockname()[1]
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._bodies: dict[str, tuple[int, tuple, tuple, bool]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.requests: list[int] = []
        self.frames_sent = 0
        self._streaming = False
        self._thread = threading.Thread(target=self._run, name="natnet-server", daemon=True)

    def set_body(self, name: str, position_m, quaternion_xyzw, *, tracking_valid: bool = True) -> None:
        with self._lock:
            rb_id = self._bodies[name][0] if name in self._bodies else len(self._bodies) + 1
            self._bodies[name] = (rb_id, tuple(position_m), tuple(quaternion_xyzw), tracking_valid)

    def __enter__(self) -> NatNetServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._cmd.close()
        self._data.close()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_frame = time.monotonic()
        t0 = time.monotonic()
        while not self._stop.is_set():
            # Wake for the next frame on time, and for commands in between.
            wait = next_frame - time.monotonic() if self._streaming else 0.05
            self._cmd.settimeout(min(max(wait, 0.0002), 0.05))
            try:
                data, addr = self._cmd.recvfrom(65536)
            except (TimeoutError, socket.timeout):
                data = None
            except OSError:
                return
            if data and len(data) >= 4:
                (msg_id,) = struct.unpack_from("<H", data)
                self.requests.append(msg_id)
                if not self.silent:
                    if msg_id == NAT_CONNECT:
                        self._cmd.sendto(server_info(self.data_port), addr)
                    elif msg_id == NAT_REQUEST_MODELDEF:
                        with self._lock:
                            defs = [(b[0], name) for name, b in self._bodies.items()]
                        self._cmd.sendto(model_def(defs), addr)
                        self._streaming = True  # a client is listening on the data port now
            now = time.monotonic()
            if self._streaming and now >= next_frame:
                next_frame += period
                if next_frame < now:
                    next_frame = now + period
                with self._lock:
                    bodies = list(self._bodies.values())
                self.frames_sent += 1
                pkt = frame_of_data(self.frames_sent, bodies, int((now - t0) * CLOCK_HZ))
                try:
                    self._data.sendto(pkt, ("127.0.0.1", self.data_port))
                except OSError:
                    pass
