"""The simulated PX4-like autopilot as a real process, driven over MAVLink 2 on loopback
with pymavlink (one reader thread per client, messages dispatched by type)."""

from __future__ import annotations

import math
import signal
import struct
import threading
import time

import pytest
from pymavlink import mavutil

from gcs.core import frames
from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.links.mavlink import decode_mode
from gcs.adapters.schemas import Truth
from vehicles_sim.autopilot.px4_params import SPECS

pytestmark = pytest.mark.timeout(90)

ml = mavutil.mavlink
SYSID = 1
PX4_POSCTL = (3, 0)
PX4_OFFBOARD = (6, 0)
PX4_AUTO_LOITER = (4, 3)
PX4_AUTO_LAND = (4, 6)


def custom(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def set_mode_params(main: int, sub: int = 0) -> tuple[float, float, float]:
    return (float(ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))


# --- one node shared by the tests that do not fly -----------------------------------


@pytest.fixture(scope="module")
def node(itest, module_spawn, tmp_path_factory):
    cfg, path = itest.write_config_in(tmp_path_factory.mktemp("cfg"))
    child = module_spawn.uav(path, "uav1")
    return cfg, itest.mavlink_port(cfg), child


def test_heartbeat_is_a_px4_quadrotor_in_position_mode(node, mav_client):
    cfg, port, _ = node
    c = mav_client(port)
    hb = c.wait("HEARTBEAT", timeout_s=5)
    assert hb is not None, "no heartbeat"
    assert hb.get_srcSystem() == SYSID and hb.get_srcComponent() == ml.MAV_COMP_ID_AUTOPILOT1
    assert hb.type == ml.MAV_TYPE_QUADROTOR and hb.autopilot == ml.MAV_AUTOPILOT_PX4
    assert hb.base_mode & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED
    # PX4 sets manual-input, stabilise and guided for POSCTL.
    assert hb.base_mode & ml.MAV_MODE_FLAG_STABILIZE_ENABLED and hb.base_mode & ml.MAV_MODE_FLAG_GUIDED_ENABLED
    assert custom(hb) == PX4_POSCTL and decode_mode(hb.autopilot, hb.type, hb.custom_mode) == "POSCTL"
    assert hb.system_status == ml.MAV_STATE_STANDBY and hb.mavlink_version == 3
    # MAVLink 2 frames (magic 0xFD).
    assert hb.get_msgbuf()[0] == 0xFD


def test_streams_at_their_rates_and_set_message_interval(node, mav_client):
    cfg, port, _ = node
    c = mav_client(port)
    assert c.wait("ATTITUDE", timeout_s=5)
    hz = {**cfg.sim.uav.telemetry_hz, "HEARTBEAT": 1.0}
    t0 = time.monotonic()
    window = 2.5
    time.sleep(window)
    for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE", "SYS_STATUS", "SYSTEM_TIME",
                 "BATTERY_STATUS", "HEARTBEAT"):
        got = len(c.since(name, t0)) / window
        assert got == pytest.approx(hz[name], rel=0.3, abs=0.5), f"{name}: {got} Hz, configured {hz[name]}"
    # No estimate (no vision yet), no home: those streams stay silent rather than lie.
    assert not c.since("LOCAL_POSITION_NED", t0) and not c.since("HOME_POSITION", t0)
    ess = c.latest("EXTENDED_SYS_STATE")
    assert ess.landed_state == ml.MAV_LANDED_STATE_ON_GROUND and ess.vtol_state == ml.MAV_VTOL_STATE_MC

    ack = c.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE, 100_000)  # 10 Hz
    assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
    time.sleep(0.2)
    t1 = time.monotonic()
    time.sleep(1.5)
    assert len(c.since("ATTITUDE", t1)) / 1.5 == pytest.approx(10.0, abs=2.0)
    ack = c.command(ml.MAV_CMD_GET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE)
    mi = c.latest("MESSAGE_INTERVAL")
    assert ack.result == ml.MAV_RESULT_ACCEPTED and mi.message_id == ml.MAVLINK_MSG_ID_ATTITUDE and mi.interval_us == 100_000
    assert c.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE, -1).result == ml.MAV_RESULT_ACCEPTED
    time.sleep(0.2)
    t2 = time.monotonic()
    time.sleep(0.4)
    assert not c.since("ATTITUDE", t2)
    assert c.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE, 0).result == ml.MAV_RESULT_ACCEPTED
    assert c.wait("ATTITUDE", timeout_s=1.0)
    # A stream the autopilot does not have: FAILED (PX4's answer).
    assert c.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100_000).result == ml.MAV_RESULT_FAILED


