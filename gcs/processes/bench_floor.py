"""The floor under ``mocap_to_setpoint_ms``: the stack's hops with nothing in them.

Three processes, as the UAV's path in ``tandem run``: a publisher puts a
:class:`~gcs.adapters.schemas.MocapPose` (msgspec, as the mocap does) at the mocap rate
on Zenoh over a unixsock-stream endpoint (tandem run's direct endpoint; DATA_HIGH,
express, as the last body of the mocap's frame); a relay takes it as the GCS does (its main
thread blocked in zenoh's channel: :class:`~gcs.adapters.bus.MocapPoses` itself), decodes it
and sends a SET_ATTITUDE_TARGET with pymavlink over UDP; a receiver stamps each datagram
as it reads it (before pymavlink parses it, as the simulated UAV stamps a setpoint). The relay runs with the GCS's GIL switch interval. No controller, no simulated vehicle, no other traffic: what
this machine's scheduler, Zenoh and loopback cost the path before the GCS computes
anything. It is the UAV's path (the UGV's has no MAVLink hop): ``tandem bench`` runs
it right before each traced stack run, so both see the same machine, and reports the
first UAV's latency over it (issue 12: on this shared 2-vCPU VM the same chain
measured p50 0.42-1.17 ms from one minute to the next).

``python -m gcs.processes.bench_floor {pub,relay,rx} PRIORITY CPU_DMA_LATENCY_US ...`` are the three roles;
:func:`floor_chain` runs them and joins their stamps (one host clock,
``time.monotonic_ns``).
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time

_READY = "floor ready"


def _keys():
    from gcs.adapters.schemas import Keys

    return Keys("floor")  # the pose on tandem/floor/mocap/uav1/pose, as the mocap's


# Fewer frames than this share of those sent (after the first second): a broken chain.
_MIN_SHARE = 0.9


def _session(listen: str | None = None, connect: str | None = None):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


def _pub(endpoint: str, out: pathlib.Path, seconds: float, rate_hz: float, rt) -> None:
    import zenoh

    from gcs.adapters import schemas
    from gcs.adapters.schemas import MocapPose

    stamps: list[tuple[int, int]] = []
    with _session(connect=endpoint) as s:
        pub = s.declare_publisher(_keys().mocap_pose("uav1"), priority=zenoh.Priority.DATA_HIGH, express=True,
                                  congestion_control=zenoh.CongestionControl.DROP)
        enc = zenoh.Encoding(MocapPose.encoding())
        rt.start()  # as the stack's processes: set up, then the loop (and the session's threads) under it
        time.sleep(1.0)  # the session's link up before the first frame
        period_ns = int(1e9 / rate_hz)
        nxt = time.monotonic_ns()
        for seq in range(int(seconds * rate_hz)):
            nxt += period_ns
            d = (nxt - time.monotonic_ns()) / 1e9
            if d > 0:
                time.sleep(d)
            t = time.monotonic_ns()
            stamps.append((seq, t))
            pub.put(schemas.encode(MocapPose(t_ns=t, seq=seq, body="uav1", position_m=(1.0, 2.0, 1.0),
                                             quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), tracking_valid=True)),
                    encoding=enc)
        time.sleep(0.3)  # the last frames through before the session closes
    out.write_text(json.dumps(stamps))


def _until_stdin_closes() -> threading.Event:
    """Set when the parent closes our stdin (its way to say the chain is done; a
    signal would skip the receiver's write of its stamps)."""
    done = threading.Event()

    def watch() -> None:
        sys.stdin.read()
        done.set()

    threading.Thread(target=watch, daemon=True).start()
    return done


def _relay(endpoint: str, rx_port: int, deadline_ns: int, rt) -> None:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink2

    from gcs.adapters.bus import MocapPoses
    from gcs.processes.runtime import GIL_SWITCH_INTERVAL_S

    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))  # loopback only, not the wildcard an unbound sendto takes
    dest = ("127.0.0.1", rx_port)

    class _Udp:
        def write(self, buf: bytes) -> None:
            sock.sendto(buf, dest)

    mav = mavlink2.MAVLink(_Udp(), srcSystem=255, srcComponent=190)
    done = _until_stdin_closes()
    try:
        with _session(listen=endpoint) as s:
            poses = MocapPoses(s, _keys(), ["uav1"], depth=16)
            rt.start()
            print(_READY, flush=True)
            try:
                while time.monotonic_ns() < deadline_ns and not done.is_set():
                    for _, p in poses.wait(min(deadline_ns, time.monotonic_ns() + 50_000_000)):
                        mav.send(mavlink2.MAVLink_set_attitude_target_message(
                            p.seq & 0xFFFFFFFF, 1, 1, 0, list(p.quaternion_wxyz), 0.0, 0.0, 0.0, 0.5))
            finally:
                poses.undeclare()
    finally:
        sock.close()


