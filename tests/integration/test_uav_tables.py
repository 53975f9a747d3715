"""The simulated autopilot's two MAVLink tables (vehicles_sim/nodes/uav_telemetry.py,
uav_commands.py) driven in this process: a real UavNode (its model and autopilot) behind
a real MavlinkServer on loopback, read by a pymavlink parser on a plain UDP socket.

The process tests (test_uav_node.py) fly the vehicle; these pin what they do not see:
every builder packs, and the two setpoint reports read back (through the shared codec's
decoders) as the target the autopilot is flying, with the signs and frames right."""

from __future__ import annotations

import math
import os
import select
import socket
import time

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink.dialects.v20 import ardupilotmega as ml

from gcs.adapters.links.mavlink import codec
from gcs.config import load_config
from gcs.core import frames
from gcs.core.control.position import AttitudeTarget, PositionReference
from vehicles_sim.autopilot.commander import Result
from vehicles_sim.nodes import uav_commands, uav_telemetry
from vehicles_sim.nodes.mavlink_server import MavlinkServer
from vehicles_sim.nodes.uav_node import UavNode

pytestmark = pytest.mark.timeout(30)


class _Client:
    """A ground station's end: one UDP socket and a pymavlink parser, no thread."""

    def __init__(self, server_address) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = server_address
        self.mav = ml.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def receive(self, timeout_s: float = 1.0) -> list:
        out, t_end = [], time.monotonic() + timeout_s
        while True:
            r, _, _ = select.select([self.sock], [], [], max(0.0, t_end - time.monotonic()))
            if not r:
                return out
            out.extend(self.mav.parse_buffer(self.sock.recv(65535)) or [])
            timeout_s, t_end = 0.05, time.monotonic() + 0.05  # drain what is already there

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def wired():
    """(node, server, peer, client): a node whose server has one live peer."""
    node = UavNode(load_config(), "uav1")
    with MavlinkServer("127.0.0.1", 0, sysid=node.sysid, compid=node.compid) as server:
        node.server = server
        client = _Client(server.address)
        try:
            client.send(client.mav.heartbeat_encode(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            select.select([server.fileno()], [], [], 2.0)
            got = server.receive(time.monotonic())
            assert got, "the server did not hear the client"
            yield node, server, got[0][0], client
        finally:
            client.close()
            node.trace.close()


def test_every_builder_packs_and_arrives(wired):
    node, server, peer, client = wired
    now = time.monotonic()
    sent = {}
    for msg_id in uav_telemetry.BUILDERS:
        msg = uav_telemetry.build(node, msg_id, now)
        if msg is not None:
            assert msg.get_msgId() == msg_id
            assert server.send(msg, peer) == 1, msg.get_type()
            sent[msg_id] = msg.get_type()
    received = {m.get_msgId() for m in client.receive()}
    assert set(sent) <= received and not server.counters.send_errors
    # Before any vision there is no position to tell, and no target flown yet.
    for silent in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED"):
        assert uav_telemetry.STREAMS[silent] not in sent, silent
    # Streams plus exactly the on-request messages.
    assert set(uav_telemetry.BUILDERS) - uav_telemetry.STREAM_IDS == {
        ml.MAVLINK_MSG_ID_HEARTBEAT, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION}


def test_setpoint_reports_read_back_as_the_targets_flown(wired):
    node, server, peer, client = wired
    ap, now = node.ap, time.monotonic()
    ap.attitude_target = AttitudeTarget(roll_rad=0.1, pitch_rad=-0.2, yaw_rad=2.5, thrust=0.6, yaw_rate_radps=0.3)
    ap.position_target = PositionReference(
        (1.0, 2.0, 3.0), velocity_mps=(0.5, -0.25, 0.1), accel_mps2=(0.0, 0.2, -0.3), yaw_rad=-1.0, yaw_rate_radps=-0.4)
    server.send(uav_telemetry.build(node, ml.MAVLINK_MSG_ID_ATTITUDE_TARGET, now), peer)
    server.send(uav_telemetry.build(node, ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, now), peer)
    by_type = {m.get_type(): m for m in client.receive()}

    at = by_type["ATTITUDE_TARGET"]
    assert at.type_mask == codec.AT_RATE_IGNORE[0] | codec.AT_RATE_IGNORE[1]
    assert at.body_yaw_rate == pytest.approx(-0.3)  # FRD z points down
    cmd = codec.decode_attitude_target(at)  # same field names as SET_ATTITUDE_TARGET
    want = frames.quat_from_euler(0.1, -0.2, 2.5)
    # q and -q are the same attitude.
    assert abs(sum(a * b for a, b in zip(cmd.quaternion_wxyz, want))) == pytest.approx(1.0, abs=1e-6)
    assert cmd.thrust == pytest.approx(0.6) and cmd.body_rates_flu_radps[2] == pytest.approx(0.3)

    pt = by_type["POSITION_TARGET_LOCAL_NED"]
    assert pt.coordinate_frame == ml.MAV_FRAME_LOCAL_NED and pt.type_mask == 0
    assert (pt.x, pt.y, pt.z) == pytest.approx((2.0, 1.0, -3.0))  # NED on the wire
    pc = codec.decode_position_target(pt)
    assert pc.position_m == pytest.approx((1.0, 2.0, 3.0))
    assert pc.velocity_mps == pytest.approx((0.5, -0.25, 0.1))
    assert pc.accel_mps2 == pytest.approx((0.0, 0.2, -0.3))
    assert pc.yaw_rad == pytest.approx(-1.0) and pc.yaw_rate_radps == pytest.approx(-0.4)

    # A non-finite target is not reported (the stream stays silent) rather than sent as NaN.
    ap.attitude_target = ap.attitude_target._replace(thrust=math.nan)
    assert uav_telemetry.build(node, ml.MAVLINK_MSG_ID_ATTITUDE_TARGET, now) is None


def test_command_table_dispatch_acks_and_retries(wired):
    node, _server, peer, client = wired
    enc, now = client.mav, time.monotonic()

    def command(cmd: int, *params: float, confirmation: int = 0):
        p = (list(params) + [0.0] * 7)[:7]
        msg = enc.command_long_encode(node.sysid, node.compid, cmd, confirmation, *p)
        msg.pack(enc)  # gives it the source ids the handler answers to
        uav_commands.on_command_long(node, peer, msg, now)
        return [m for m in client.receive() if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION", "MESSAGE_INTERVAL")]

    got = command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert [m.get_type() for m in got] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    assert got[1].result == Result.ACCEPTED and got[1].target_system == 255
    assert command(ml.MAV_CMD_REQUEST_MESSAGE, 99999)[-1].result == Result.DENIED
    assert command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_HEARTBEAT, 1e5)[-1].result == Result.FAILED
    assert command(ml.MAV_CMD_DO_SET_MODE, math.nan)[-1].result == Result.DENIED
    assert command(ml.MAV_CMD_DO_REPOSITION)[-1].result == Result.UNSUPPORTED
    mi = command(ml.MAV_CMD_GET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_HEARTBEAT)[0]
    assert mi.interval_us == 1_000_000
    # Arming is refused on the ground without vision; the retry gets the cached answer
    # without a second execution (the counter moves, the autopilot is not asked again).
    first = command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)[-1].result
    assert first != Result.ACCEPTED and not node.ap.armed
    events_before = len(node.ap.events)
    assert command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=1)[-1].result == first
    assert len(node.ap.events) == events_before
    # Every table entry names a real message type / command of the dialect.
    assert all(hasattr(ml, f"MAVLINK_MSG_ID_{name}") for name in uav_commands.HANDLERS)
    assert set(uav_commands.COMMANDS) <= {v for k, v in vars(ml).items() if k.startswith("MAV_CMD_")}