def test_request_message_autopilot_version(node, mav_client):
    _, port, _ = node
    c = mav_client(port)
    t0 = time.monotonic()
    ack = c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    av = c.wait("AUTOPILOT_VERSION", since=t0, timeout_s=2)
    assert av is not None
    for cap in (
        ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        ml.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        ml.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        ml.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
        ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        ml.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
    ):
        assert av.capabilities & cap, cap
    assert av.uid != 0 and av.uid & 0xFF == SYSID
    assert av.flight_sw_version >> 24 == 1 and av.flight_sw_version & 0xFF == 255  # 1.x official
    # The legacy request gives the same message.
    t1 = time.monotonic()
    assert c.command(ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == ml.MAV_RESULT_ACCEPTED
    assert c.wait("AUTOPILOT_VERSION", since=t1, timeout_s=2).uid == av.uid
    # On request: one message now, whatever its stream rate.
    t2 = time.monotonic()
    assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_BATTERY_STATUS).result == ml.MAV_RESULT_ACCEPTED
    assert c.wait("BATTERY_STATUS", since=t2, timeout_s=0.5)
    # No such message, no home yet: DENIED, as PX4.
    assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, 9999).result == ml.MAV_RESULT_DENIED
    assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_HOME_POSITION).result == ml.MAV_RESULT_DENIED


def test_unsupported_commands_and_other_targets(node, mav_client):
    _, port, _ = node
    c = mav_client(port)
    ack = c.command(ml.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack is not None and ack.result == ml.MAV_RESULT_UNSUPPORTED
    # COMMAND_INT goes through the same table.
    t0 = time.monotonic()
    c.send(c.mav.command_int_encode(SYSID, 1, ml.MAV_FRAME_GLOBAL, ml.MAV_CMD_DO_SET_SERVO, 0, 0, 1, 1500, 0, 0, 0, 0, 0))
    assert c.wait("COMMAND_ACK", lambda m: m.command == ml.MAV_CMD_DO_SET_SERVO, since=t0).result == ml.MAV_RESULT_UNSUPPORTED
    # Addressed to another system or component: ignored (PX4), no ack.
    assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target_system=7, timeout_s=0.6) is None
    assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target_component=50,
                     timeout_s=0.6) is None
    # Manual modes need sticks this vehicle does not have; unknown modes are denied.
    assert c.command(ml.MAV_CMD_DO_SET_MODE, *set_mode_params(7)).result == ml.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.command(ml.MAV_CMD_DO_SET_MODE, *set_mode_params(42)).result == ml.MAV_RESULT_DENIED


def _param_values(c, t0):
    return {m.param_id: m for m in c.since("PARAM_VALUE", t0)}


