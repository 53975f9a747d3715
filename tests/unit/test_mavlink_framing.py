"""The setpoint's hand-built MAVLink 2 frame (transport.frame_v2 of
codec.attitude_target_payload) against pymavlink's own ``MAVLink.send`` of the same
message: the same bytes, signed and unsigned, across the sequence's wrap, with the
sender's state (seq, signing timestamp, counters) left the same; and what pymavlink's
parser makes of them."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.mavlink.codec import CodecError
from gcs.adapters.links.mavlink.transport import frame_v2
from gcs.core.control.position import AttitudeTarget

KEY = bytes(range(32))
IDS = {"target_system": 3, "target_component": 1}  # distinct: a swap would show


class Capture:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def sender(*, signed: bool, link_id: int = 0, seq: int = 0) -> mav2.MAVLink:
    m = mav2.MAVLink(Capture(), srcSystem=255, srcComponent=190)
    m.seq = seq
    if signed:
        m.signing.secret_key = KEY
        m.signing.link_id = link_id
        m.signing.timestamp = 123_456_789
        m.signing.sign_outgoing = True
    return m


def state(m: mav2.MAVLink) -> tuple:
    return m.seq, m.signing.timestamp, m.total_packets_sent, m.total_bytes_sent


def targets(n: int, seed: int = 1) -> list[AttitudeTarget]:
    rng = random.Random(seed)
    out = [AttitudeTarget(0.0, 0.0, 0.0, 0.0, 0.0), AttitudeTarget(0.0, 0.0, 0.0, 1.0, 0.0)]
    for _ in range(n):
        out.append(AttitudeTarget(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi),
                                  rng.uniform(0.0, 1.0), rng.uniform(-2.0, 2.0)))
    return out


@pytest.mark.parametrize("signed,link_id", [(False, 0), (True, 0), (True, 7)])
def test_the_setpoint_frame_is_pymavlinks_byte_for_byte(signed, link_id):
    ours, theirs = sender(signed=signed, link_id=link_id, seq=250), sender(signed=signed, link_id=link_id, seq=250)
    for k, t in enumerate(targets(40)):
        payload = codec.attitude_target_payload(t, time_boot_ms=1000 + 10 * k, **IDS)
        frame = frame_v2(ours, codec.AT_MSG_ID, codec.AT_CRC_EXTRA, payload)
        theirs.send(codec.attitude_target_message(t, time_boot_ms=1000 + 10 * k, **IDS))
        assert frame == theirs.file.frames[-1], (k, t)
        assert state(ours) == state(theirs)
    assert ours.seq == (250 + 42) % 256  # wrapped past 255


def test_trailing_zero_bytes_are_cut_as_pymavlink_cuts_them():
    # type_mask 0 and target component 0 end the wire order: MAVLink 2 drops them.
    payload = mav2.MAVLink_set_attitude_target_message.unpacker.pack(0, 1.0, 0, 0, 0, 0, 0, 0, 0.5, 3, 0, 0)
    ours, theirs = sender(signed=True), sender(signed=True)
    frame = frame_v2(ours, codec.AT_MSG_ID, codec.AT_CRC_EXTRA, payload)
    theirs.send(mav2.MAVLink_set_attitude_target_message(0, 3, 0, 0, [1.0, 0, 0, 0], 0, 0, 0, 0.5))
    assert frame == theirs.file.frames[-1]
    assert frame[1] == len(payload) - 2


def test_a_signed_frame_parses_with_its_signature_checked_and_its_fields_kept():
    ours = sender(signed=True, link_id=3)
    t = AttitudeTarget(0.2, -0.1, 1.0, 0.6, 0.5)
    frame = frame_v2(ours, codec.AT_MSG_ID, codec.AT_CRC_EXTRA, codec.attitude_target_payload(t, time_boot_ms=42, **IDS))
    rx = mav2.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.sign_outgoing = False
    (msg,) = rx.parse_buffer(frame)
    assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg._signed
    want = codec.attitude_target_message(t, time_boot_ms=42, **IDS)
    assert (msg.time_boot_ms, msg.type_mask, msg.target_system, msg.target_component) == (42, want.type_mask, 3, 1)
    assert msg.q == pytest.approx(want.q, abs=1e-7) and msg.thrust == pytest.approx(0.6, abs=1e-7)
    # One flipped payload bit: the CRC (and the signature) no longer hold, nothing is taken.
    bad = bytearray(frame)
    bad[12] ^= 0x01
    rx2 = mav2.MAVLink(None)
    rx2.signing.secret_key = KEY
    rx2.robust_parsing = True
    got = rx2.parse_buffer(bytes(bad)) or []
    assert not any(m.get_type() == "SET_ATTITUDE_TARGET" for m in got)


def test_this_pymavlink_has_the_layout_the_payload_packs():
    # Else the link falls back to pymavlink's own pack (a newer message layout).
    assert codec.AT_PAYLOAD_PACKED


def test_the_payload_rejects_what_the_message_rejects():
    for t in (AttitudeTarget(math.nan, 0.0, 0.0, 0.5), AttitudeTarget(0.0, 0.0, 0.0, 1.5),
              AttitudeTarget(0.0, 0.0, 0.0, 0.5, math.inf)):
        with pytest.raises(CodecError):
            codec.attitude_target_payload(t, time_boot_ms=0, **IDS)
        with pytest.raises(CodecError):
            codec.attitude_target_message(t, time_boot_ms=0, **IDS)
