"""``tandem mocap-bridge`` and ``tandem gcs`` with ``[mocap.source] backend = "motioncapture"``,
over the real libmotioncapture: its ``mock`` system, and its OptiTrack client against a
NatNet server written here (tests/natnet_server.py) streaming Y-up like Motive.

What is checked lands in the GCS's own fused poses (telemetry.jsonl ``est``: position
and yaw of each vehicle's estimator), so the conversion, the keys, the schema, the
stamps and the run's Zenoh security are all on the path.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from helpers import fifo_allowed, processes_mentioning, tandem, wait_until
from natnet_server import NatNetServer

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.schemas import MocapBridgeStatus, MocapPose
from gcs.adapters.zenoh_security import provision_run_credentials
from gcs.config import save_config

pytestmark = pytest.mark.timeout(180)

MC = {"mavlink": {"vision_path": "gcs"}, "viewer": {"enabled": False}}


def source(**kw):
    return {**MC, "mocap": {"source": {"backend": "motioncapture", "connect_timeout_s": 5.0, **kw}}}


def motive_yaw_xyzw(psi_rad):
    """A turn by psi about Motive's up axis (+Y), in NatNet's (qx, qy, qz, qw) order."""
    return (0.0, math.sin(psi_rad / 2), 0.0, math.cos(psi_rad / 2))


def fused(run_dir: pathlib.Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "telemetry.jsonl").read_text().splitlines() if line.strip()]
    return [r["est"] for r in rows if r.get("est")]


def assert_fused_at(run_dir, expected: dict[str, tuple[float, float, float, float]]):
    """The last fused estimate of each vehicle: (x, y, z, yaw) within 2 mm / 2 mrad."""
    ests = [e for e in fused(run_dir) if all(v in e for v in expected)]
    assert ests, "the GCS never had a healthy estimate of every body"
    last = ests[-1]
    for v, (x, y, z, yaw) in expected.items():
        got = last[v]
        assert got[:3] == pytest.approx([x, y, z], abs=2e-3), (v, got)
        assert math.remainder(got[3] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=2e-3), (v, got)


def run_gcs(cfg_path, run_dir, duration_s, reaper, timeout_s=90.0):
    p = tandem("gcs", "--config", str(cfg_path), "--no-viewer", "--duration", str(duration_s), "--out", str(run_dir))
    reaper(p)
    out, err = p.communicate(timeout=duration_s + timeout_s)
    return p.returncode, out, err


def test_mock_system_into_the_gcs_fused_poses(write_config, tmp_path, reaper):
    # Z-up mock bodies (the library's own "mock" system): ENU as streamed.
    yaw_car, yaw_drone = 0.6, -2.2
    bodies = (f"car(1.0,-0.5,0.05,{math.cos(yaw_car / 2)},0,0,{math.sin(yaw_car / 2)});"
              f"drone(-0.5,1.2,0.8,{math.cos(yaw_drone / 2)},0,0,{math.sin(yaw_drone / 2)})")
    cfg, path = write_config({**source(system="mock", hostname="", up_axis="z",
                                       options={"rigid_bodies": bodies, "frequency": "120"},
                                       bodies={"ugv1": "car", "uav1": "drone"}),
                              "zenoh": {"security": {"mode": "none", "access_control": False}}})
    run_dir = tmp_path / "run"
    p = tandem("gcs", "--config", str(path), "--no-viewer", "--duration", "9", "--out", str(run_dir))
    reaper(p)
    status, poses = [], []
    with Bus(zenoh_settings(cfg, role="viewer"), deployment=cfg.deployment.name, node="test") as bus:
        st = bus.subscribe(bus.keys.mocap_bridge_status(), MocapBridgeStatus, depth=16)
        ps = bus.subscribe(bus.keys.mocap_pose("uav1"), MocapPose, depth=512)

        def connected_status():
            for s in st.drain():
                status.append(s)
            for m in ps.drain():
                poses.append((time.monotonic_ns(), m))
            return [s for s in status if s.state == "connected" and s.frames > 240]

        wait_until(connected_status, 60, "a bridge status, connected, after 2 s of frames")
        # Freshness is judged on poses drained from here on, with the GCS (the hub these
        # poses pass through) in its loop: during its setup (imports, the LMI synthesis)
        # its Zenoh threads share the normal scheduler with the rest of a loaded machine,
        # and a burst that queued there (0.55 s of frames once, in CI beside the other
        # worker's stack) says nothing of the bridge's stamps.
        steady: list = []
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            for m in ps.drain():
                poses.append((time.monotonic_ns(), m))
                steady.append(poses[-1])
            time.sleep(0.02)
        policies = _bridge_policies(run_dir) if fifo_allowed() else None
    out, err = p.communicate(timeout=90)
    assert p.returncode == 1, (out, err)  # --duration in preflight: a safe stop, not completed
    s = [s for s in status if s.state == "connected"][-1]
    assert s.system == "mock" and s.missing == [] and s.warnings == []
    assert 100.0 <= s.rate_hz <= 130.0 and 100.0 <= s.body_rate_hz["uav1"] <= 130.0
    assert 0.0 <= s.body_age_s["uav1"] < 0.1
    # Poses as the simulated mocap sends them: the vehicle's name, consecutive frame
    # numbers, stamped on this host's clock before their arrival (latency_s = 5 ms).
    assert len(poses) > 50
    seqs = [m.seq for _, m in poses]
    steps = [b - a for a, b in zip(seqs, seqs[1:])]
    # Frame numbers rise one a frame (a sample Zenoh drops under load, DROP congestion
    # control, is a gap, never a repeat).
    assert min(steps) >= 1 and steps.count(1) >= 0.95 * len(steps), steps
    assert all(m.body == "uav1" and m.tracking_valid for _, m in poses)
    assert max(m.t_ns - arrival for arrival, m in poses) < 0  # never from the future, from the first
    lead = [m.t_ns - arrival for arrival, m in steady]
    assert len(steady) > 30 and min(lead) > -100_000_000, lead[:5]
    assert_fused_at(run_dir, {"ugv1": (1.0, -0.5, 0.05, yaw_car), "uav1": (-0.5, 1.2, 0.8, yaw_drone)})
    assert "mocap-bridge up: mock" in (run_dir / "logs" / "mocap-bridge.log").read_text()
    assert processes_mentioning(str(tmp_path)) == []
    if policies is not None:
        # The bridge's loop under [realtime]; its forked reader (the vendor's SDK) normal.
        assert policies == {"bridge": (os.SCHED_FIFO, cfg.realtime.priority), "reader": (os.SCHED_OTHER, 0)}


def _bridge_policies(run_dir: pathlib.Path) -> dict:
    """(policy, priority) of the GCS's mocap bridge and of its forked reader (the same
    command line; the reader's parent is the bridge)."""
    procs = {}
    for pid in processes_mentioning(str(run_dir)):
        cmd = pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        if "mocap-bridge" in cmd:
            ppid = int(pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
            procs[pid] = ppid
    (reader,) = [pid for pid, ppid in procs.items() if ppid in procs]
    (bridge,) = [pid for pid in procs if pid != reader]
    return {role: (os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority)
            for role, pid in (("bridge", bridge), ("reader", reader))}


def test_optitrack_y_up_natnet_into_the_gcs_fused_poses(write_config, tmp_path, reaper):
    with NatNetServer(rate_hz=120.0) as srv:
        # Motive Y-up (x, y up, z): ENU is (x, -z, y); a turn about +Y is a yaw.
        srv.set_body("Car", (1.0, 0.05, 0.5), motive_yaw_xyzw(0.7))
        srv.set_body("Drone", (-0.5, 0.8, -1.2), motive_yaw_xyzw(-2.0))
        srv.set_body("Stranger", (0.0, 0.0, 0.0), (0, 0, 0, 1))  # not configured: not published
        cfg, _ = write_config(source(system="optitrack", hostname="127.0.0.1", up_axis="y",
                                     options={"port_command": str(srv.command_port)},
                                     bodies={"ugv1": "Car", "uav1": "Drone"}))
        # The run's own credentials: the bridge puts as user "mocap", judged by the hub.
        cfg = provision_run_credentials(cfg, tmp_path, hub="gcs")
        path = save_config(cfg, tmp_path / "run.toml")
        run_dir = tmp_path / "run"
        rc, out, err = run_gcs(path, run_dir, 8, reaper)
    assert rc == 1, (out, err)
    assert srv.requests[:2] == [0, 4] and srv.frames_sent > 200  # the handshake, then frames
    assert_fused_at(run_dir, {"ugv1": (1.0, -0.5, 0.05, 0.7), "uav1": (-0.5, 1.2, 0.8, -2.0)})
    log = (run_dir / "logs" / "mocap-bridge.log").read_text()
    assert "mocap-bridge up: optitrack at 127.0.0.1" in log and "exited with" not in out
    counters = json.loads((run_dir / "metrics.json").read_text())["counters"]
    assert counters["mocap_malformed"] == {"ugv1": 0, "uav1": 0}
    assert counters["mocap_foreign"] == 0
    assert processes_mentioning(str(tmp_path)) == []


def test_a_server_that_never_answers_is_one_clear_error(write_config, tmp_path, reaper):
    with NatNetServer(silent=True) as srv:
        _, path = write_config({**source(system="optitrack", hostname="127.0.0.1", connect_timeout_s=1.5,
                                         options={"port_command": str(srv.command_port)},
                                         bodies={"ugv1": "Car", "uav1": "Drone"}),
                                "zenoh": {"security": {"mode": "none", "access_control": False}}})
        p = tandem("mocap-bridge", "--config", str(path))
        reaper(p)
        t_spawn = time.monotonic()
        first = p.stdout.readline()  # printed as the connect starts (after the imports)
        t_connect = time.monotonic()
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pytest.fail("the bridge hung on a server that never answers")
        t_exit = time.monotonic()
        err = p.stderr.read()
        p.stdout.close()
        p.stderr.close()
    assert "connecting to optitrack at 127.0.0.1" in first
    assert srv.requests and srv.requests[0] == 0  # it did ask
    assert p.returncode == 3
    # A user who may not take SCHED_FIFO also gets the one [realtime] line (runtime.Realtime).
    lines = [ln for ln in err.splitlines() if ln.strip() and "[realtime] priority" not in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "optitrack" in lines[0] and "127.0.0.1" in lines[0] and "1.5 s" in lines[0], lines[0]
    assert 1.4 <= t_exit - t_connect <= 1.5 + 2.0, (t_connect - t_spawn, t_exit - t_connect)


def test_gcs_keeps_restarting_a_bridge_with_no_server_and_stays_in_preflight(write_config, tmp_path, reaper):
    with NatNetServer(silent=True) as srv:
        _, path = write_config(source(system="optitrack", hostname="127.0.0.1", connect_timeout_s=1.0,
                                      options={"port_command": str(srv.command_port)},
                                      bodies={"ugv1": "Car", "uav1": "Drone"}))
        run_dir = tmp_path / "run"
        p = tandem("gcs", "--config", str(path), "--no-viewer", "--out", str(run_dir))
        reaper(p)
        log = run_dir / "logs" / "mocap-bridge.log"
        # Three attempts given up: the GCS has seen (and printed) the first two exits.
        wait_until(lambda: log.exists() and log.read_text().count("did not answer") >= 3, 90,
                   "three bridge attempts that gave up")
        t_int = time.monotonic()
        p.send_signal(signal.SIGINT)  # Ctrl-C: the GCS stops (in preflight: at once), the bridge with it
        out, err = p.communicate(timeout=60)
        t_done = time.monotonic()
    assert p.returncode == 1, (out, err)
    assert t_done - t_int < 15.0
    assert out.count("gcs: mocap bridge exited with 3") >= 2, out
    assert "restarting in 0.5 s" in out and "restarting in 1 s" in out  # the backoff grows
    phases = {json.loads(line)["phase"] for line in (run_dir / "telemetry.jsonl").read_text().splitlines()}
    assert phases <= {"preflight", "aborted"}, phases
    assert processes_mentioning(str(tmp_path)) == []