def test_parameter_protocol(node, mav_client):
    _, port, _ = node
    c = mav_client(port)
    c.wait("HEARTBEAT", timeout_s=5)
    t0 = time.monotonic()
    c.send(c.mav.param_request_list_encode(SYSID, 1))
    n = len(SPECS)
    assert c.wait("PARAM_VALUE", lambda m: len(_param_values(c, t0)) >= n, since=t0, timeout_s=5)
    got = c.since("PARAM_VALUE", t0)
    assert all(m.param_count == n for m in got)
    assert sorted(m.param_index for m in got) == list(range(n))
    values = _param_values(c, t0)
    assert set(values) == {s.name for s in SPECS}
    assert values["COM_OF_LOSS_T"].param_type == ml.MAV_PARAM_TYPE_REAL32
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    # INT32 parameters travel bytewise (PX4's PARAM_ENCODE_BYTEWISE).
    sysid = values["MAV_SYS_ID"]
    assert sysid.param_type == ml.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == SYSID

    # Read by name and by index.
    t1 = time.monotonic()
    c.send(c.mav.param_request_read_encode(SYSID, 1, b"MPC_LAND_SPEED", -1))
    m = c.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_LAND_SPEED", since=t1)
    # The config's [sim.uav] params override PX4's default (0.7): the vehicle reports it.
    assert m is not None and m.param_value == pytest.approx(0.5)
    t2 = time.monotonic()
    c.send(c.mav.param_request_read_encode(SYSID, 1, b"", m.param_index))
    assert c.wait("PARAM_VALUE", lambda x: x.param_index == m.param_index, since=t2).param_id == "MPC_LAND_SPEED"

    # Set a float and an int: echoed with the new value, the same index and count.
    t3 = time.monotonic()
    c.send(c.mav.param_set_encode(SYSID, 1, b"MPC_LAND_SPEED", 0.6, ml.MAV_PARAM_TYPE_REAL32))
    echo = c.wait("PARAM_VALUE", lambda x: x.param_id == "MPC_LAND_SPEED", since=t3)
    assert echo.param_value == pytest.approx(0.6) and echo.param_index == m.param_index and echo.param_count == n
    wire = struct.unpack("<f", struct.pack("<i", 5))[0]
    t4 = time.monotonic()
    c.send(c.mav.param_set_encode(SYSID, 1, b"COM_OBL_RC_ACT", wire, ml.MAV_PARAM_TYPE_INT32))
    echo = c.wait("PARAM_VALUE", lambda x: x.param_id == "COM_OBL_RC_ACT", since=t4)
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 5
    # A type mismatch keeps the value and answers with the parameter's real type.
    t5 = time.monotonic()
    c.send(c.mav.param_set_encode(SYSID, 1, b"COM_OBL_RC_ACT", 3.0, ml.MAV_PARAM_TYPE_REAL32))
    echo = c.wait("PARAM_VALUE", lambda x: x.param_id == "COM_OBL_RC_ACT", since=t5)
    assert echo.param_type == ml.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 5
    # Restore, so the rest of the module sees the defaults.
    c.send(c.mav.param_set_encode(SYSID, 1, b"MPC_LAND_SPEED", 0.5, ml.MAV_PARAM_TYPE_REAL32))
    c.send(c.mav.param_set_encode(SYSID, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0],
                                  ml.MAV_PARAM_TYPE_INT32))
    # Unknown names: nothing at all comes back (PX4 ignores them).
    t6 = time.monotonic()
    c.send(c.mav.param_set_encode(SYSID, 1, b"NO_SUCH_PARAM", 1.0, ml.MAV_PARAM_TYPE_REAL32))
    c.send(c.mav.param_request_read_encode(SYSID, 1, b"NO_SUCH_PARAM", -1))
    time.sleep(0.5)
    assert not [x for x in c.since("PARAM_VALUE", t6) if x.param_id == "NO_SUCH_PARAM"]


def test_empty_mission(node, mav_client):
    _, port, _ = node
    c = mav_client(port)
    c.wait("HEARTBEAT", timeout_s=5)
    for mission_type in (ml.MAV_MISSION_TYPE_MISSION, ml.MAV_MISSION_TYPE_FENCE, ml.MAV_MISSION_TYPE_RALLY):
        t0 = time.monotonic()
        c.send(c.mav.mission_request_list_encode(SYSID, 1, mission_type))
        mc = c.wait("MISSION_COUNT", lambda m, mt=mission_type: m.mission_type == mt, since=t0, timeout_s=2)
        assert mc is not None and mc.count == 0 and mc.target_system == 255 and mc.target_component == 190
    t1 = time.monotonic()
    c.send(c.mav.mission_clear_all_encode(SYSID, 1, ml.MAV_MISSION_TYPE_ALL))
    ack = c.wait("MISSION_ACK", since=t1, timeout_s=2)
    assert ack is not None and ack.type == ml.MAV_MISSION_ACCEPTED
    # Nothing to fly: AUTO.MISSION is refused.
    assert c.command(ml.MAV_CMD_DO_SET_MODE, *set_mode_params(4, 4)).result == ml.MAV_RESULT_TEMPORARILY_REJECTED


def test_timesync(node, mav_client):
    _, port, _ = node
    c = mav_client(port)
    c.wait("HEARTBEAT", timeout_s=5)
    ts1 = 123456789
    t0 = time.monotonic()
    before = time.monotonic_ns()
    c.send(c.mav.timesync_encode(0, ts1))
    m = c.wait("TIMESYNC", lambda m: m.ts1 == ts1, since=t0, timeout_s=2)
    after = time.monotonic_ns()
    assert m is not None and before <= m.tc1 <= after  # the autopilot's clock: this host's monotonic ns
    st = c.wait("SYSTEM_TIME", timeout_s=2)
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 2.0 and st.time_boot_ms > 0


