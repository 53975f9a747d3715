"""The UGV and mocap simulator processes over real Zenoh on loopback."""

import math
import sys
import time

import msgspec
import numpy as np
import pytest
from helpers import wait_until
import zenoh

from gcs.adapters.bus import Bus, zenoh_settings
from gcs.config import load_config, save_config
from gcs.processes.launcher import Stack, resolve_ports
from gcs.adapters.schemas import DriveCmd, MocapPose, UgvState

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def run_cfg(tmp_path):
    cfg = resolve_ports(load_config())
    return cfg, save_config(cfg, tmp_path / "config.toml")


@pytest.fixture
def stack(tmp_path):
    with Stack(tmp_path) as s:
        yield s
    # Stack's exit terminated and reaped every child, also when the test failed.
    assert all(not c.alive() for c in s.children)


def start_ugv(stack, cfg, path):
    return stack.start("ugv", [sys.executable, "-m", "vehicles_sim", "ugv", "--config", str(path)],
                       ready_text=f"ugv {cfg.ugv.name} up")


def test_ugv_drives_then_deadman_brakes_when_the_sender_stops(run_cfg, stack):
    cfg, path = run_cfg
    with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test") as bus:
        start_ugv(stack, cfg, path)
        k = bus.keys
        state = bus.subscribe(k.ugv_state(cfg.ugv.name), UgvState, depth=64)
        alive = bus.watch_alive()
        assert wait_until(lambda: cfg.ugv.name in alive.poll(), 10.0)
        pub = bus.publisher(k.drive(cfg.ugv.name), DriveCmd, command=True)
        valid_ms = 200
        t0 = time.monotonic()
        seq = 0
        while time.monotonic() - t0 < 2.0:  # 50 Hz stream, like the GCS
            seq += 1
            pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=0.5, steer_rad=0.0, valid_for_ms=valid_ms))
            time.sleep(0.02)
        moving = [s for s in state.drain() if s.mode == "drive"]
        assert moving and moving[-1].speed_mps > 0.3
        t_stop = time.monotonic_ns()  # the sender stops for real here
        time.sleep(1.5)
        after = state.drain()
        stopped = [s for s in after if s.mode == "stopped"]
        assert stopped, "the UGV never reported the deadman"
        # Braking began once the newest command (sent <= 20 ms before t_stop) expired.
        assert (stopped[0].t_ns - t_stop) / 1e6 < valid_ms + 60
        assert after[-1].speed_mps == pytest.approx(0.0, abs=0.01)


def test_ugv_drops_malformed_and_stale_commands_and_keeps_running(run_cfg, stack):
    cfg, path = run_cfg
    with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test") as bus:
        start_ugv(stack, cfg, path)
        k = bus.keys
        state = bus.subscribe(k.ugv_state(cfg.ugv.name), UgvState, depth=64)
        assert wait_until(lambda: state.drain(), 10.0)
        raw = bus.session.declare_publisher(k.drive(cfg.ugv.name))
        enc = zenoh.Encoding(DriveCmd.encoding())
        pub = bus.publisher(k.drive(cfg.ugv.name), DriveCmd, command=True)
        bad = [
            b"{not json",
            b'{"t_ns": 1, "seq": 1, "speed_mps": "fast", "steer_rad": 0, "valid_for_ms": 100}',
            # NaN as JSON can only be null: a float field must reject it.
            msgspec.json.encode({"t_ns": 5, "seq": 2, "speed_mps": float("nan"), "steer_rad": 0.0, "valid_for_ms": 100}),
        ]
        for payload in bad:
            raw.put(payload, encoding=enc)
            time.sleep(0.05)  # > the UGV's period: its RingChannel(1) would coalesce a burst
        # Expired before it arrives: stamped 1 s in the past with 100 ms validity.
        pub.put(DriveCmd(t_ns=time.monotonic_ns() - 1_000_000_000, seq=3, speed_mps=1.0, steer_rad=0.0, valid_for_ms=100))
        time.sleep(0.5)
        got = state.drain()
        assert stack.children[0].alive()
        assert got[-1].commands_rejected == 4
        assert all(s.mode == "stopped" and abs(s.speed_mps) < 1e-9 for s in got)
        # Out-of-range commands are clipped to the vehicle's limits.
        t0 = time.monotonic()
        seq = 10
        while time.monotonic() - t0 < 1.0:
            seq += 1
            pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=99.0, steer_rad=3.0, valid_for_ms=200))
            time.sleep(0.02)
        last = state.drain()[-1]
        assert last.mode == "drive"
        assert last.steer_rad <= cfg.ugv.steer_limit_rad + 1e-9
        assert last.speed_mps <= cfg.ugv.speed_max_mps + 1e-9


