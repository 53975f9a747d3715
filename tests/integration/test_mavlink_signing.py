"""MAVLink 2 signing with replay protection, over real UDP sockets on 127.0.0.1.

The attack that motivated it: a signed force-ARM captured on the network and sent again
from a new UDP source port. Signing state used to live per peer (per source address), so
the replay was a "new stream" and accepted. Now one replay guard per receiving endpoint
tracks (link id, system id, component id) across every source.

The sender side here is plain pymavlink (its own signing, not the project's), so the
tests check the project's receiver against an independent implementation.
"""

from __future__ import annotations

import os
import select
import socket
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import MavlinkLink, signing_timestamp_now
from vehicles_sim.nodes.mavlink_server import MavlinkServer

KEY = bytes(range(32))
FORCE = 21196.0


class Sender:
    """A GCS-like signer on its own UDP socket (its own source port)."""

    def __init__(self, key: bytes | None = KEY, *, sysid: int = 255, compid: int = 190, link_id: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            s = self.mav.signing
            s.secret_key = key
            s.link_id = link_id
            s.timestamp = signing_timestamp_now()
            s.sign_outgoing = True

    def frame(self, msg, *, timestamp: int | None = None) -> bytes:
        if timestamp is not None:
            self.mav.signing.timestamp = timestamp
        return bytes(msg.pack(self.mav))

    def arm_frame(self, **kw) -> bytes:
        msg = self.mav.command_long_encode(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, FORCE, 0, 0, 0, 0, 0)
        return self.frame(msg, **kw)

    def sendto(self, data: bytes, addr) -> None:
        self.sock.sendto(data, addr)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def senders():
    made: list[Sender] = []

    def make(*args, **kw) -> Sender:
        s = Sender(*args, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


@pytest.fixture
def server():
    with MavlinkServer("127.0.0.1", 0, sysid=1, compid=1, signing_key=KEY) as srv:
        yield srv


def receive(srv: MavlinkServer, timeout_s: float = 0.5) -> list:
    """What the server accepts within ``timeout_s`` (stops early once something came)."""
    out: list = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        r, _, _ = select.select([srv.fileno()], [], [], 0.02)
        if r:
            out.extend(m for _, m in srv.receive(time.monotonic()))
            if out:
                # Pick up whatever else is in flight, then stop.
                time.sleep(0.02)
                out.extend(m for _, m in srv.receive(time.monotonic()))
                return out
    return out


def arms(msgs) -> list:
    return [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM]


def test_a_captured_signed_arm_replayed_from_a_new_source_port_is_rejected(server, senders):
    gcs = senders()
    captured = gcs.arm_frame()
    gcs.sendto(captured, server.address)
    assert len(arms(receive(server))) == 1  # the genuine one
    # The attacker: same bytes, a new socket (new source port), a while later.
    time.sleep(0.3)
    attacker = senders(key=None)
    attacker.sendto(captured, server.address)
    assert arms(receive(server, 0.3)) == []
    assert server.counters.replayed == 1 and server.counters.bad_signature == 1
    # The same bytes from the original port again: still a replay.
    gcs.sendto(captured, server.address)
    assert arms(receive(server, 0.3)) == []
    assert server.counters.replayed == 2
    # The genuine sender goes on: its next frame is newer, accepted.
    gcs.sendto(gcs.arm_frame(), server.address)
    assert len(arms(receive(server))) == 1
    assert server.counters.replayed == 2 and server.counters.bad_signature == 2


def test_an_older_timestamp_on_the_same_stream_is_rejected_a_fresh_one_accepted(server, senders):
    gcs = senders()
    t = signing_timestamp_now()
    gcs.sendto(gcs.arm_frame(timestamp=t), server.address)
    assert len(arms(receive(server))) == 1
    # Signed correctly with the key, but older than what the stream already showed.
    gcs.sendto(gcs.arm_frame(timestamp=t - 1000), server.address)
    assert arms(receive(server, 0.3)) == []
    # Equal is not "strictly newer" either (pymavlink added one after the first send).
    gcs.sendto(gcs.arm_frame(timestamp=t), server.address)
    assert arms(receive(server, 0.3)) == []
    assert server.counters.replayed == 2
    gcs.sendto(gcs.arm_frame(timestamp=t + 500), server.address)
    assert len(arms(receive(server))) == 1


def test_the_stream_is_link_system_component_not_the_source_address(server, senders):
    """A second GCS with another link id (or system id) is its own stream: its older
    timestamp is fine. Per-stream means per stream, not one clock for everyone."""
    t = signing_timestamp_now()
    a = senders(link_id=0)
    b = senders(link_id=7)
    c = senders(sysid=254)
    a.sendto(a.arm_frame(timestamp=t), server.address)
    assert len(arms(receive(server))) == 1
    b.sendto(b.arm_frame(timestamp=t - 100_000), server.address)  # 1 s older, another link id
    assert len(arms(receive(server))) == 1
    c.sendto(c.arm_frame(timestamp=t - 100_000), server.address)  # another system id
    assert len(arms(receive(server))) == 1
    assert server.counters.bad_signature == 0


def test_a_new_stream_more_than_a_minute_old_is_rejected(server, senders):
    now = signing_timestamp_now()
    old = senders(link_id=3)
    old.sendto(old.arm_frame(timestamp=now - 2 * 60 * 100_000), server.address)
    assert arms(receive(server, 0.3)) == []
    assert server.counters.replayed == 1
    recent = senders(link_id=4)
    recent.sendto(recent.arm_frame(timestamp=now - 30 * 100_000), server.address)
    assert len(arms(receive(server))) == 1


def test_unsigned_and_wrong_key_are_rejected_and_counted(server, senders):
    unsigned = senders(key=None)
    wrong = senders(key=bytes(32))
    unsigned.sendto(unsigned.arm_frame(), server.address)
    wrong.sendto(wrong.arm_frame(), server.address)
    assert arms(receive(server, 0.4)) == []
    g = server.guard.counters
    assert g.unsigned == 1 and g.bad_signature == 1 and g.replayed == 0
    assert server.counters.bad_signature == 2 and server.counters.replayed == 0
    assert server.peers() == []  # neither is served telemetry


def test_a_forged_frame_with_a_future_timestamp_does_not_freeze_the_stream(server, senders):
    """pymavlink records a frame's timestamp before checking its signature; a forged
    frame far in the future would then lock the genuine stream out. Not here."""
    gcs = senders()
    forger = senders(key=bytes(32))  # same stream ids, wrong key
    forger.sendto(forger.arm_frame(timestamp=signing_timestamp_now() + 10**9), server.address)
    assert arms(receive(server, 0.3)) == []
    gcs.sendto(gcs.arm_frame(), server.address)
    assert len(arms(receive(server))) == 1


def test_gcs_link_rejects_a_replayed_autopilot_frame_from_a_new_port(senders):
    """The GCS's receive side: a signed HEARTBEAT captured from the autopilot and
    replayed from a new port is counted as a replay, never as a message."""
    ap = senders(sysid=1, compid=1)
    with MavlinkLink(
        f"udp:127.0.0.1:{ap.sock.getsockname()[1]}", target_system=1, signing_key=KEY, heartbeat_timeout_s=1.0
    ) as link:
        # The link sends its heartbeat first (udpout); learn its address from that.
        r, _, _ = select.select([ap.sock], [], [], 2.0)
        assert r, "no GCS heartbeat"
        _, link_addr = ap.sock.recvfrom(65535)
        hb = ap.mav.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_PX4, 0, 0, mav2.MAV_STATE_STANDBY)
        captured = ap.frame(hb)
        ap.sendto(captured, link_addr)
        assert link.wait_connected(1.0)
        received = link.status().counters.received
        replayer = senders(key=None)
        replayer.sendto(captured, link_addr)
        ap.sendto(captured, link_addr)
        end = time.monotonic() + 1.0
        while time.monotonic() < end and link.status().counters.replayed < 2:
            time.sleep(0.01)
        c = link.status().counters
        assert c.replayed == 2 and c.bad_signature == 2, c
        assert c.received == received  # neither replay reached the link's state
        ap.sendto(ap.frame(hb), link_addr)  # the genuine autopilot's next frame
        end = time.monotonic() + 1.0
        while time.monotonic() < end and link.status().counters.received == received:
            time.sleep(0.01)
        assert link.status().counters.received == received + 1
