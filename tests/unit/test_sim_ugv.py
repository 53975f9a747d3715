"""SimUgv: each command judged on the car's own clock (arrival), never by its stamp or
seq alone; the deadman; clipping to the car's limits."""

import math

import pytest

from gcs.adapters.schemas import DriveCmd
from gcs.config import load_config
from vehicles_sim.ugv import SimUgv

MS = 1_000_000
T0 = 10_000 * MS  # the car's clock at start


@pytest.fixture
def cfg():
    return load_config()


def cmd(t_ns, seq, speed=0.5, steer=0.0, valid_ms=200):
    return DriveCmd(t_ns=t_ns, seq=seq, speed_mps=speed, steer_rad=steer, valid_for_ms=valid_ms)


def run(ugv, t_from, t_to, step_ns=10 * MS, feed=None):
    """Step the car from t_from to t_to; ``feed(t)`` may give commands arriving at t."""
    t = t_from
    while t < t_to:
        t += step_ns
        for c in (feed(t) if feed else []):
            ugv.on_command(c, t)
        ugv.step(t)
    return t


def test_fresh_commands_drive_and_the_deadman_brakes(cfg):
    ugv = SimUgv(cfg, now_ns=T0)
    t = run(ugv, T0, T0 + 2000 * MS, feed=lambda t: [cmd(t - 5 * MS, t // MS)])
    assert ugv.mode == "drive" and ugv.model.speed_mps > 0.3
    t = run(ugv, t, t + 190 * MS)
    assert ugv.mode == "drive"  # still within the 200 ms of the last one's arrival
    t = run(ugv, t, t + 20 * MS)
    assert ugv.mode == "stopped"
    run(ugv, t, t + 3000 * MS)
    assert ugv.model.speed_mps == pytest.approx(0.0, abs=1e-3)


def test_future_stamp_and_huge_seq_are_rejected_and_cannot_lock_out_the_gcs(cfg):
    # The tester's attack: thirty commands stamped +1 h with seq 2^62, then the GCS's stops.
    ugv = SimUgv(cfg, now_ns=T0)
    hour = 3600 * 1000 * MS
    for i in range(30):
        assert not ugv.on_command(cmd(T0 + hour, 2**62 + i, speed=1.0), T0 + i * MS)
    assert ugv.counters["rejected_future"] == 30
    ugv.step(T0 + 30 * MS)
    assert ugv.mode == "stopped"
    for i in range(10):
        assert ugv.on_command(cmd(T0 + (40 + i) * MS, 5 + i, speed=0.0), T0 + (41 + i) * MS)
    assert ugv.cmd.speed_mps == 0.0


def test_a_stamp_within_the_skew_is_taken(cfg):
    ugv = SimUgv(cfg, now_ns=T0)
    skew_ns = round(cfg.sim.ugv.max_clock_skew_s * 1e9)
    assert ugv.on_command(cmd(T0 + skew_ns, 1), T0)
    assert not ugv.on_command(cmd(T0 + 2 * skew_ns + MS, 2), T0 + skew_ns)


def test_order_is_by_stamp_and_a_lower_seq_with_a_newer_stamp_is_taken(cfg):
    ugv = SimUgv(cfg, now_ns=T0)
    assert ugv.on_command(cmd(T0, 1000), T0 + MS)
    # A restarted GCS: seq from 1 again, stamps newer. Must be taken.
    assert ugv.on_command(cmd(T0 + 20 * MS, 1), T0 + 21 * MS)
    # Reordered: stamped before the one held.
    assert not ugv.on_command(cmd(T0 + 10 * MS, 2), T0 + 22 * MS)
    # Equal stamp: seq breaks the tie (a duplicate is rejected).
    assert not ugv.on_command(cmd(T0 + 20 * MS, 1), T0 + 23 * MS)
    assert ugv.on_command(cmd(T0 + 20 * MS, 2), T0 + 23 * MS)
    assert ugv.counters["rejected_order"] == 2


def test_stale_on_arrival_is_rejected(cfg):
    ugv = SimUgv(cfg, now_ns=T0)
    assert not ugv.on_command(cmd(T0 - 1000 * MS, 1, valid_ms=100), T0)
    assert ugv.counters["rejected_stale"] == 1


def test_validity_is_capped_and_counted_from_arrival(cfg):
    cap_ms = cfg.sim.ugv.max_command_valid_ms
    ugv = SimUgv(cfg, now_ns=T0)
    # Asks to hold 10 s: holds only the cap, from its arrival (10 ms after its stamp).
    assert ugv.on_command(cmd(T0, 1, valid_ms=10_000), T0 + 10 * MS)
    ugv.step(T0 + (10 + cap_ms - 1) * MS)
    assert ugv.mode == "drive"
    ugv.step(T0 + (10 + cap_ms + 1) * MS)
    assert ugv.mode == "stopped"


def test_out_of_range_is_clipped_and_counted_nan_rejected(cfg):
    ugv = SimUgv(cfg, now_ns=T0)
    assert ugv.on_command(cmd(T0, 1, speed=99.0, steer=-3.0), T0)
    assert ugv.cmd.speed_mps == cfg.ugv.speed_max_mps
    assert ugv.cmd.steer_rad == -cfg.ugv.steer_limit_rad
    assert ugv.counters["clipped"] == 1
    for bad in (math.nan, math.inf):
        assert not ugv.on_command(cmd(T0 + MS, 2, speed=bad), T0 + MS)
        assert not ugv.on_command(cmd(T0 + MS, 3, steer=bad), T0 + MS)
    assert ugv.counters["rejected_nonfinite"] == 4
    assert ugv.rejected == 4
    assert ugv.cmd.seq == 1


def test_garbage_between_valid_commands_does_not_trip_the_deadman(cfg):
    # Every arrival is judged, in order: rejected ones leave the held command alone.
    ugv = SimUgv(cfg, now_ns=T0)

    def feed(t):
        out = [cmd(t + 3600 * 1000 * MS, 2**62, speed=1.5)] * 10  # a flood of implausible ones
        if (t // MS) % 20 == 0:
            out.append(cmd(t - 2 * MS, t // MS))
        return out

    t, t_end, modes = T0, T0 + 2000 * MS, []
    while t < t_end:
        t = run(ugv, t, t + 10 * MS, feed=feed)
        modes.append(ugv.mode)
    assert all(m == "drive" for m in modes[3:])
    assert ugv.model.speed_mps == pytest.approx(0.5 * cfg.ugv.drive_gain, abs=0.1)
