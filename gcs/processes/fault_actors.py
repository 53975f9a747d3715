"""The faults ``tandem run --inject`` causes, each a real actor on the real network: a
UDP relay between the GCS and a UAV that can go silent, a passive MAVLink peer of each
autopilot (a second ground station reading HEARTBEAT), a faulty mocap publishing with
the mocap role's credentials, a stranger's Zenoh session forging drive commands, a
stranger's unsigned MAVLink force-disarm. :mod:`gcs.processes.inject` arms, fires and
scores them.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink import

import math
import select  # noqa: E402
import socket  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from typing import TYPE_CHECKING, Any  # noqa: E402

from gcs.config import Config, config_from_dict, config_to_dict  # noqa: E402

if TYPE_CHECKING:
    from gcs.processes.inject import FaultSpec

FLOOD_HZ = 1000.0
FLOOD_S = 2.0
FORGE_HZ = 50.0
FORGE_S = 3.0
DISARM_COUNT = 10
DISARM_S = 1.0
MAV_STATE_CRITICAL = 5
MAV_MODE_FLAG_SAFETY_ARMED = 128
# The observer's MAVLink identity: a second ground station (sysid 250: not the GCS's
# 255, so its signing stream is its own), component MAV_COMP_ID_MISSIONPLANNER + 1.
_OBSERVER_SYSID = 250
_OBSERVER_COMPID = 191
_OBSERVER_LINK_ID = 77


def _udp_addr(url: str) -> tuple[str, int]:
    from gcs.adapters.links.url import parse_mavlink_url

    u = parse_mavlink_url(url)
    return u.host, u.port


class UdpRelay:
    """A UDP relay between the GCS and one UAV: the GCS's follower URL points at
    :attr:`port`; everything is forwarded both ways until :meth:`silence` discards
    everything, both ways, for a while (a radio link that drops out)."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", 0))
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind(("127.0.0.1", 0))
        self.port = self._front.getsockname()[1]
        self._gcs: tuple[str, int] | None = None
        self._silent_until = -math.inf
        self.forwarded = 0
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-relay", daemon=True)
        self._thread.start()

    def silence(self, seconds: float) -> None:
        self._silent_until = time.monotonic() + seconds

    def _run(self) -> None:
        socks = [self._front, self._back]
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select(socks, [], [], 0.1)
            except (OSError, ValueError):
                return
            for s in readable:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self._front:
                    self._gcs = addr
                    dest = self.target
                else:
                    dest = self._gcs
                if dest is None:
                    continue
                if time.monotonic() < self._silent_until:
                    self.dropped += 1
                    continue
                try:
                    (self._back if s is self._front else self._front).sendto(data, dest)
                    self.forwarded += 1
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._front.close()
        self._back.close()