def _rx(out: pathlib.Path, deadline_ns: int, rt) -> None:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink2

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    mav = mavlink2.MAVLink(None)
    got: list[tuple[int, int]] = []
    done = _until_stdin_closes()
    rt.start()
    print(f"{_READY} {sock.getsockname()[1]}", flush=True)
    try:
        while time.monotonic_ns() < deadline_ns and not done.is_set():
            try:
                buf = sock.recv(2048)
            except socket.timeout:
                continue
            t = time.monotonic_ns()
            for m in mav.parse_buffer(buf) or []:
                got.append((m.time_boot_ms, t))
    finally:
        sock.close()
    out.write_text(json.dumps(got))


def _stderr_tail(proc: subprocess.Popen) -> str:
    if proc.stderr is None:
        return ""
    try:
        return proc.stderr.read()[-2000:].strip()
    except (OSError, ValueError):
        return ""


def _ready_line(proc: subprocess.Popen, timeout_s: float) -> str:
    """The child's ready line, or RuntimeError with what it printed instead."""
    box: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(_READY):
                box.append(line.strip())
                return

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(timeout_s)
    if not box:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        raise RuntimeError(f"bench floor: {proc.args[3]} not ready within {timeout_s:g} s (exit {proc.poll()}): "
                           f"{_stderr_tail(proc)}")
    return box[0]


def floor_chain(seconds: float = 10.0, *, rate_hz: float = 120.0, realtime_priority: int = 0,
                cpu_dma_latency_us: int = -1) -> dict:
    """Run the three-process chain for ``seconds``; p50/p99 (ms) and samples of mocap
    publish -> the setpoint's datagram read by the receiver, the first second left out
    (links warming up). ``realtime_priority``: each role under SCHED_FIFO at it, as the
    stack's processes run under ``[realtime] priority`` (0: the normal scheduler), and
    the relay, the GCS's stand-in, holds ``cpu_dma_latency_us`` as the GCS holds
    ``[realtime] cpu_dma_latency_us`` (-1: not), so that the floor and the stack run
    alike.
    RuntimeError when a role fails or times out, or fewer than 90 % of those frames
    came through."""
    import numpy as np

    if seconds <= 1.0:
        raise ValueError(f"bench floor: seconds must be over 1 (the first second is left out), got {seconds:g}")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="tandem-floor-"))
    endpoint = f"unixsock-stream/{tmp / 'floor.sock'}"
    # Only a backstop: the parent ends the relay and the receiver (stdin closed) once
    # the publisher is done; this bounds them if the parent itself dies.
    deadline_ns = time.monotonic_ns() + int((seconds + 60.0) * 1e9)
    py = [sys.executable, "-m", "gcs.processes.bench_floor"]
    procs: list[subprocess.Popen] = []

    def spawn(*args: str) -> subprocess.Popen:
        latency = cpu_dma_latency_us if args[0] == "relay" else -1
        p = subprocess.Popen([*py, args[0], str(realtime_priority), str(latency), *args[1:]], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        return p

    try:
        rx = spawn("rx", str(tmp / "rx.json"), str(deadline_ns))
        port = int(_ready_line(rx, 20.0).split()[-1])
        relay = spawn("relay", endpoint, str(port), str(deadline_ns))
        _ready_line(relay, 20.0)
        pub = spawn("pub", endpoint, str(tmp / "pub.json"), str(seconds), str(rate_hz))
        try:
            pub.wait(timeout=seconds + 20.0)
            for p in (relay, rx):  # the relay first: the receiver still takes its last sends
                assert p.stdin is not None
                p.stdin.close()
                p.wait(timeout=10.0)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"bench floor: {exc.cmd[3]} did not finish within {exc.timeout:g} s") from None
        for p in (pub, relay, rx):
            if p.returncode != 0:
                raise RuntimeError(f"bench floor: {p.args[3]} exited {p.returncode}: {_stderr_tail(p)}")
        sent = dict(json.loads((tmp / "pub.json").read_text()))
        got = json.loads((tmp / "rx.json").read_text())
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
            for f in (p.stdin, p.stdout, p.stderr):
                if f is not None and not f.closed:
                    f.close()
        shutil.rmtree(tmp, ignore_errors=True)
    skip = int(rate_hz)  # the first second
    lat = [(t - sent[seq]) / 1e6 for seq, t in got if seq in sent and seq >= skip]
    expected = sum(1 for seq in sent if seq >= skip)
    if len(lat) < _MIN_SHARE * expected:
        raise RuntimeError(f"bench floor: {len(lat)} of {expected} frames came through")
    a = np.asarray(lat)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "samples": len(lat)}


def main(argv: list[str]) -> int:
    from gcs.processes.runtime import realtime

    role, priority, latency, argv = argv[0], int(argv[1]), int(argv[2]), argv[2:]
    with realtime(priority, prog=f"bench floor {role}", cpu_dma_latency_us=latency) as rt:
        return _role(role, argv, rt)


def _role(role: str, argv: list[str], rt) -> int:
    if role == "pub":
        _pub(argv[1], pathlib.Path(argv[2]), float(argv[3]), float(argv[4]), rt)
    elif role == "relay":
        _relay(argv[1], int(argv[2]), int(argv[3]), rt)
    elif role == "rx":
        _rx(pathlib.Path(argv[1]), int(argv[2]), rt)
    else:
        print(f"bench_floor: unknown role {role!r}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
