"""MAVLink 2 signing rules (ReplayGuard), signing keys from config, the MAVLink URL
grammar. Frames are signed by pymavlink's own signer; the guard is the project's."""

from __future__ import annotations

import pathlib

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs.adapters.links.keys import key_from_hex, read_key_file, signing_key
from gcs.adapters.links.mavlink.signing import (
    NEW_STREAM_WINDOW,
    ReplayGuard,
    enable_signing,
    new_parser,
    signing_key_from_config,
)
from gcs.adapters.links.url import parse_mavlink_url
from gcs.config import ConfigError, config_to_dict, load_config

KEY = bytes(range(32))
T0 = 10**13


def signed_frame(timestamp: int, *, key: bytes = KEY, link_id: int = 0, sysid: int = 255, compid: int = 190) -> bytes:
    mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    mav.signing.sign_outgoing = True
    return bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))


class Receiver:
    """A parser verified by a guard on a fixed clock."""

    def __init__(self, guard: ReplayGuard) -> None:
        self.mav = new_parser(1, 1)
        enable_signing(self.mav, guard, link_id=0)

    def accepts(self, frame: bytes) -> bool:
        msgs = self.mav.parse_buffer(frame) or []
        return any(m.get_type() == "HEARTBEAT" for m in msgs)


def test_strictly_increasing_per_stream_shared_by_every_parser():
    guard = ReplayGuard(KEY, clock=lambda: T0)
    a, b = Receiver(guard), Receiver(guard)  # two peers of one endpoint
    f = signed_frame(T0)
    assert a.accepts(f)
    assert not b.accepts(f)  # the same frame via another peer: replay
    assert not a.accepts(signed_frame(T0 - 1))
    assert b.accepts(signed_frame(T0 + 1))
    assert guard.counters.replayed == 2 and guard.counters.accepted == 2
    assert guard.streams == {(0, 255, 190): T0 + 1}


def test_new_stream_window_is_one_minute_behind_the_local_timestamp():
    guard = ReplayGuard(KEY, clock=lambda: T0)
    r = Receiver(guard)
    assert r.accepts(signed_frame(T0 - NEW_STREAM_WINDOW, link_id=1))  # exactly a minute: fine
    assert not r.accepts(signed_frame(T0 - NEW_STREAM_WINDOW - 1, link_id=2))
    assert guard.counters.stale_new_stream == 1
    # The local timestamp is the later of the clock and the newest accepted one.
    assert r.accepts(signed_frame(T0 + 10 * NEW_STREAM_WINDOW, link_id=3))
    assert not r.accepts(signed_frame(T0, link_id=4))


def test_signature_is_checked_before_the_timestamp_is_believed():
    guard = ReplayGuard(KEY, clock=lambda: T0)
    r = Receiver(guard)
    assert not r.accepts(signed_frame(T0 + 10**9, key=bytes(32)))
    assert guard.streams == {} and guard.newest == 0
    assert r.accepts(signed_frame(T0))
    tampered = bytearray(signed_frame(T0 + 5))
    tampered[-1] ^= 0xFF
    assert not r.accepts(bytes(tampered))
    assert guard.counters.bad_signature == 2 and guard.counters.replayed == 0


def test_unsigned_frames_are_refused_and_counted_once():
    guard = ReplayGuard(KEY, clock=lambda: T0)
    r = Receiver(guard)
    plain = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    assert not r.accepts(bytes(plain.heartbeat_encode(6, 8, 0, 0, 4).pack(plain)))
    assert not r.accepts(signed_frame(T0, key=bytes(32)))
    c = guard.counters
    assert c.unsigned == 1 and c.bad_signature == 1 and c.rejected == 2


def test_guard_wants_a_32_byte_key():
    with pytest.raises(ValueError, match="32 bytes"):
        ReplayGuard(b"short")


# --- keys -----------------------------------------------------------------------------