class _SocketFile:
    """What pymavlink's ``MAVLink.send`` writes to: one UDP destination."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        self._sock, self._addr = sock, addr

    def write(self, buf: bytes) -> None:
        try:
            self._sock.sendto(buf, self._addr)
        except OSError:
            pass


class HeartbeatObserver:
    """A passive second ground station of one autopilot: it only sends its own
    HEARTBEAT (1 Hz, signed with the run's key if any, so the autopilot serves it) and
    records each HEARTBEAT it receives as (time, armed, system_status, custom_mode)."""

    def __init__(self, url: str, sysid: int, key: bytes | None) -> None:
        from gcs.adapters.links.mavlink.signing import ReplayGuard, enable_signing, new_parser

        self.sysid = sysid
        self._addr = _udp_addr(url)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._mav = new_parser(_OBSERVER_SYSID, _OBSERVER_COMPID, _SocketFile(self._sock, self._addr))
        if key is not None:
            enable_signing(self._mav, ReplayGuard(key), link_id=_OBSERVER_LINK_ID)
        self.beats: list[tuple[float, bool, int, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"fault-observer-{sysid}", daemon=True)
        self._thread.start()

    def _send_heartbeat(self) -> None:
        from gcs.adapters.links.mavlink.signing import stamp_outgoing

        m = self._mav
        stamp_outgoing(m)
        # MAV_TYPE_GCS (6), MAV_AUTOPILOT_INVALID (8): what QGroundControl sends.
        m.send(m.heartbeat_encode(6, 8, 0, 0, 0))

    def _run(self) -> None:
        from gcs.adapters.links.mavlink.signing import reset_parser

        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self._send_heartbeat()
            try:
                readable, _, _ = select.select([self._sock], [], [], 0.1)
            except (OSError, ValueError):
                return
            if not readable:
                continue
            try:
                data, _ = self._sock.recvfrom(65535)
            except OSError:
                continue
            try:
                msgs = self._mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a bad datagram must not end the observer
                msgs = []
            reset_parser(self._mav)
            t = time.monotonic()
            for msg in msgs:
                if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.sysid:
                    self.beats.append((t, bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
                                       int(msg.system_status), int(msg.custom_mode)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()


def force_disarm_unsigned(url: str, sysid: int, *, count: int = DISARM_COUNT, over_s: float = DISARM_S) -> dict:
    """A stranger's force-disarm: COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (400),
    param1 = 0, param2 = 21196 (force), unsigned, from a fresh UDP socket; returns how
    many were sent and how many COMMAND_ACKs came back (a signed autopilot sends none)."""
    from gcs.adapters.links.mavlink.signing import new_parser, reset_parser

    addr = _udp_addr(url)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    acks = 0
    try:
        sock.bind(("127.0.0.1", 0))
        mav = new_parser(255, 190, _SocketFile(sock, addr))  # pretending to be the GCS
        end = time.monotonic()
        for i in range(count):
            mav.send(mav.command_long_encode(sysid, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0))
            end += over_s / count
            while (left := end - time.monotonic()) > 0:
                r, _, _ = select.select([sock], [], [], left)
                if not r:
                    break
                data, _ = sock.recvfrom(65535)
                try:
                    acks += sum(1 for m in (mav.parse_buffer(data) or []) if m.get_type() == "COMMAND_ACK")
                except Exception:  # noqa: BLE001
                    pass
                reset_parser(mav)
    finally:
        sock.close()
    return {"sent": count, "acks": acks}


# --------------------------------------------------------------------------- Zenoh parts


def stranger_settings(cfg: Config):
    """Zenoh settings of someone who is not part of the run: the run's endpoints with
    :func:`~gcs.adapters.bus.zenoh_settings`, but from a config without the run's
    credentials (``[zenoh.security] mode = "none"``), so with security on it cannot
    even connect."""
    from gcs.adapters.bus import ZenohSettings, zenoh_settings

    d = config_to_dict(cfg)
    sec = d["zenoh"].get("security")
    if isinstance(sec, dict):
        sec.update(mode="none", credentials_dir="", dictionary_file="")
        sec["access_control"] = False
    try:
        return zenoh_settings(config_from_dict(d, source="<stranger>"), role="viewer")
    except Exception:  # noqa: BLE001 - a combination the config refuses: a bare session
        zc = cfg.zenoh
        return ZenohSettings(mode=zc.mode, listen=(), connect=tuple(zc.connect), multicast_scouting=False)


class _Flood(threading.Thread):
    """A thread with its own Zenoh session, opened ahead of the fault; :meth:`go` starts it."""

    def __init__(self, name: str) -> None:
        super().__init__(name=name, daemon=True)
        self._go = threading.Event()
        self.stop = threading.Event()
        self.result: dict[str, Any] = {}
        self.ready = threading.Event()

    def go(self) -> None:
        self._go.set()

    def wait_go(self) -> bool:
        while not self._go.wait(0.05):
            if self.stop.is_set():
                return False
        return not self.stop.is_set()


class FaultyMocap(_Flood):
    """A faulty mocap on BODY's pose key with the mocap role's settings: 1 kHz for 2 s,
    stamped now (``jump``: the body's true position offset by METRES along x) or now +
    SECONDS (``stamp``: the true position), with seq increasing past the real mocap's."""

    def __init__(self, cfg: Config, fault: FaultSpec) -> None:
        super().__init__(f"fault-{fault.kind}")
        self.cfg, self.fault = cfg, fault

    def run(self) -> None:
        from gcs.adapters.bus import Bus, zenoh_settings
        from gcs.adapters.schemas import MocapPose, Truth

        cfg, f = self.cfg, self.fault
        sent = 0
        try:
            with Bus(zenoh_settings(cfg, role="mocap"), deployment=cfg.deployment.name, node="mocap-faulty") as bus:
                truth = bus.subscribe(bus.keys.truth(f.target), Truth, depth=8)
                real = bus.subscribe(bus.keys.mocap_pose(f.target), MocapPose, depth=8)
                pub = bus.publisher(bus.keys.mocap_pose(f.target), MocapPose, express=True)
                self.ready.set()
                last_truth = None
                seq = 0
                while not self._go.is_set() and not self.stop.is_set():
                    last_truth = truth.latest() or last_truth
                    got = real.latest()
                    seq = max(seq, got.seq) if got else seq
                    time.sleep(0.02)
                if self.stop.is_set():
                    return
                period = 1.0 / FLOOD_HZ
                t_next = time.monotonic()
                t_end = t_next + FLOOD_S
                while time.monotonic() < t_end and not self.stop.is_set():
                    last_truth = truth.latest() or last_truth
                    if last_truth is not None:
                        p = list(last_truth.position_m)
                        now_ns = time.monotonic_ns()
                        if f.kind == "jump":
                            p[0] += f.value or 0.0
                            t_ns = now_ns
                        else:
                            t_ns = max(0, now_ns + int((f.value or 0.0) * 1e9))
                        seq += 1
                        pub.put(MocapPose(t_ns=t_ns, seq=seq, body=f.target, position_m=tuple(p),
                                          quaternion_wxyz=last_truth.quaternion_wxyz, tracking_valid=True))
                        sent += 1
                    t_next += period
                    delay = t_next - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
        except Exception as exc:  # noqa: BLE001 - recorded in faults.json, the run goes on
            self.result["error"] = repr(exc)
        finally:
            self.result["sent"] = sent
            self.ready.set()


class ForgedDrive(_Flood):
    """A stranger (no run credentials) publishing for 3 s: ``what = "drive"``, DriveCmds
    at 50 Hz (speed 0.5 m/s, stamps 1 h in the future, seq 2^62 upward); ``"mocap"``,
    the UGV's pose 2 m off its truth at 120 Hz, stamped now (it would move the UAV's
    formation reference)."""

    def __init__(self, cfg: Config, *, what: str = "drive") -> None:
        super().__init__("fault-forge")
        self.cfg = cfg
        self.what = what
        self.ready.set()  # the stranger connects when the fault starts: that is the attack

    def run(self) -> None:
        import zenoh

        from gcs.adapters.schemas import DriveCmd, Keys, MocapPose, encode

        cfg = self.cfg
        if not self.wait_go():
            return
        self.result.update(connected=False, sent=0)
        try:
            session = zenoh.open(stranger_settings(cfg).to_zenoh())
        except Exception as exc:  # noqa: BLE001 - refused outright: the pass case with security
            self.result["open_error"] = repr(exc)
            return
        keys = Keys(cfg.deployment.name)
        with session:
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                if list(session.info.peers_zid()) or list(session.info.routers_zid()):
                    self.result["connected"] = True
                    break
                time.sleep(0.02)
            if self.what == "mocap":
                key, schema, hz = keys.mocap_pose(cfg.ugv.name), MocapPose, 120.0
            else:
                key, schema, hz = keys.drive(cfg.ugv.name), DriveCmd, FORGE_HZ
            pub = session.declare_publisher(key, priority=zenoh.Priority.REAL_TIME, express=True)
            enc = zenoh.Encoding(schema.encoding())
            t_end = time.monotonic() + FORGE_S
            seq = 2**62
            x0, y0 = cfg.ugv.start_m
            while time.monotonic() < t_end and not self.stop.is_set():
                now = time.monotonic_ns()
                if self.what == "mocap":
                    msg = MocapPose(t_ns=now, seq=seq - 2**62 + 10**6, body=cfg.ugv.name,
                                    position_m=(x0 + 2.0, y0 + 2.0, 0.15), quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
                                    tracking_valid=True)
                else:
                    msg = DriveCmd(t_ns=now + 3600 * 10**9, seq=seq, speed_mps=0.5, steer_rad=0.0, valid_for_ms=500)
                pub.put(encode(msg), encoding=enc)
                seq += 1
                self.result["sent"] += 1
                time.sleep(1.0 / hz)
            pub.undeclare()


class StrangerDisarm(_Flood):
    def __init__(self, url: str, sysid: int) -> None:
        super().__init__("fault-disarm")
        self.url, self.sysid = url, sysid
        self.ready.set()

    def run(self) -> None:
        if self.wait_go():
            try:
                self.result.update(force_disarm_unsigned(self.url, self.sysid))
            except OSError as exc:
                self.result["error"] = repr(exc)


# --------------------------------------------------------------------------- the injector
