"""A raw pymavlink 'vehicle' on loopback UDP for tests of what the GCS sends: the one Peer
of the MAVLink tests (heartbeat + ATTITUDE at ``hz`` from its own sequence counter,
answering whoever last sent to it), plus answers to PARAM_REQUEST_READ from ``params``
and to TIMESYNC, and a record of every message type it heard (``heard``). With
``signing_key`` it signs what it sends (link id 0, timestamps from now), as a vehicle
holding the GCS's key does (what it receives is parsed unchecked)."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mav2


class Peer:
    def __init__(self, sysid: int, *, gcs_address: tuple[str, int] | None = None, bind_port: int = 0,
                 hz: float = 50.0, autopilot: int = mav2.MAV_AUTOPILOT_PX4,
                 vehicle_type: int = mav2.MAV_TYPE_QUADROTOR, params: dict[str, float] | None = None,
                 signing_key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.settimeout(0.01)
        self.port = self.sock.getsockname()[1]
        self.mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)  # MAVLink's 10 us since 2015
        self.gcs = gcs_address
        self.period_s = 1.0 / hz
        self.autopilot = autopilot
        self.vehicle_type = vehicle_type
        self.params = dict(params or {})
        self.heard: list[str] = []
        self.params_heard: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Peer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _send(self, msg) -> None:
        if self.gcs is not None:
            self.sock.sendto(msg.pack(self.mav), self.gcs)
            self.mav.seq = (self.mav.seq + 1) % 256

    def _answer(self, m) -> None:
        t = m.get_type()
        if t == "PARAM_REQUEST_READ":
            name = m.param_id
            if name in self.params:
                names = sorted(self.params)
                self._send(self.mav.param_value_encode(name.encode(), float(self.params[name]),
                                                       mav2.MAV_PARAM_TYPE_REAL32, len(names), names.index(name)))
        elif t == "TIMESYNC" and m.tc1 == 0:
            self._send(self.mav.timesync_encode(time.monotonic_ns(), m.ts1))

    def _run(self) -> None:
        n = 0
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
                self.gcs = self.gcs or addr
                for m in self.mav.parse_buffer(data) or ():
                    self.heard.append(m.get_type())
                    if m.get_type() in ("PARAM_REQUEST_READ", "PARAM_SET"):
                        self.params_heard.append(m.param_id)
                    self._answer(m)
            except (TimeoutError, BlockingIOError):
                pass
            now = time.monotonic()
            if now >= next_s:
                next_s += self.period_s
                if n % 10 == 0:
                    self._send(self.mav.heartbeat_encode(self.vehicle_type, self.autopilot, 0, 0, 3))
                self._send(self.mav.attitude_encode(int(now * 1e3) & 0xFFFFFFFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                n += 1