def test_key_files_hex_or_raw(tmp_path: pathlib.Path):
    (tmp_path / "hex.key").write_text(KEY.hex() + "\n")
    (tmp_path / "raw.key").write_bytes(KEY)
    (tmp_path / "bad.key").write_text("not a key")
    assert read_key_file(tmp_path / "hex.key") == KEY
    assert read_key_file(tmp_path / "raw.key") == KEY
    with pytest.raises(ValueError, match="neither 32 raw bytes nor 64 hex digits"):
        read_key_file(tmp_path / "bad.key")
    with pytest.raises(ValueError, match="cannot read"):
        read_key_file(tmp_path / "missing.key")
    assert signing_key("", "hex.key", tmp_path) == KEY  # relative to base_dir
    assert signing_key("", "", None) is None
    with pytest.raises(ValueError, match="mutually exclusive"):
        signing_key(KEY.hex(), "hex.key", tmp_path)
    with pytest.raises(ValueError, match="64 hex digits"):
        key_from_hex("abcd")


def test_signing_key_from_config(tmp_path: pathlib.Path, monkeypatch):
    (tmp_path / "k").write_text(KEY.hex())
    monkeypatch.chdir(tmp_path)  # a relative key file is read from the working directory
    cfg = load_config(overrides={"mavlink": {"signing_key_file": "k"}})
    assert signing_key_from_config(cfg.mavlink) == KEY
    cfg = load_config(overrides={"mavlink": {"signing_key_hex": KEY.hex()}})
    assert signing_key_from_config(cfg.mavlink) == KEY
    assert signing_key_from_config(load_config().mavlink) is None


def test_config_rejects_both_keys_and_a_bad_key_file(tmp_path: pathlib.Path):
    (tmp_path / "k").write_text("xyz")
    with pytest.raises(ConfigError) as ei:
        load_config(overrides={"mavlink": {"signing_key_hex": KEY.hex(), "signing_key_file": str(tmp_path / "k")}})
    assert ei.value.key == "mavlink.signing_key_file" and "not both" in ei.value.reason
    with pytest.raises(ConfigError) as ei:
        load_config(overrides={"mavlink": {"signing_key_file": str(tmp_path / "k")}})
    assert ei.value.key == "mavlink.signing_key_file" and "hex digits" in ei.value.reason
    with pytest.raises(ConfigError) as ei:
        load_config(overrides={"mavlink": {"signing_key_file": str(tmp_path / "nope")}})
    assert ei.value.key == "mavlink.signing_key_file" and "cannot read" in ei.value.reason


# --- URLs -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "parsed", "device"),
    [
        ("udp:127.0.0.1:14580", ("udp", "127.0.0.1", 14580), ("udpout:127.0.0.1:14580", 0)),
        ("udpout:10.0.0.2:14550", ("udpout", "10.0.0.2", 14550), ("udpout:10.0.0.2:14550", 0)),
        ("udpin:0.0.0.0:0", ("udpin", "0.0.0.0", 0), ("udpin:0.0.0.0:0", 0)),
        ("tcp:localhost:5760", ("tcp", "localhost", 5760), ("tcp:localhost:5760", 0)),
        ("serial:/dev/ttyACM0:921600", ("serial", "/dev/ttyACM0", 921600), ("/dev/ttyACM0", 921600)),
    ],
)
def test_url_grammar(url, parsed, device):
    u = parse_mavlink_url(url)
    assert tuple(u) == parsed and u.pymavlink_device() == device


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("udp:127.0.0.1", "no port"),
        ("serial:/dev/ttyACM0", "no baud"),
        ("serial:/dev/ttyACM0:fast", "baud rate"),
        ("udp:127.0.0.1:70000", "outside 1..65535"),
        ("udp:127.0.0.1:0", "outside 1..65535"),  # 0 only where we bind (udpin)
        ("tcp:127.0.0.1:http", "not a number"),
        ("udp::14550", "no host"),
        ("carrier-pigeon:x:1", "unknown scheme"),
        ("udp", "expected scheme:address"),
    ],
)
def test_bad_urls_say_why_in_one_line(url, reason):
    with pytest.raises(ValueError, match=reason) as ei:
        parse_mavlink_url(url)
    assert "\n" not in str(ei.value)


def test_config_names_the_follower_url_key():
    bad = config_to_dict(load_config())["team"]["followers"][0] | {"mavlink": "udp:127.0.0.1"}
    with pytest.raises(ConfigError) as ei:
        load_config(overrides={"team": {"followers": [bad]}})
    assert ei.value.key == "team.followers[0].mavlink" and "no port" in ei.value.reason
