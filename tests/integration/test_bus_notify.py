"""A notifying subscription (``Bus.subscribe_notify``) stamps every sample with its own
arrival on this host's clock, in Zenoh's callback: ``drain_stamped`` gives each message
its stamp, so samples drained together keep apart the times they came (the GCS's frame
gate and the simulated UGV's trace use them). Two real sessions over loopback TCP.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
from helpers import wait_until

from gcs.adapters.bus import Bus, ZenohSettings
from gcs.adapters.schemas import DriveCmd

pytestmark = pytest.mark.timeout(30)

KEY = "tandem/notify/ugv1/drive"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cmd(seq: int) -> DriveCmd:
    return DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=0.1, steer_rad=0.0, valid_for_ms=200)


def test_samples_drained_together_keep_their_own_arrivals():
    ep = f"tcp/127.0.0.1:{_free_port()}"
    with Bus(ZenohSettings(listen=(ep,)), deployment="notify", node="gcs") as gcs, \
            Bus(ZenohSettings(listen=(), connect=(ep,)), deployment="notify", node="ugv") as ugv:  # fmt: skip
        wake = threading.Event()
        sub = ugv.subscribe_notify(KEY, DriveCmd, wake, depth=16)
        pub = gcs.publisher(KEY, DriveCmd, command=True)
        # The route is up once a probe arrives; drop it.
        assert wait_until(lambda: (pub.put(_cmd(0)), wake.wait(0.1))[1], 10.0), "no sample reached the subscriber"
        time.sleep(0.05)
        sub.drain_stamped()
        wake.clear()

        sent = []
        for seq in (1, 2, 3):
            sent.append(time.monotonic_ns())
            pub.put(_cmd(seq))
            time.sleep(0.1)  # far apart: a loaded machine still delivers each before the next
        got = sub.drain_stamped()  # all three at once, ~100 ms apart in arrival
        assert [m.seq for _, m in got] == [1, 2, 3]
        arrivals = [a for a, _ in got]
        # Each stamp lies after its own put and before the next one's: not the newest for all.
        for i, a in enumerate(arrivals):
            assert sent[i] < a < (sent[i + 1] if i + 1 < len(sent) else time.monotonic_ns()), (sent, arrivals)
        assert sub.last_arrival_ns == arrivals[-1]
        assert [m.seq for m in sub.drain()] == []  # drained: nothing twice
