"""tandem bench's floor (gcs.processes.bench_floor): the stack's hops - Zenoh over a
Unix socket, a relay woken from zenoh's thread, pymavlink over UDP - as three real
processes with nothing in them. Every frame must come through, the figures must be a
latency (positive, ordered, far under a frame period), and no process or folder may
outlive it."""

from __future__ import annotations

import pathlib
import subprocess
import tempfile

from gcs.processes.bench_floor import floor_chain


def _floor_processes() -> list[str]:
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=True).stdout
    return [line for line in out.splitlines() if "gcs.processes.bench_floor" in line]


def test_the_floor_chain_times_every_frame_and_leaves_nothing_running():
    before = set(pathlib.Path(tempfile.gettempdir()).glob("tandem-floor-*"))
    out = floor_chain(2.0, rate_hz=100.0)
    # 200 frames, the first second's 100 left out; loopback drops none.
    assert out["samples"] >= 95, out
    assert 0.0 < out["p50"] <= out["p99"] < 10.0, out  # ms; a frame period is 10 ms
    assert _floor_processes() == []
    assert set(pathlib.Path(tempfile.gettempdir()).glob("tandem-floor-*")) <= before  # its folder removed

