"""MavlinkLink against a real MAVLink 2 peer over UDP on 127.0.0.1.

The peer (``FakeAutopilot``) is a minimal PX4-like autopilot in a thread, built on
pymavlink directly: heartbeat with a configurable autopilot flavour and custom mode,
EXTENDED_SYS_STATE, LOCAL_POSITION_NED, ATTITUDE; it acks COMMAND_LONG with a
configurable result, delay, IN_PROGRESS first, or dropping the first N attempts; it
answers PARAM_SET / PARAM_REQUEST_READ; and it records every message it receives, so
the tests decode what the link put on the wire independently of ``gcs.core.frames``.
"""

from __future__ import annotations

import math
import os
import select
import struct
import threading
import time
from dataclasses import dataclass

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import MavlinkLink
from gcs.core.control.position import AttitudeTarget, PositionReference
from gcs.core.station import Request

KEY = bytes(range(32))


def px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


PX4_LOITER = px4_mode(4, 3)
PX4_OFFBOARD = px4_mode(6)
PX4_AUTO_LAND = px4_mode(4, 6)


def euler_of_wire_quaternion(q: list[float]) -> tuple[float, float, float]:
    """ZYX roll, pitch, yaw of a MAVLink (w, x, y, z) quaternion, written out here so
    the test does not lean on gcs.core.frames."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def signing_now() -> int:
    return int((time.time() - 1420070400) * 100_000)


@dataclass
class Ack:
    result: int | None = mav2.MAV_RESULT_ACCEPTED
    """None: never answer."""
    delay_s: float = 0.0
    drop_first: int = 0
    in_progress_first: bool = False


class FakeAutopilot:
    """A PX4-like MAVLink 2 peer listening on an ephemeral UDP port of 127.0.0.1."""

    def __init__(
        self,
        *,
        sysid: int = 1,
        compid: int = 1,
        autopilot: int = mav2.MAV_AUTOPILOT_PX4,
        vehicle_type: int = mav2.MAV_TYPE_QUADROTOR,
        custom_mode: int = PX4_LOITER,
        armed: bool = False,
        landed_state: int | None = mav2.MAV_LANDED_STATE_ON_GROUND,
        heartbeat_hz: float = 20.0,
        telemetry_hz: float = 20.0,
        signing_key: bytes | None = None,
        seq_skip: int = 0,
    ) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=sysid, source_component=compid)
        self.port = self.conn.port.getsockname()[1]
        self.tx = mav2.MAVLink(self.conn, srcSystem=sysid, srcComponent=compid)
        self.rx = mav2.MAVLink(None)
        self.rx.robust_parsing = True
        if signing_key is not None:
            for m in (self.tx, self.rx):
                m.signing.secret_key = signing_key
                m.signing.timestamp = signing_now()
            self.tx.signing.sign_outgoing = True
        self.autopilot = autopilot
        self.vehicle_type = vehicle_type
        self.custom_mode = custom_mode
        self.armed = armed
        self.landed_state = landed_state
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.seq_skip = seq_skip
        self.position_ned = (1.0, 2.0, -3.0)
        self.velocity_ned = (0.1, 0.2, -0.3)
        self.attitude_ned = (0.1, -0.2, 0.3)
        self.acks: dict[int, Ack] = {}
        self.params: dict[str, float] = {"COM_OF_LOSS_T": 1.0, "MPC_THR_HOVER": 0.5}
        self.param_types: dict[str, int] = {}
        self.frozen_params: set[str] = set()
        self.received: list = []
        self.bad: list = []
        self.command_count: dict[int, int] = {}
        self._scheduled: list[tuple[float, object]] = []
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-autopilot", daemon=True)

    @property
    def url(self) -> str:
        return f"udp:127.0.0.1:{self.port}"

    def __enter__(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(2.0)
            self.conn.close()

    # --- sending ---

    def send(self, msg, *, as_system: int | None = None, mavlink1: bool = False) -> None:
        with self._send_lock:
            saved = self.tx.srcSystem
            if as_system is not None:
                self.tx.srcSystem = as_system
            try:
                self.tx.send(msg, force_mavlink1=mavlink1)
            finally:
                self.tx.srcSystem = saved
            self.tx.seq = (self.tx.seq + self.seq_skip) % 256

    def heartbeat_msg(self, *, autopilot: int | None = None, custom_mode: int | None = None, armed: bool | None = None):
        armed = self.armed if armed is None else armed
        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return self.tx.heartbeat_encode(
            self.vehicle_type,
            self.autopilot if autopilot is None else autopilot,
            base,
            self.custom_mode if custom_mode is None else custom_mode,
            mav2.MAV_STATE_ACTIVE if armed else mav2.MAV_STATE_STANDBY,
        )

    def _telemetry(self) -> None:
        t_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        if self.landed_state is not None:
            self.send(self.tx.extended_sys_state_encode(mav2.MAV_VTOL_STATE_UNDEFINED, self.landed_state))
        x, y, z = self.position_ned
        vx, vy, vz = self.velocity_ned
        self.send(self.tx.local_position_ned_encode(t_ms, x, y, z, vx, vy, vz))
        r, p, yw = self.attitude_ned
        self.send(self.tx.attitude_encode(t_ms, r, p, yw, 0.01, 0.02, 0.03))
        self.send(self.tx.sys_status_encode(0, 0, 0, 500, 15800, 120, 76, 0, 0, 0, 0, 0, 0))

    # --- receiving ---

    def messages(self, mtype: str) -> list:
        with self._lock:
            return [m for m in self.received if m.get_type() == mtype]

    def wait_for(self, mtype: str, n: int = 1, timeout_s: float = 2.0) -> list:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            got = self.messages(mtype)
            if len(got) >= n:
                return got
            time.sleep(0.005)
        return self.messages(mtype)

    def _handle(self, m) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            self.bad.append(m)
            return
        with self._lock:
            self.received.append(m)
        now = time.monotonic()
        if mtype == "COMMAND_LONG":
            n = self.command_count.get(m.command, 0) + 1
            self.command_count[m.command] = n
            ack = self.acks.get(m.command, Ack())
            if n <= ack.drop_first or ack.result is None:
                return
            tgt = (m.get_srcSystem(), m.get_srcComponent())
            if ack.in_progress_first:
                self.send(self.tx.command_ack_encode(m.command, mav2.MAV_RESULT_IN_PROGRESS, 10, 0, *tgt))
            if ack.result == mav2.MAV_RESULT_ACCEPTED:
                self._apply(m)
            final = self.tx.command_ack_encode(m.command, ack.result, 100, 0, *tgt)
            with self._lock:
                self._scheduled.append((now + ack.delay_s, final))
        elif mtype == "PARAM_SET":
            if m.param_id not in self.frozen_params:
                self.params[m.param_id] = m.param_value
                self.param_types[m.param_id] = m.param_type
            self._param_value(m.param_id)
        elif mtype == "PARAM_REQUEST_READ":
            if m.param_id in self.params:
                self._param_value(m.param_id)

    def _param_value(self, name: str) -> None:
        names = sorted(self.params)
        self.send(
            self.tx.param_value_encode(
                name.encode(),
                self.params[name],
                self.param_types.get(name, mav2.MAV_PARAM_TYPE_REAL32),
                len(names),
                names.index(name),
            )
        )

    def _apply(self, m) -> None:
        """The effect of an accepted command, PX4-style."""
        if m.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1.0
        elif m.command == mav2.MAV_CMD_DO_SET_MODE:
            if self.autopilot == mav2.MAV_AUTOPILOT_PX4:
                self.custom_mode = px4_mode(int(m.param2), int(m.param3))
            else:
                self.custom_mode = int(m.param2)
        elif m.command == mav2.MAV_CMD_NAV_LAND:
            self.custom_mode = PX4_AUTO_LAND

    def _run(self) -> None:
        next_hb = next_tel = time.monotonic()
        fd = self.conn.port.fileno()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self.send(self.heartbeat_msg())
                next_hb += self.heartbeat_period_s
            if now >= next_tel:
                self._telemetry()
                next_tel += self.telemetry_period_s
            with self._lock:
                due = [msg for t, msg in self._scheduled if t <= now]
                self._scheduled = [(t, msg) for t, msg in self._scheduled if t > now]
            for msg in due:
                self.send(msg)
            r, _, _ = select.select([fd], [], [], 0.005)
            if r:
                while True:
                    data = self.conn.recv()
                    if not data:
                        break
                    for m in self.rx.parse_buffer(data) or []:
                        self._handle(m)


# --- fixtures -----------------------------------------------------------------------


@pytest.fixture(autouse=True)
def no_leaked_threads():
    before = set(threading.enumerate())
    yield
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra:
            return
        time.sleep(0.01)
    pytest.fail(f"threads outlived the test: {[t.name for t in extra]}")


def make_link(peer: FakeAutopilot, **kw) -> MavlinkLink:
    opts = dict(target_system=1, heartbeat_timeout_s=0.5, command_timeout_s=0.1, command_retries=2, name="uav1")
    opts.update(kw)
    return MavlinkLink(peer.url, **opts)


def wait_until(pred, timeout_s: float = 2.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return bool(pred())


# --- connection -----------------------------------------------------------------------


def test_connects_and_times_out_when_the_peer_stops():
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        s = link.status()
        assert s.connected and s.autopilot == "px4" and s.heartbeat_age_s < 0.2
        # The GCS heartbeat: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, from 255/190.
        hb = peer.wait_for("HEARTBEAT")[0]
        assert hb.type == mav2.MAV_TYPE_GCS and hb.autopilot == mav2.MAV_AUTOPILOT_INVALID
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (255, 190)
        assert hb.get_msgbuf()[0] == mav2.PROTOCOL_MARKER_V2
        # Telemetry in ENU.
        assert wait_until(lambda: link.status().position_enu_m is not None)
        s = link.status()
        assert s.position_enu_m == pytest.approx((2.0, 1.0, 3.0))
        assert s.velocity_enu_mps == pytest.approx((0.2, 0.1, 0.3))
        assert s.battery_voltage_v == pytest.approx(15.8) and s.battery_remaining == pytest.approx(0.76)
        assert s.link_quality > 0.95
        peer.stop()
        t0 = time.monotonic()
        assert wait_until(lambda: not link.status().connected, 2.0)
        lost_after = time.monotonic() - t0
        assert lost_after < 0.5 + 0.15, lost_after
        assert not link.uav_status().connected
        assert link.status().link_quality == 0.0


def test_gcs_heartbeat_is_1_hz():
    peer = FakeAutopilot()
    with peer, make_link(peer):
        time.sleep(2.3)
        n = len(peer.messages("HEARTBEAT"))
    assert n in (2, 3), n


def test_close_is_prompt_when_the_peer_is_gone():
    peer = FakeAutopilot()
    with peer:
        link = make_link(peer).open()
        assert link.wait_connected(2.0)
    # peer gone (its socket closed): our sends get ECONNREFUSED, reads nothing.
    time.sleep(0.2)
    pending = link.arm()
    t0 = time.monotonic()
    link.close()
    assert time.monotonic() - t0 < 0.5
    assert pending.done and pending.error in ("closed", "timeout")
    assert link._transport.closed  # socket closed
    assert link.arm().error == "closed"
    assert not link.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, 0.5))
    link.close()  # idempotent
    never_opened = MavlinkLink("udp:127.0.0.1:9", target_system=1)
    assert not never_opened.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, 0.5))
    assert never_opened.arm().error == "closed"


def test_reader_thread_stops_when_the_body_raises():
    peer = FakeAutopilot()
    with peer, pytest.raises(RuntimeError, match="boom"), make_link(peer):
        raise RuntimeError("boom")
    assert not [t for t in threading.enumerate() if t.name.startswith("mavlink-")]


def test_url_forms():
    with pytest.raises(ValueError):
        MavlinkLink("udp:127.0.0.1", target_system=1)
    with pytest.raises(ValueError):
        MavlinkLink("carrier-pigeon:x:1", target_system=1)
    with pytest.raises(ValueError):
        MavlinkLink("serial:/dev/ttyACM0", target_system=1)
    MavlinkLink("serial:/dev/ttyACM0:921600", target_system=1)  # constructs; opens nothing
    MavlinkLink("tcp:127.0.0.1:5760", target_system=1)


def test_udpin_link_listens_for_the_autopilot():
    """udpin: the autopilot sends first; our replies go to where it sent from."""
    link = MavlinkLink("udpin:127.0.0.1:0", target_system=1, heartbeat_timeout_s=0.5, name="uav1")
    with link:
        port = link.local_address[1]
        ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        try:
            tx = mav2.MAVLink(ap, srcSystem=1, srcComponent=1)
            rx = mav2.MAVLink(None)
            got = []
            end = time.monotonic() + 3.0
            while time.monotonic() < end and not got:
                tx.heartbeat_send(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_PX4, 1, PX4_OFFBOARD, 3)
                time.sleep(0.05)
                data = ap.recv()
                got = [m for m in (rx.parse_buffer(data) or []) if m.get_type() == "HEARTBEAT"] if data else []
            assert link.status().connected and link.status().mode == "OFFBOARD"
            assert got, "no GCS heartbeat came back"
        finally:
            ap.close()


def test_from_config():
    from gcs.config import load_config

    cfg = load_config()
    link = MavlinkLink.from_config(cfg.team.followers[0], cfg.mavlink)
    assert link.name == "uav1" and link.target_system == 1 and link.source_system == 255
    assert link._transport.url.pymavlink_device() == ("udpout:127.0.0.1:14580", 0)


# --- modes ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("custom_mode", "mode", "offboard"),
    [
        (PX4_OFFBOARD, "OFFBOARD", True),
        (PX4_AUTO_LAND, "AUTO_LAND", False),
        (px4_mode(4, 2), "AUTO_TAKEOFF", False),
        (px4_mode(4, 3), "AUTO_LOITER", False),
        (px4_mode(4, 5), "AUTO_RTL", False),
        (px4_mode(3), "POSCTL", False),
        (px4_mode(2), "ALTCTL", False),
        (px4_mode(1), "MANUAL", False),
        (px4_mode(7), "STABILIZED", False),
    ],
)
def test_px4_mode_decoding(custom_mode, mode, offboard):
    peer = FakeAutopilot(custom_mode=custom_mode, armed=True, landed_state=mav2.MAV_LANDED_STATE_IN_AIR)
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        assert wait_until(lambda: link.status().landed_state is not None)
        s = link.status()
        assert (s.mode, s.offboard, s.armed, s.landed) == (mode, offboard, True, False)
        assert link.uav_status() == type(link.uav_status())(connected=True, armed=True, offboard=offboard, landed=False)


@pytest.mark.parametrize(
    ("custom_mode", "mode", "offboard"),
    [(4, "GUIDED", True), (20, "GUIDED_NOGPS", True), (9, "LAND", False), (0, "STABILIZE", False), (5, "LOITER", False)],
)
def test_ardupilot_mode_decoding(custom_mode, mode, offboard):
    peer = FakeAutopilot(autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=custom_mode, landed_state=None)
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        s = link.status()
        assert (s.autopilot, s.mode, s.offboard) == ("ardupilot", mode, offboard)
        # No EXTENDED_SYS_STATE: landed falls back to "disarmed".
        assert s.landed_state is None and s.landed and not s.armed


def test_set_mode_offboard_px4_and_ardupilot():
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        h = link.set_mode_offboard()
        assert h.wait(1.0) and h.ok, h
        cmd = peer.messages("COMMAND_LONG")[-1]
        assert (cmd.command, cmd.param1, cmd.param2, cmd.param3) == (mav2.MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0)
        assert wait_until(lambda: link.status().offboard)
        assert link.status().mode == "OFFBOARD"
        h = link.land()
        assert h.wait(1.0) and h.ok
        assert wait_until(lambda: link.status().mode == "AUTO_LAND")
    peer = FakeAutopilot(autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=0)
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        assert link.set_mode_offboard().wait(1.0)
        assert peer.messages("COMMAND_LONG")[-1].param2 == 4.0
        assert wait_until(lambda: link.status().mode == "GUIDED" and link.status().offboard)
        assert link.set_mode_offboard(nogps=True).wait(1.0)
        assert peer.messages("COMMAND_LONG")[-1].param2 == 20.0


def test_set_mode_needs_a_heartbeat():
    peer = FakeAutopilot()
    with peer:
        link = MavlinkLink(peer.url, target_system=9)  # peer is sysid 1: never heard
        with link:
            h = link.set_mode_offboard()
            assert h.done and not h.ok and "heartbeat" in h.error


# --- commands ---------------------------------------------------------------------------


def test_arm_is_acked_and_station_requests_map():
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        h = link.arm()
        assert h.wait(1.0)
        assert h.ok and h.result == mav2.MAV_RESULT_ACCEPTED and h.attempts == 1
        cmd = peer.messages("COMMAND_LONG")[-1]
        assert (cmd.command, cmd.param1, cmd.confirmation) == (mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0)
        assert (cmd.target_system, cmd.target_component) == (1, 1)
        assert wait_until(lambda: link.status().armed)
        print(f"\ncommand round trip on loopback: {h.round_trip_s * 1e3:.2f} ms")
        assert h.round_trip_s < 0.05
        # The station's requests.
        assert link.execute(Request("uav1", "disarm")).wait(1.0)
        assert peer.messages("COMMAND_LONG")[-1].param1 == 0.0
        assert peer.messages("COMMAND_LONG")[-1].param2 == 0.0
        assert link.execute(Request("uav1", "offboard")).wait(1.0)
        assert peer.messages("COMMAND_LONG")[-1].command == mav2.MAV_CMD_DO_SET_MODE
        assert link.execute(Request("uav1", "arm")).wait(1.0)
        assert link.execute(Request("uav2", "arm")).error.startswith("request for")
        assert link.execute(Request("uav1", "dance")).error.startswith("unknown action")
        assert link.disarm(force=True).wait(1.0)
        assert peer.messages("COMMAND_LONG")[-1].param2 == 21196.0


def test_dropped_first_attempt_is_retried_with_confirmation_incremented():
    peer = FakeAutopilot()
    peer.acks[mav2.MAV_CMD_COMPONENT_ARM_DISARM] = Ack(drop_first=1)
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        h = link.arm()
        assert h.wait(1.0) and h.ok, h
        assert h.attempts == 2
        confs = [m.confirmation for m in peer.messages("COMMAND_LONG")]
        assert confs == [0, 1]
        assert 0.1 <= h.round_trip_s < 0.2


def test_no_ack_times_out_after_retries_without_blocking_the_caller():
    peer = FakeAutopilot()
    peer.acks[mav2.MAV_CMD_COMPONENT_ARM_DISARM] = Ack(result=None)
    with peer, make_link(peer, command_timeout_s=0.1, command_retries=2) as link:
        assert link.wait_connected(2.0)
        t0 = time.perf_counter()
        h = link.command_long(mav2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        call_s = time.perf_counter() - t0
        assert call_s < 0.005, call_s
        assert not h.done
        assert h.wait(1.0)
        assert h.error == "timeout" and h.result is None and h.attempts == 3
        assert 0.28 <= h.round_trip_s < 0.45, h.round_trip_s
        confs = [m.confirmation for m in peer.messages("COMMAND_LONG")]
        assert confs == [0, 1, 2]
        # Nothing is sent after the timeout.
        time.sleep(0.25)
        assert len(peer.messages("COMMAND_LONG")) == 3


def test_in_progress_ack_extends_the_wait_and_denied_is_reported():
    peer = FakeAutopilot()
    peer.acks[mav2.MAV_CMD_NAV_TAKEOFF] = Ack(in_progress_first=True, delay_s=0.5)
    peer.acks[mav2.MAV_CMD_COMPONENT_ARM_DISARM] = Ack(result=mav2.MAV_RESULT_DENIED)
    with peer, make_link(peer, command_timeout_s=0.1, command_retries=1) as link:
        assert link.wait_connected(2.0)
        h = link.takeoff(1.0)
        assert h.wait(2.0) and h.ok, h
        assert h.attempts == 1 and h.progress == 10 and h.round_trip_s >= 0.45
        assert len(peer.messages("COMMAND_LONG")) == 1
        h = link.arm()
        assert h.wait(1.0)
        assert h.result == mav2.MAV_RESULT_DENIED and h.error == "denied" and not h.ok


def test_message_interval_request_message_and_params():
    peer = FakeAutopilot()
    peer.frozen_params.add("MPC_THR_HOVER")
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        assert link.set_message_interval(mav2.MAVLINK_MSG_ID_ATTITUDE, 50.0).wait(1.0)
        cmd = peer.messages("COMMAND_LONG")[-1]
        assert (cmd.command, cmd.param1, cmd.param2) == (mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 20000.0)
        link.set_message_interval(mav2.MAVLINK_MSG_ID_ATTITUDE, 0).wait(1.0)
        assert peer.messages("COMMAND_LONG")[-1].param2 == -1.0
        assert link.request_message(mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION).wait(1.0)
        assert peer.messages("COMMAND_LONG")[-1].command == mav2.MAV_CMD_REQUEST_MESSAGE
        h = link.get_param("COM_OF_LOSS_T")
        assert h.wait(1.0) and h.ok and h.value == pytest.approx(1.0)
        h = link.set_param("COM_OF_LOSS_T", 0.3)
        assert h.wait(1.0) and h.ok and h.value == pytest.approx(0.3)
        assert peer.params["COM_OF_LOSS_T"] == pytest.approx(0.3)
        h = link.set_param("MPC_THR_HOVER", 0.6)
        assert h.wait(1.0) and h.error == "rejected" and h.value == pytest.approx(0.5)
        h = link.get_param("NO_SUCH_PARAM")
        assert h.wait(1.0) and h.error == "timeout"
        # Integers go out INT32, byte-wise in the float as PX4 wants, and come back as int.
        h = link.set_param("SYS_AUTOSTART", 4001)
        assert h.wait(1.0) and h.ok and h.value == 4001 and isinstance(h.value, int)
        sent = peer.messages("PARAM_SET")[-1]
        assert sent.param_type == mav2.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", sent.param_value))[0] == 4001


# --- setpoints --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw"),
    [
        (0.0, 0.0, 0.0),  # facing east: NED yaw +90 deg
        (0.0, 0.0, math.pi / 2),  # facing north: NED yaw 0
        (0.0, 0.0, -math.pi / 2),  # facing south: NED yaw 180 deg
        (0.0, 0.0, math.pi),  # facing west: NED yaw -90 deg
        (0.2, 0.0, 0.0),  # right wing down: NED roll +0.2
        (0.0, 0.3, 0.0),  # FLU pitch +0.3 is nose down: NED pitch -0.3
        (0.1, -0.2, 1.0),
        (-0.25, 0.15, -2.5),
    ],
)
def test_attitude_target_conversion(roll, pitch, yaw):
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        assert link.send_attitude_target(AttitudeTarget(roll, pitch, yaw, thrust=0.55, yaw_rate_radps=0.4))
        m = peer.wait_for("SET_ATTITUDE_TARGET")[0]
    r, p, y = euler_of_wire_quaternion(m.q)
    assert r == pytest.approx(roll, abs=1e-6)
    assert p == pytest.approx(-pitch, abs=1e-6)
    assert wrap(y - (math.pi / 2 - yaw)) == pytest.approx(0.0, abs=1e-6)
    assert m.thrust == pytest.approx(0.55)
    assert m.body_yaw_rate == pytest.approx(-0.4)  # CCW seen from above is negative about FRD z (down)
    assert m.type_mask == 0b11  # body roll and pitch rates ignored
    assert (m.target_system, m.target_component) == (1, 1)


def test_attitude_target_packed_by_hand_and_by_pymavlink_reach_the_peer_alike(monkeypatch):
    # codec.AT_PAYLOAD_PACKED False stands for a pymavlink whose SET_ATTITUDE_TARGET has
    # another layout: the link then sends through pymavlink's own pack.
    from gcs.adapters.links.mavlink import codec

    got = {}
    for packed in (True, False):
        monkeypatch.setattr(codec, "AT_PAYLOAD_PACKED", packed)
        peer = FakeAutopilot()
        with peer, make_link(peer) as link:
            assert link.wait_connected(2.0)
            assert link.send_attitude_target(AttitudeTarget(0.1, -0.2, 0.3, thrust=0.55, yaw_rate_radps=0.4))
            m = peer.wait_for("SET_ATTITUDE_TARGET")[0]
            assert link.last_setpoint_seq == m.get_seq()  # the bench's trace matches by it
            got[packed] = (tuple(m.q), m.thrust, m.body_yaw_rate, m.type_mask, m.target_system, m.target_component)
    assert got[True] == got[False]


def test_attitude_target_physical_meaning():
    """A nose-down (forward-accelerating) FLU pitch tilts the FRD body x axis below the
    horizon, east-facing: check with the rotation matrix of the wire quaternion."""
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        link.send_attitude_target(AttitudeTarget(0.0, 0.3, 0.0, thrust=0.5))
        w, x, y, z = peer.wait_for("SET_ATTITUDE_TARGET")[0].q
    # Body x (forward) in NED: first column of R(q).
    fwd = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    assert fwd[0] == pytest.approx(0.0, abs=1e-6)  # no north component
    assert fwd[1] == pytest.approx(math.cos(0.3))  # east
    assert fwd[2] == pytest.approx(math.sin(0.3))  # down: nose below the horizon


def test_position_target_conversion():
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        ref = PositionReference((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.01, 0.02, 0.03), yaw_rad=0.0, yaw_rate_radps=0.5)
        assert link.send_position_target(ref)
        assert link.send_position_target(PositionReference((1.0, 2.0, 3.0), None, None, yaw_rad=math.pi / 2))  # type: ignore[arg-type]
        full, partial = peer.wait_for("SET_POSITION_TARGET_LOCAL_NED", 2)[:2]
    assert full.coordinate_frame == mav2.MAV_FRAME_LOCAL_NED
    assert (full.x, full.y, full.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (full.vx, full.vy, full.vz) == pytest.approx((0.2, 0.1, -0.3))
    assert (full.afx, full.afy, full.afz) == pytest.approx((0.02, 0.01, -0.03))
    assert full.yaw == pytest.approx(math.pi / 2) and full.yaw_rate == pytest.approx(-0.5)
    assert full.type_mask == 0
    assert partial.type_mask == 0x038 | 0x1C0  # velocity and acceleration ignored
    assert partial.yaw == pytest.approx(0.0)


def test_vision_pose_and_odometry_conversion():
    from gcs.core.frames import quat_from_euler  # the caller's side: an ENU/FLU pose

    peer = FakeAutopilot()
    q_enu = quat_from_euler(0.1, 0.05, 0.3)
    t_ns = 123_456_789_012
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        assert link.send_vision_pose(t_ns, (1.0, 2.0, 3.0), q_enu)
        assert link.send_odometry(t_ns, (1.0, 2.0, 3.0), q_enu, (0.0, 1.0, 0.0), (0.0, 0.0, 0.2))
        v = peer.wait_for("VISION_POSITION_ESTIMATE")[0]
        o = peer.wait_for("ODOMETRY")[0]
        assert link.last_vision_ns > 0
    assert v.usec == t_ns // 1000
    assert (v.x, v.y, v.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (v.roll, v.pitch, wrap(v.yaw)) == pytest.approx((0.1, -0.05, math.pi / 2 - 0.3), abs=1e-6)
    assert math.isnan(v.covariance[0])  # "unknown": the autopilot's own noise parameters
    assert o.time_usec == t_ns // 1000 and o.frame_id == mav2.MAV_FRAME_LOCAL_FRD
    assert o.child_frame_id == mav2.MAV_FRAME_BODY_FRD
    assert (o.x, o.y, o.z) == pytest.approx((2.0, 1.0, -3.0))
    r, p, y = euler_of_wire_quaternion(o.q)
    assert (r, p, wrap(y)) == pytest.approx((0.1, -0.05, math.pi / 2 - 0.3), abs=1e-6)
    # 1 m/s north in ENU = 1 m/s north in NED; in FRD body axes of a vehicle heading 0.3 rad
    # left of east (NED yaw 1.27 rad), mostly to its left, i.e. negative y (right).
    speed = math.sqrt(o.vx**2 + o.vy**2 + o.vz**2)
    assert speed == pytest.approx(1.0)
    assert o.vy < -0.9
    assert o.yawspeed == pytest.approx(-0.2)


def test_non_finite_setpoints_are_not_sent():
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        assert not link.send_attitude_target(AttitudeTarget(math.nan, 0.0, 0.0, 0.5))
        assert not link.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, math.inf))
        assert not link.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, 1.2))
        assert not link.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, 0.5, yaw_rate_radps=-math.inf))
        assert not link.send_position_target(PositionReference((0.0, math.nan, 1.0)))
        assert not link.send_position_target(PositionReference((0.0, 0.0, 1.0), yaw_rad=math.inf))
        assert not link.send_vision_pose(1, (0.0, 0.0, math.nan), (1.0, 0.0, 0.0, 0.0))
        assert not link.send_vision_pose(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
        assert not link.send_odometry(1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0))
        assert link.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, 0.5))  # a good one goes
        peer.wait_for("SET_ATTITUDE_TARGET")
        time.sleep(0.1)
        c = link.status().counters
    assert c.setpoints_rejected == 9 and c.setpoints_sent == 1
    assert len(peer.messages("SET_ATTITUDE_TARGET")) == 1
    assert not peer.messages("SET_POSITION_TARGET_LOCAL_NED")
    assert not peer.messages("VISION_POSITION_ESTIMATE") and not peer.messages("ODOMETRY")


def test_setpoint_cost_and_timing_record():
    peer = FakeAutopilot()
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        sp = AttitudeTarget(0.05, -0.02, 1.0, 0.5, 0.1)
        n = 2000
        t0 = time.perf_counter()
        for _ in range(n):
            link.send_attitude_target(sp)
        att_us = (time.perf_counter() - t0) / n * 1e6
        ref = PositionReference((1.0, 2.0, 1.0), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, 0.0)
        t0 = time.perf_counter()
        for _ in range(n):
            link.send_position_target(ref)
        pos_us = (time.perf_counter() - t0) / n * 1e6
        q = (0.99, 0.0, 0.0, 0.14)
        t0 = time.perf_counter()
        for i in range(n):
            link.send_vision_pose(i * 1000, (1.0, 2.0, 1.0), q)
        vis_us = (time.perf_counter() - t0) / n * 1e6
        before = time.monotonic_ns()
        link.send_attitude_target(sp)
        assert before <= link.last_setpoint_ns <= time.monotonic_ns()
        t0 = time.perf_counter()
        for _ in range(n):
            link.status()
        status_us = (time.perf_counter() - t0) / n * 1e6
    print(
        f"\nsend_attitude_target {att_us:.1f} us, send_position_target {pos_us:.1f} us, "
        f"send_vision_pose {vis_us:.1f} us, status() {status_us:.1f} us"
    )
    assert att_us < 500 and pos_us < 500 and vis_us < 500


# --- who may talk to us -----------------------------------------------------------------


def test_other_systems_mavlink1_and_garbage_are_ignored():
    peer = FakeAutopilot(custom_mode=PX4_LOITER)
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        for _ in range(20):
            # A second vehicle (sysid 7) that is armed in OFFBOARD, and a MAVLink 1 twin.
            peer.send(peer.heartbeat_msg(custom_mode=PX4_OFFBOARD, armed=True), as_system=7)
            peer.send(peer.heartbeat_msg(custom_mode=PX4_OFFBOARD, armed=True), mavlink1=True)
            peer.conn.write(b"\xfd\x09garbage-not-mavlink\x00\x01")
            peer.send(peer.tx.command_ack_encode(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 190), as_system=7)
            time.sleep(0.01)
        time.sleep(0.1)
        s = link.status()
    assert s.mode == "AUTO_LOITER" and not s.armed and not s.offboard
    assert s.counters.other_system >= 40  # heartbeats and acks of sysid 7
    assert s.counters.mavlink1 >= 20
    assert s.counters.malformed >= 20  # one per garbage datagram, none spilling into the next


def test_peer_of_another_sysid_never_connects():
    peer = FakeAutopilot(sysid=2)
    with peer, make_link(peer, target_system=1) as link:
        time.sleep(0.5)
        s = link.status()
    assert not s.connected and s.counters.received == 0 and s.counters.other_system > 5


def test_signing_same_key_accepted_and_outgoing_signed():
    peer = FakeAutopilot(signing_key=KEY)
    with peer, make_link(peer, signing_key=KEY) as link:
        assert link.wait_connected(2.0)
        assert link.arm().wait(1.0)
        link.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, 0.5))
        peer.wait_for("SET_ATTITUDE_TARGET")
        s = link.status()
    assert s.connected and s.counters.bad_signature == 0
    assert peer.received and all(m.get_signed() for m in peer.received)
    assert not peer.bad  # the peer verified every signature


def test_signing_rejects_unsigned_and_wrong_key():
    for peer_key in (None, bytes(32)):
        peer = FakeAutopilot(signing_key=peer_key)
        with peer, make_link(peer, signing_key=KEY) as link:
            time.sleep(0.5)
            s = link.status()
        assert not s.connected and s.counters.received == 0
        assert s.counters.bad_signature > 5, (peer_key, s.counters)


# --- link quality ---------------------------------------------------------------------


def test_link_quality_drops_when_sequence_numbers_are_skipped():
    peer = FakeAutopilot(seq_skip=1)  # every other sequence number missing: half lost
    with peer, make_link(peer) as link:
        assert link.wait_connected(2.0)
        time.sleep(1.0)
        s = link.status()
    assert s.link_quality == pytest.approx(0.5, abs=0.05)
    assert s.counters.lost > 50


# --- the simulated autopilot, for real -------------------------------------------------------


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_against_the_simulated_autopilot(write_config, spawn, signed):
    """Drive ``python -m vehicles_sim uav`` (fixtures of tests/integration/conftest.py)
    with the link: connect, telemetry, parameters, OFFBOARD + arm under a 100 Hz attitude
    stream (thrust low: it stays on the ground), disarm."""
    overrides = {"mavlink": {"signing_key_hex": KEY.hex()}} if signed else None
    cfg, path = write_config(overrides)
    spawn.uav(path, "uav1")
    link = MavlinkLink.from_config(cfg.team.followers[0], cfg.mavlink)
    with link:
        assert link.wait_connected(10.0), "no heartbeat from the simulated autopilot"
        assert wait_until(lambda: link.status().landed_state is not None and link.status().quaternion_wxyz, 5.0)
        s = link.status()
        assert s.autopilot == "px4" and not s.armed and s.landed and not s.offboard, s
        assert s.landed_state == mav2.MAV_LANDED_STATE_ON_GROUND
        assert abs(s.rpy_rad[0]) < 0.05 and abs(s.rpy_rad[1]) < 0.05  # standing level
        assert s.position_enu_m is None  # as PX4: no local position before vision arrives
        # Vision in (a mocap pose where the vehicle stands, with its own attitude): the
        # estimate it reports back in LOCAL_POSITION_NED must be where we said, in ENU.
        start = cfg.team.followers[0].start_m
        pose = ((start[0], start[1], 0.05), s.quaternion_wxyz)
        def near(p: tuple[float, float, float] | None) -> bool:
            return p is not None and max(abs(a - b) for a, b in zip(p, pose[0])) < 0.05

        for _ in range(150):
            assert link.send_vision_pose(time.monotonic_ns(), *pose)
            time.sleep(0.02)
            if near(link.status().position_enu_m) and link.message_age_s("LOCAL_POSITION_NED") < 0.1:
                break
        assert link.status().position_enu_m == pytest.approx(pose[0], abs=0.05), link.status()
        h = link.get_param("COM_OF_LOSS_T")
        assert h.wait(3.0) and h.ok and h.value == pytest.approx(cfg.sim.uav.params["COM_OF_LOSS_T"]), h
        assert link.set_message_interval(mav2.MAVLINK_MSG_ID_ATTITUDE, 20.0).wait(3.0)

        stop = threading.Event()

        def stream() -> None:
            while not stop.is_set():
                link.send_attitude_target(AttitudeTarget(0.0, 0.0, 0.0, 0.1))
                stop.wait(0.01)

        streamer = threading.Thread(target=stream, name="setpoint-stream")
        streamer.start()
        try:
            time.sleep(0.5)  # PX4 wants a setpoint stream before OFFBOARD
            h = link.execute(Request("uav1", "offboard"))
            assert h.wait(3.0) and h.ok, (h, link.message("STATUSTEXT"))
            assert wait_until(lambda: link.status().offboard, 3.0), link.status().mode
            assert link.status().mode == "OFFBOARD"
            h = link.execute(Request("uav1", "arm"))
            assert h.wait(3.0) and h.ok, (h, link.message("STATUSTEXT"))
            assert wait_until(lambda: link.status().armed, 3.0)
            assert link.uav_status().armed and link.uav_status().offboard
            print(f"\nsimulated autopilot: arm round trip {h.round_trip_s * 1e3:.2f} ms")
            h = link.execute(Request("uav1", "disarm"))
            assert h.wait(3.0) and h.ok, (h, link.message("STATUSTEXT"))
            assert wait_until(lambda: not link.status().armed, 3.0)
        finally:
            stop.set()
            streamer.join()
        s = link.status()
    c = s.counters
    assert c.bad_signature == 0 and c.malformed == 0 and c.mavlink1 == 0 and c.other_system == 0, c
    assert s.link_quality > 0.95 and c.setpoints_rejected == 0 and c.setpoints_sent > 100