def test_setpoint_trace_stamps_arrival_not_handling(wired):
    """The benchmark's receipt stamp of a setpoint is when its datagram was read, not
    when its handler ran: two setpoints drained in one receive and handled 30 ms later
    carry stamps from inside the receive, in order (the UGV's stamp is likewise its
    Zenoh callback's, and the floor's receiver stamps at recv)."""
    node, server, peer, client = wired
    node.trace.enabled = True
    q = frames.quat_from_euler(0.0, 0.0, 0.0)
    for _ in range(2):
        client.send(client.mav.set_attitude_target_encode(
            0, node.sysid, node.compid, codec.AT_RATE_IGNORE[0] | codec.AT_RATE_IGNORE[1], list(q), 0.0, 0.0, 0.0, 0.5))
    select.select([server.fileno()], [], [], 2.0)
    time.sleep(0.01)  # the second datagram queued too
    before = time.monotonic_ns()
    got = server.receive(time.monotonic())
    after = time.monotonic_ns()
    assert [m.get_type() for _, m in got] == ["SET_ATTITUDE_TARGET"] * 2
    time.sleep(0.03)
    handled = time.monotonic_ns()
    for p, m in got:
        node._handle(p, m, time.monotonic())
    stamps = [pt[2] for pt in node.trace._points if pt[0] == "sp"]
    assert len(stamps) == 2 and node.counters["attitude_targets"] == 2
    assert before <= stamps[0] <= stamps[1] <= after < handled