def test_mocap_publishes_poses_at_rate_with_latency(run_cfg, stack):
    cfg, path = run_cfg
    with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test") as bus:
        start_ugv(stack, cfg, path)
        stack.start("mocap", [sys.executable, "-m", "vehicles_sim", "mocap", "--config", str(path)], ready_text="mocap up")
        poses = bus.subscribe(bus.keys.mocap_pose(cfg.ugv.name), MocapPose, depth=256)
        assert wait_until(lambda: poses.drain(), 10.0)
        got, ages = [], []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            batch = poses.drain()
            now = time.monotonic_ns()
            got += batch
            ages += [(now - p.t_ns) / 1e6 for p in batch]
            time.sleep(0.002)
        rate = len(got) / 2.0
        assert cfg.mocap.rate_hz * 0.85 < rate < cfg.mocap.rate_hz * 1.05
        # Stamped at exposure; arrives after the configured latency (+ jitter + transport).
        assert np.median(ages) >= cfg.mocap.latency_s * 1e3
        assert np.median(ages) < cfg.mocap.latency_s * 1e3 + 8.0
        seqs = [p.seq for p in got]
        assert seqs == sorted(seqs)
        p = got[-1]
        assert p.position_m[0] == pytest.approx(cfg.ugv.start_m[0], abs=0.01)
        assert p.position_m[2] == pytest.approx(0.15, abs=0.01)
        assert math.isclose(sum(q * q for q in p.quaternion_wxyz), 1.0, rel_tol=1e-6)


def _paced(period_s, duration_s):
    """Yield tick numbers at a steady period (deadline-paced, so the rate holds)."""
    t0 = time.monotonic()
    k = 0
    while True:
        t_next = t0 + k * period_s
        if t_next - t0 >= duration_s:
            return
        dt = t_next - time.monotonic()
        if dt > 0:
            time.sleep(dt)
        yield k
        k += 1


def test_future_stamped_commands_are_rejected_and_the_stops_after_them_honoured(run_cfg, stack):
    # The tester's attack: thirty DriveCmds stamped +1 h with seq 2^62 made the UGV
    # reject the GCS's 451 stop commands and drive on after the GCS died.
    cfg, path = run_cfg
    name = cfg.ugv.name
    with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test") as bus:
        start_ugv(stack, cfg, path)
        k = bus.keys
        state = bus.subscribe(k.ugv_state(name), UgvState, depth=256)
        alive = bus.watch_alive()
        assert wait_until(lambda: name in alive.poll(), 10.0)
        pub = bus.publisher(k.drive(name), DriveCmd, command=True)
        seq = 0

        def gcs_cmd(speed):
            nonlocal seq
            seq += 1
            pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=speed, steer_rad=0.0, valid_for_ms=200))

        for _ in _paced(0.02, 1.5):
            gcs_cmd(0.5)
        assert [s for s in state.drain() if s.mode == "drive"][-1].speed_mps > 0.3
        hour_ns = 3600 * 10**9
        for i in range(30):
            pub.put(DriveCmd(t_ns=time.monotonic_ns() + hour_ns, seq=2**62 + i, speed_mps=1.0, steer_rad=0.0,
                             valid_for_ms=10_000))
            time.sleep(0.002)
        for _ in _paced(0.02, 2.0):  # the GCS stops the car, at its 50 Hz
            gcs_cmd(0.0)
        got = state.drain()
        assert got[-1].mode == "drive"  # following the stops, not the deadman
        assert got[-1].speed_mps == pytest.approx(0.0, abs=0.02)
        counts = got[-1].command_counts
        assert counts["rejected_future"] == 30
        assert counts["rejected_order"] == 0  # not one stop was refused
        t_dead = time.monotonic_ns()  # the GCS dies here
        time.sleep(0.6)
        after = state.drain()
        stopped = [s for s in after if s.mode == "stopped"]
        assert stopped and (stopped[0].t_ns - t_dead) / 1e6 < 200 + 60
        assert after[-1].mode == "stopped" and abs(after[-1].speed_mps) < 0.01


def test_a_1khz_flood_of_garbage_does_not_evict_valid_commands(run_cfg, stack):
    # Random bytes at 1 kHz on the drive key used to evict the valid command from the
    # UGV's one-sample queue and trip the deadman while the GCS was sending.
    cfg, path = run_cfg
    name = cfg.ugv.name
    rng = np.random.default_rng(7)
    with Bus(zenoh_settings(cfg, role="gcs"), deployment=cfg.deployment.name, node="test") as bus:
        start_ugv(stack, cfg, path)
        k = bus.keys
        state = bus.subscribe(k.ugv_state(name), UgvState, depth=512)
        alive = bus.watch_alive()
        assert wait_until(lambda: name in alive.poll(), 10.0)
        pub = bus.publisher(k.drive(name), DriveCmd, command=True)
        raw = bus.session.declare_publisher(k.drive(name), express=True)
        enc = zenoh.Encoding(DriveCmd.encoding())
        seq = 0
        sent_garbage = 0
        for tick in _paced(0.001, 3.0):
            if tick % 20 == 0:  # 50 Hz, like the GCS
                seq += 1
                pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=0.5, steer_rad=0.0, valid_for_ms=200))
            raw.put(rng.bytes(int(rng.integers(1, 200))), encoding=enc)
            sent_garbage += 1
        got = state.drain()
        raw.undeclare()
        # From the first state that drives to the end: never the deadman.
        first = next((i for i, s in enumerate(got) if s.mode == "drive"), None)
        assert first is not None, "the UGV never drove: the flood evicted every command"
        modes = [s.mode for s in got[first:]]
        assert len(modes) > 100 and all(m == "drive" for m in modes), modes.count("stopped")
        assert got[-1].speed_mps > 0.3
        assert got[-1].command_counts["malformed"] > 0.8 * sent_garbage
        assert stack.children[0].alive()