def test_two_links_at_once(node, mav_client):
    _, port, _ = node
    a = mav_client(port, source_system=255, source_component=190)
    b = mav_client(port, source_system=254, source_component=191)
    assert a.wait("HEARTBEAT", timeout_s=5) and b.wait("HEARTBEAT", timeout_s=5)
    # Each gets its own ack, with itself as the target.
    ack_a = a.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    ack_b = b.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack_a.target_system == 255 and ack_b.target_system == 254
    assert ack_a.result == ack_b.result == ml.MAV_RESULT_ACCEPTED
    # Streams are per link: slowing one down leaves the other alone.
    assert a.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE, 500_000).result == 0
    time.sleep(0.2)
    t0 = time.monotonic()
    time.sleep(1.0)
    assert len(a.since("ATTITUDE", t0)) <= 4 and len(b.since("ATTITUDE", t0)) >= 35
    # A parameter set on one link is echoed on both.
    t1 = time.monotonic()
    a.send(a.mav.param_set_encode(SYSID, 1, b"MIS_TAKEOFF_ALT", 2.0, ml.MAV_PARAM_TYPE_REAL32))
    assert b.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT", since=t1).param_value == pytest.approx(2.0)
    a.send(a.mav.param_set_encode(SYSID, 1, b"MIS_TAKEOFF_ALT", 2.5, ml.MAV_PARAM_TYPE_REAL32))
    # Sequence numbers are per link (the GCS measures link loss from them): no gaps on
    # either, although the two links carry different traffic.
    for c in (a, b):
        frames_seen, gaps = c.sequence_gaps(SYSID, since=t0)
        assert frames_seen > 5 and gaps == 0
    hb_a, hb_b = a.latest("HEARTBEAT"), b.latest("HEARTBEAT")
    assert hb_a.get_srcSystem() == hb_b.get_srcSystem() == SYSID


