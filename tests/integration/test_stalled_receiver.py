"""A receiver that stops reading must not stall the GCS (issue 12's review): the GCS
puts drive commands to the UGV over the run's direct Unix socket; if the UGV process
stops (SIGSTOP: alive, not reading), zenoh's transmit queue must absorb or drop those
puts (``CongestionControl.DROP``), never block the GCS's loop, which has setpoints to
send and failsafes to run. Zenoh's low-latency transport writes each put synchronously
with no timeout: with it, the worst put here took 2.3 s for a 3 s stop. Real sessions,
a real second process, a real socket.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time

import pytest

from gcs.adapters.bus import Bus, ZenohSettings
from gcs.adapters.schemas import DriveCmd

pytestmark = pytest.mark.timeout(60)

_UGV = textwrap.dedent(
    """
    import sys, time
    from gcs.adapters.bus import Bus, ZenohSettings
    from gcs.adapters.schemas import DriveCmd
    with Bus(ZenohSettings(listen=(), connect=(sys.argv[1],)), deployment="stall", node="ugv") as b:
        sub = b.subscribe("tandem/stall/ugv1/drive", DriveCmd, depth=1)
        print("ready", flush=True)
        while True:
            for c in sub.drain():
                print(c.seq, flush=True)
            time.sleep(0.005)
    """
)


def test_a_stopped_ugv_process_does_not_block_the_gcs_drive_puts():
    folder = tempfile.mkdtemp(prefix="tandem-stall-")  # short: a socket path has ~100 bytes
    ep = f"unixsock-stream/{folder}/gcs.sock"
    ugv = None
    try:
        with Bus(ZenohSettings(listen=(ep,)), deployment="stall", node="gcs") as gcs:
            pub = gcs.publisher("tandem/stall/ugv1/drive", DriveCmd, command=True)
            ugv = subprocess.Popen([sys.executable, "-c", _UGV, ep], stdout=subprocess.PIPE, text=True)
            assert ugv.stdout.readline().strip() == "ready"
            seq = 0

            def put() -> float:
                nonlocal seq
                seq += 1
                t = time.monotonic()
                pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=0.5, steer_rad=0.1, valid_for_ms=200))
                return time.monotonic() - t

            # Until the UGV hears us (the link is up), then stop it and keep commanding
            # at 250 Hz, five times the GCS's drive rate, for 3 s.
            heard: list[str] = []
            reader = threading.Thread(target=lambda: heard.extend(ugv.stdout), daemon=True)
            reader.start()
            deadline = time.monotonic() + 20.0
            while not heard and time.monotonic() < deadline:
                put()
                time.sleep(0.02)
            assert heard, "the UGV never heard a drive command"
            os.kill(ugv.pid, signal.SIGSTOP)
            # Resumed by a timer, not after the loop: a put that blocks until the UGV
            # reads would otherwise wait for ever (and no signal reaches a blocked put).
            resume = threading.Timer(3.0, os.kill, (ugv.pid, signal.SIGCONT))
            resume.start()
            try:
                worst, n, t_end = 0.0, 0, time.monotonic() + 3.0
                while time.monotonic() < t_end:
                    worst = max(worst, put())
                    n += 1
                    time.sleep(0.004)
            finally:
                resume.join()
            assert worst < 0.2, f"a drive put blocked the GCS for {worst * 1e3:.0f} ms while the UGV was stopped"
            assert n > 300, f"only {n} puts in 3 s: the GCS's loop was held up"
    finally:
        if ugv is not None:
            ugv.kill()
            ugv.wait(10)
        shutil.rmtree(folder, ignore_errors=True)
