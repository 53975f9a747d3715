"""``[zenoh] low_latency`` (issue 12): zenoh's low-latency unicast transport, over real
sessions on loopback. It must be what the config says, and, since a lab's zenohd or a
robot's router will not have it on, a session with it must still exchange samples with
one without it (zenoh negotiates the ordinary transport) in both directions.
"""

from __future__ import annotations

import socket
import time

import pytest

from gcs.adapters.bus import Bus, ZenohSettings, router_settings, zenoh_settings
from gcs.adapters.schemas import MocapPose
from gcs.config import config_from_dict, config_to_dict, load_config
from helpers import wait_until

pytestmark = pytest.mark.timeout(60)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pose(seq: int) -> MocapPose:
    return MocapPose(t_ns=time.monotonic_ns(), seq=seq, body="uav1", position_m=(0.0, 0.0, 1.0),
                     quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), tracking_valid=True)


def test_the_config_key_reaches_every_session_and_zenoh():
    base = config_to_dict(load_config())
    assert base["zenoh"]["low_latency"] is True  # the one-host default
    for on in (True, False):
        d = config_to_dict(load_config())
        d["zenoh"]["low_latency"] = on
        cfg = config_from_dict(d)
        for s in (zenoh_settings(cfg, role="gcs"), zenoh_settings(cfg, role="mocap"), router_settings(cfg)):
            assert s.low_latency is on
            z = s.to_zenoh()
            assert z.get_json("transport/unicast/lowlatency") == ("true" if on else "false")
            # zenoh refuses lowlatency beside QoS, so QoS goes off with it (and only with it).
            assert z.get_json("transport/unicast/qos/enabled") == ("false" if on else "true")


@pytest.mark.parametrize("listener_low", [True, False], ids=["low-latency-listens", "ordinary-listens"])
def test_a_low_latency_session_talks_to_an_ordinary_one_both_ways(listener_low):
    ep = f"tcp/127.0.0.1:{free_port()}"
    listen = ZenohSettings(listen=(ep,), low_latency=listener_low)
    join = ZenohSettings(listen=(), connect=(ep,), low_latency=not listener_low)
    with Bus(listen, deployment="ll", node="a") as a, Bus(join, deployment="ll", node="b") as b:
        a_in = a.subscribe("tandem/ll/b/pose", MocapPose, depth=64)
        b_in = b.subscribe("tandem/ll/a/pose", MocapPose, depth=64)
        a_out = a.publisher("tandem/ll/a/pose", MocapPose, express=True)
        b_out = b.publisher("tandem/ll/b/pose", MocapPose, express=True)
        got_a: list[MocapPose] = []
        got_b: list[MocapPose] = []

        def both_heard() -> bool:
            a_out.put(pose(len(got_b)))
            b_out.put(pose(len(got_a)))
            got_a.extend(a_in.drain())
            got_b.extend(b_in.drain())
            return len(got_a) >= 3 and len(got_b) >= 3

        wait_until(both_heard, 20.0, "samples both ways", period_s=0.05)
        assert a_in.malformed == b_in.malformed == 0
        assert all(p.body == "uav1" and p.position_m == (0.0, 0.0, 1.0) for p in got_a + got_b)