def test_malformed_and_garbage_datagrams_are_dropped_and_counted(node, mav_client):
    _, port, child = node
    c = mav_client(port)
    before = c.wait("SYS_STATUS", timeout_s=3)
    assert before is not None
    hb = c.mav.heartbeat_encode(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(c.mav)
    bad_crc = bytearray(hb)
    bad_crc[-1] ^= 0xFF
    unknown = bytes([0xFD, 1, 0, 0, 0, 255, 190, 0xDE, 0xBC, 0x0A, 0x42, 0x00, 0x00])  # msg id 0x0ABCDE
    for data in (b"\x00garbage\xff" * 20, hb[:7], bytes(bad_crc), unknown, b"\xfd" + b"\xff" * 300, b""):
        c.send_raw(data)
    # A NaN attitude setpoint is rejected, a NaN position setpoint too.
    c.send(c.mav.set_attitude_target_encode(0, SYSID, 1, 0, [math.nan, 0, 0, 0], 0, 0, 0, 0.5))
    c.send(c.mav.set_position_target_local_ned_encode(0, SYSID, 1, ml.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                      math.nan, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0))
    # Still alive and answering, on the same link, after all that.
    time.sleep(0.3)
    ack = c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
    assert child.alive()
    after = c.wait("SYS_STATUS", since=time.monotonic(), timeout_s=3)
    assert after.errors_comm - before.errors_comm >= 4  # garbage, truncated, bad CRC, overlong
    assert after.errors_count1 - before.errors_count1 == 2  # the two NaN setpoints
    assert after.errors_count3 - before.errors_count3 >= 1  # the unknown message id
    # ... and the NaN attitude did not take the vehicle anywhere.
    assert custom(c.latest("HEARTBEAT")) == PX4_POSCTL


# --- flights, each on its own process -------------------------------------------------


class TruthWatch:
    """The UAV's true state from Zenoh (``tandem/<dep>/sim/<name>/truth``), as the mocap
    simulator and recorder see it."""

    def __init__(self, cfg, name: str = "uav1") -> None:
        self.bus = Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test")
        self.bus.__enter__()
        self.sub = self.bus.subscribe(self.bus.keys.truth(name), Truth, depth=64)
        self.last: Truth | None = None
        self._lock = threading.Lock()

    def poll(self) -> Truth | None:
        with self._lock:
            got = self.sub.drain()
            if got:
                self.last = got[-1]
            return self.last

    def close(self) -> None:
        self.bus.close()


class VisionFeeder(threading.Thread):
    """VISION_POSITION_ESTIMATE at 50 Hz from the Zenoh truth (what a mocap bridge does),
    stamped with the truth's monotonic time."""

    def __init__(self, client, truth: TruthWatch) -> None:
        super().__init__(name="vision", daemon=True)
        self.c, self.truth = client, truth
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        while not self.stop.wait(0.02):
            t = self.truth.poll()
            if t is None:
                continue
            pn = frames.enu_to_ned(t.position_m)
            roll, pitch, yaw = frames.euler_from_quat(frames.quat_enu_flu_to_ned_frd(t.quaternion_wxyz))
            self.c.send(self.c.mav.vision_position_estimate_encode(t.t_ns // 1000, *pn, roll, pitch, yaw))
            self.sent += 1


class SetpointStream(threading.Thread):
    """A setpoint message rebuilt and sent at ``hz`` until stopped (a real stop: no more
    frames leave)."""

    def __init__(self, client, build, hz: float = 20.0) -> None:
        super().__init__(name="setpoints", daemon=True)
        self.c, self.build, self.period = client, build, 1.0 / hz
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            self.c.send(self.build())
            self.stop.wait(self.period)

    def halt(self) -> float:
        self.stop.set()
        self.join(timeout=1.0)
        return time.monotonic()


def attitude_msg(c, *, roll=0.0, pitch=0.0, yaw=0.0, thrust=0.0):
    q = frames.quat_enu_flu_to_ned_frd(frames.quat_from_euler(roll, pitch, yaw))
    mask = ml.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | ml.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    return c.mav.set_attitude_target_encode(0, SYSID, 1, mask, q, 0.0, 0.0, 0.0, thrust)


def test_offboard_attitude_flight(write_config, spawn, mav_client):
    cfg, path = write_config({"sim": {"uav": {"params": {"COM_DISARM_LAND": 1.0}}}})
    truth = TruthWatch(cfg)  # the Zenoh hub first: the node connects at once
    try:
        spawn.uav(path, "uav1")
        c = mav_client(int(cfg.team.followers[0].mavlink.rsplit(":", 1)[1]))
        assert c.wait("HEARTBEAT", timeout_s=5)
        assert c.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE_TARGET, 50_000).result == 0
        # Without a setpoint stream: no OFFBOARD; without a position estimate: no arming in POSCTL.
        assert c.command(ml.MAV_CMD_DO_SET_MODE, *set_mode_params(6)).result == ml.MAV_RESULT_TEMPORARILY_REJECTED
        assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ml.MAV_RESULT_TEMPORARILY_REJECTED
        assert wait_truth(truth, 10.0), "no truth on Zenoh"
        yaw = frames.yaw_from_quat(truth.poll().quaternion_wxyz)
        sp = {"thrust": 0.0, "roll": 0.0}
        stream = SetpointStream(c, lambda: attitude_msg(c, roll=sp["roll"], yaw=yaw, thrust=sp["thrust"]), hz=50)
        stream.start()
        time.sleep(0.2)
        assert c.command(ml.MAV_CMD_DO_SET_MODE, *set_mode_params(6)).result == ml.MAV_RESULT_ACCEPTED
        assert c.wait("HEARTBEAT", lambda m: custom(m) == PX4_OFFBOARD, timeout_s=2)
        assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ml.MAV_RESULT_ACCEPTED
        # A retry (confirmation 1) is answered again and changes nothing.
        assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=1).result == ml.MAV_RESULT_ACCEPTED
        hb = c.wait("HEARTBEAT", lambda m: m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=2)
        assert hb.system_status == ml.MAV_STATE_ACTIVE
        assert len([m for m in c.since("STATUSTEXT", 0.0) if m.text.startswith("Armed")]) == 1
        # Out of range on the ground: tilt clipped to MPC_TILTMAX_AIR (45 deg), thrust to [0, 1].
        sp["roll"], sp["thrust"] = math.radians(80.0), -0.5
        t0 = time.monotonic()
        at = c.wait("ATTITUDE_TARGET", lambda m: True, since=t0 + 0.1, timeout_s=2)
        r_ned = frames.euler_from_quat(at.q)[0]
        assert math.degrees(abs(r_ned)) == pytest.approx(45.0, abs=0.5) and at.thrust == 0.0
        sp["roll"] = 0.0
        # Thrust above hover climbs.
        z0 = truth.poll().position_m[2]
        sp["thrust"] = 0.62
        time.sleep(0.8)
        tr = truth.poll()
        assert tr.position_m[2] > z0 + 0.3 and tr.velocity_mps[2] > 0.3
        ess = c.latest("EXTENDED_SYS_STATE")
        assert ess.landed_state == ml.MAV_LANDED_STATE_IN_AIR
        # A thrust loop on the true height holds it near 1 m: the attitude loop is controllable.
        hover = 0.5
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            tr = truth.poll()
            sp["thrust"] = min(1.0, max(0.0, hover + 0.15 * (1.0 - tr.position_m[2]) - 0.15 * tr.velocity_mps[2]))
            time.sleep(0.02)
        tr = truth.poll()
        assert abs(tr.position_m[2] - 1.0) < 0.2 and abs(tr.velocity_mps[2]) < 0.3
        att = c.latest("ATTITUDE")
        assert abs(att.roll) < 0.1 and abs(att.pitch) < 0.1
        # The heading asked for (ENU yaw, sent as NED/FRD) is the heading flown and reported.
        assert abs(frames.wrap_pi(frames.yaw_from_quat(tr.quaternion_wxyz) - yaw)) < 0.05
        assert abs(frames.wrap_pi(att.yaw - frames.yaw_enu_to_ned(yaw))) < 0.05
        # Below hover descends; on the ground with thrust 0 the vehicle disarms itself.
        sp["thrust"] = 0.42
        assert wait_until_truth(truth, lambda t: t.position_m[2] < 0.05, 6.0)
        sp["thrust"] = 0.0
        assert c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == ml.MAV_LANDED_STATE_ON_GROUND, timeout_s=3)
        hb = c.wait("HEARTBEAT", lambda m: not m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=4)
        assert hb is not None and hb.system_status == ml.MAV_STATE_STANDBY
        stream.halt()
    finally:
        truth.close()


def wait_truth(truth: TruthWatch, timeout_s: float) -> Truth | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        t = truth.poll()
        if t is not None:
            return t
        time.sleep(0.05)
    return None


def wait_until_truth(truth: TruthWatch, pred, timeout_s: float) -> Truth | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        t = truth.poll()
        if t is not None and pred(t):
            return t
        time.sleep(0.02)
    return None


def test_position_flight_holds_then_offboard_loss_failsafe_lands_and_disarms(write_config, spawn, mav_client):
    loss_s, act_s, disarm_s = 0.5, 1.0, 1.0
    cfg, path = write_config({"sim": {"uav": {"params": {
        "COM_OF_LOSS_T": loss_s, "COM_FAIL_ACT_T": act_s, "COM_DISARM_LAND": disarm_s}}}})
    truth = TruthWatch(cfg)
    feeder = None
    try:
        spawn.uav(path, "uav1")
        c = mav_client(int(cfg.team.followers[0].mavlink.rsplit(":", 1)[1]))
        feeder = VisionFeeder(c, truth)
        assert c.wait("HEARTBEAT", timeout_s=5)
        t_start = wait_truth(truth, 10.0)
        assert t_start is not None, "no truth on Zenoh"
        feeder.start()
        # The onboard estimate (LOCAL_POSITION_NED, NED) follows the vision it is fed.
        lp = c.wait("LOCAL_POSITION_NED", timeout_s=3)
        assert lp is not None
        ned = frames.enu_to_ned(t_start.position_m)
        assert (lp.x, lp.y, lp.z) == pytest.approx(ned, abs=0.02)
        start = t_start.position_m
        yaw_ned = frames.yaw_enu_to_ned(frames.yaw_from_quat(t_start.quaternion_wxyz))
        goal = (start[0], start[1], 1.0)
        gn = frames.enu_to_ned(goal)
        mask = 0b100111111000  # position + yaw; velocity, acceleration, yaw rate ignored
        stream = SetpointStream(c, lambda: c.mav.set_position_target_local_ned_encode(
            0, SYSID, 1, ml.MAV_FRAME_LOCAL_NED, mask, *gn, 0, 0, 0, 0, 0, 0, yaw_ned, 0), hz=20)
        stream.start()
        time.sleep(0.3)
        assert c.command(ml.MAV_CMD_DO_SET_MODE, *set_mode_params(6)).result == ml.MAV_RESULT_ACCEPTED
        assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ml.MAV_RESULT_ACCEPTED
        home = c.wait("HOME_POSITION", timeout_s=3)
        assert home is not None and (home.x, home.y) == pytest.approx(ned[:2], abs=0.03)
        assert wait_until_truth(truth, lambda t: t.position_m[2] > 0.97, 8.0), "never reached 1 m"
        time.sleep(1.0)
        # Hold: within a few cm of the goal for 2 s, in wind.
        worst = worst_yaw = 0.0
        yaw0 = frames.yaw_from_quat(t_start.quaternion_wxyz)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            tr = truth.poll()
            worst = max(worst, math.dist(tr.position_m, goal))
            worst_yaw = max(worst_yaw, abs(frames.wrap_pi(frames.yaw_from_quat(tr.quaternion_wxyz) - yaw0)))
            time.sleep(0.02)
        assert worst < 0.05, f"hold error {worst:.3f} m"
        assert worst_yaw < 0.05, f"heading error {worst_yaw:.3f} rad"
        lp = c.latest("LOCAL_POSITION_NED")
        assert (lp.x, lp.y, lp.z) == pytest.approx(frames.enu_to_ned(truth.poll().position_m), abs=0.03)

        # The setpoint stream stops for real: hold within COM_OF_LOSS_T, then land, disarm.
        t_stop = stream.halt()
        hb = c.wait("HEARTBEAT", lambda m: custom(m) == PX4_AUTO_LOITER, since=t_stop, timeout_s=loss_s + 1.5)
        assert hb is not None, "no failsafe hold"
        # HEARTBEAT is 1 Hz, so measure the switch on the STATUSTEXT that announces it.
        st = c.wait("STATUSTEXT", lambda m: "offboard" in m.text.lower(), since=t_stop, timeout_s=1)
        t_hold = next(t for t, m in c.messages["STATUSTEXT"] if m is st)
        assert loss_s - 0.1 <= t_hold - t_stop <= loss_s + 0.3
        assert hb.system_status == ml.MAV_STATE_CRITICAL
        hb = c.wait("HEARTBEAT", lambda m: custom(m) == PX4_AUTO_LAND, since=t_stop, timeout_s=act_s + 2.0)
        assert hb is not None, "no failsafe landing"
        assert c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == ml.MAV_LANDED_STATE_LANDING, since=t_stop,
                      timeout_s=2)
        on_ground = c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == ml.MAV_LANDED_STATE_ON_GROUND,
                           since=t_stop, timeout_s=6)
        assert on_ground is not None
        hb = c.wait("HEARTBEAT", lambda m: not m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, since=t_stop, timeout_s=4)
        assert hb is not None, "not disarmed after landing"
        assert truth.poll().position_m[2] == pytest.approx(0.0, abs=0.01)
        texts = [m.text for m in c.since("STATUSTEXT", t_stop)]
        assert any("landing" in t for t in texts) and any("auto-disarm" in t for t in texts), texts
    finally:
        if feeder is not None and feeder.is_alive():
            feeder.stop.set()
            feeder.join(timeout=1.0)
        truth.close()


def test_vision_loss_in_position_flight_descends_and_disarms(write_config, spawn, mav_client):
    cfg, path = write_config({"sim": {"uav": {"params": {"COM_DISARM_LAND": 0.5}}}})
    truth = TruthWatch(cfg)
    feeder = None
    try:
        spawn.uav(path, "uav1")
        c = mav_client(int(cfg.team.followers[0].mavlink.rsplit(":", 1)[1]))
        start = wait_truth(truth, 10.0)
        assert start is not None
        feeder = VisionFeeder(c, truth)
        feeder.start()
        assert c.wait("LOCAL_POSITION_NED", timeout_s=3)
        gn = frames.enu_to_ned((start.position_m[0], start.position_m[1], 0.6))
        stream = SetpointStream(c, lambda: c.mav.set_position_target_local_ned_encode(
            0, SYSID, 1, ml.MAV_FRAME_LOCAL_NED, 0b110111111000, *gn, 0, 0, 0, 0, 0, 0, 0, 0), hz=20)
        stream.start()
        time.sleep(0.2)
        assert c.command(ml.MAV_CMD_DO_SET_MODE, *set_mode_params(6)).result == ml.MAV_RESULT_ACCEPTED
        assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ml.MAV_RESULT_ACCEPTED
        assert wait_until_truth(truth, lambda t: t.position_m[2] > 0.55, 8.0)
        # The mocap goes away for real; the setpoints keep coming.
        feeder.stop.set()
        feeder.join(timeout=1.0)
        t_cut = time.monotonic()
        lost = c.wait("STATUSTEXT", lambda m: "no local position" in m.text, since=t_cut, timeout_s=2.0)
        assert lost is not None
        t_lost = next(t for t, m in c.messages["STATUSTEXT"] if m is lost)
        assert t_lost - t_cut < 0.5 + 0.3  # the 0.5 s vision timeout
        hb = c.wait("HEARTBEAT", lambda m: custom(m) == PX4_AUTO_LAND, since=t_cut, timeout_s=2.0)
        assert hb is not None and hb.system_status == ml.MAV_STATE_CRITICAL  # DESCEND shows as AUTO.LAND
        t_failsafe = next(t for t, m in c.messages["HEARTBEAT"] if m is hb)
        status = c.wait("SYS_STATUS", since=t_cut + 0.6, timeout_s=2.0)
        assert not status.onboard_control_sensors_health & ml.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        # Level, descending on the barometer at about MPC_LAND_SPEED, then down and disarmed.
        mid = wait_until_truth(truth, lambda t: t.position_m[2] < 0.35, 3.0)
        assert mid is not None and -1.2 < mid.velocity_mps[2] < -0.3
        assert wait_until_truth(truth, lambda t: t.position_m[2] < 0.005, 3.0)
        hb = c.wait("HEARTBEAT", lambda m: not m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, since=t_cut, timeout_s=4)
        assert hb is not None
        # The setpoint stream never took it back: while armed, every heartbeat since the
        # failsafe began shows AUTO.LAND, none OFFBOARD. The disarm ends the failsafe (as
        # in PX4; commander.py) and shows the user's mode again, and the stream, still
        # running 1.5 s more, neither re-arms it nor changes that. (1.5 s: heartbeats come
        # at 1 Hz, so a 1.0 s wait after the first disarmed one raced the second; a loaded
        # CI run saw only one.)
        time.sleep(1.5)
        beats = [(bool(m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED), custom(m)) for m in c.since("HEARTBEAT", t_failsafe)]
        armed = [mode for is_armed, mode in beats if is_armed]
        disarmed = [mode for is_armed, mode in beats if not is_armed]
        assert armed and set(armed) == {PX4_AUTO_LAND}, beats
        assert len(disarmed) >= 2 and set(disarmed) == {PX4_OFFBOARD}, beats
        assert beats.index((False, PX4_OFFBOARD)) == len(armed), beats  # never armed again
        stream.halt()
    finally:
        if feeder is not None and feeder.is_alive():
            feeder.stop.set()
            feeder.join(timeout=1.0)
        truth.close()


def test_signing_rejects_unsigned_and_serves_signed(write_config, spawn, mav_client):
    key = bytes(range(32))
    cfg, path = write_config({"mavlink": {"signing_key_hex": key.hex()}})
    spawn.uav(path, "uav1")
    port = int(cfg.team.followers[0].mavlink.rsplit(":", 1)[1])
    unsigned = mav_client(port, source_system=250)
    wrong = mav_client(port, source_system=251, signing_key=bytes(32))
    signed = mav_client(port, source_system=252, signing_key=key)
    hb = signed.wait("HEARTBEAT", timeout_s=5)
    assert hb is not None and hb._signed
    ack = signed.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    for c in (unsigned, wrong):
        c.send(c.mav.command_long_encode(SYSID, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0,
                                         ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    time.sleep(0.6)
    for c in (unsigned, wrong):
        assert not c.since("COMMAND_ACK", t0) and not c.since("AUTOPILOT_VERSION", t0)
        assert not c.since("HEARTBEAT", 0.0), "an unsigned/wrongly signed peer was served"
    status = signed.wait("SYS_STATUS", since=time.monotonic(), timeout_s=3)
    assert status.errors_comm >= 2  # the rejected frames are counted


def test_two_uav_processes_and_sigterm(itest, write_config, spawn, mav_client):
    f1 = itest.follower(name="uav1", sysid=1)
    f2 = itest.follower(name="uav2", sysid=2, start_m=[-2.3, 0.5])
    cfg, path = write_config({"team": {"followers": [f1, f2]}})
    procs = spawn.uavs(path, ["uav1", "uav2"])
    clients = [mav_client(itest.mavlink_port(cfg, n)) for n in ("uav1", "uav2")]
    for sysid, c in zip((1, 2), clients):
        hb = c.wait("HEARTBEAT", timeout_s=5)
        assert hb is not None and hb.get_srcSystem() == sysid
        ack = c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target_system=sysid)
        assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
        assert c.latest("AUTOPILOT_VERSION").uid & 0xFF == sysid
    # uav2's commands to uav1's port are not uav1's business.
    assert clients[0].command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target_system=2,
                              timeout_s=0.5) is None
    # SIGTERM: a clean exit 0, promptly, with the stats line.
    for p in procs:
        p.proc.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    codes, exit_s = [], []
    for p in procs:
        codes.append(p.proc.wait(timeout=5))
        exit_s.append(time.monotonic() - t0)
    assert codes == [0, 0]
    assert max(exit_s) < 2.0, exit_s  # ~0.3 s each on an idle machine
    time.sleep(0.1)
    for p in procs:
        assert any(" stats {" in line for line in p.lines), p.lines[-5:]
