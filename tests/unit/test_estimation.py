"""Mocap fusion: alpha-beta filter, plausibility gate (stamp, seq, jump), re-acquisition,
freshness by arrival, prediction, and the counters the failsafe reads."""

import math

import numpy as np
import pytest

from gcs.core.estimation import BodyEstimator, EstimatorParams
from gcs.core.frames import quat_from_euler

P = EstimatorParams(
    position_gain=0.5,
    velocity_gain=0.1,
    gate_m=0.15,
    stale_after_s=0.1,
    max_clock_skew_s=0.05,
    max_latency_s=0.25,
    max_speed_mps=5.0,
    reinit_samples=3,
    reject_failsafe_count=20,
    reject_window_s=1.0,
)
Q = (1.0, 0.0, 0.0, 0.0)
LAT = 0.008  # mocap latency: exposure to arrival


def feed_line(est, v=(0.3, -0.1, 0.0), n=600, rate=120.0, noise=0.0, yaw_rate=0.0, seed=0, t0=0.0, seq0=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        t = t0 + i / rate
        pos = tuple(v[j] * t + noise * rng.standard_normal() for j in range(3))
        assert est.update(t, pos, quat_from_euler(0.0, 0.0, yaw_rate * t), arrival_s=t + LAT, seq=seq0 + i)
    return t0 + (n - 1) / rate


def test_constant_velocity_converges():
    est = BodyEstimator(P)
    t_last = feed_line(est, yaw_rate=0.5)
    e = est.estimate(t_last + LAT)
    assert e.velocity_mps == pytest.approx((0.3, -0.1, 0.0), abs=1e-3)
    assert e.yaw_rate_radps == pytest.approx(0.5, abs=1e-3)
    assert e.healthy
    assert est.counters["accepted"] == 600 and est.rejected == 0


def test_prediction_compensates_latency():
    est = BodyEstimator(P)
    t_last = feed_line(est)
    e = est.estimate(t_last + 0.02)
    assert e.position_m[0] == pytest.approx(0.3 * (t_last + 0.02), abs=1e-3)


def test_noise_is_attenuated_in_velocity():
    est = BodyEstimator(P)
    rng_v = []
    for i in range(1200):
        t = i / 120.0
        est.update(t, (0.001 * np.random.default_rng(i).standard_normal(), 0.0, 1.0), Q, seq=i)
        if i > 200:
            rng_v.append(est.estimate(t).velocity_mps[0])
    # 1 mm noise differentiated at 120 Hz would be ~0.17 m/s; the filter keeps it small.
    assert float(np.std(rng_v)) < 0.03
    assert est.rejected == 0  # normal noise is never gated


def test_stale_invalid_and_out_of_order():
    est = BodyEstimator(P)
    assert not est.estimate(0.0).healthy
    assert math.isinf(est.estimate(0.0).age_s)
    assert est.update(1.0, (0.0, 0.0, 0.0), Q)
    assert not est.update(0.99, (0.0, 0.0, 0.0), Q)  # late frame
    assert not est.update(1.01, (math.nan, 0.0, 0.0), Q)
    assert not est.update(1.011, (0.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0))
    assert not est.update(1.012, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))  # not a rotation
    assert not est.update(1.013, (1e300, 0.0, 0.0), Q)
    assert not est.update(1.02, (0.0, 0.0, 0.0), Q, tracking_valid=False)
    assert not est.update(1.03, (0.0, 0.0, 0.0), Q, arrival_s=math.nan)
    c = est.counters
    assert c["rejected_late"] == 1 and c["rejected_invalid"] == 6
    assert est.estimate(1.05).healthy
    assert not est.estimate(1.2).healthy


def test_future_stamp_is_rejected_and_cannot_freeze_the_filter():
    # The tester's attack: ten poses 5 m off stamped one hour ahead.
    est = BodyEstimator(P)
    t_last = feed_line(est, v=(0.0, 0.0, 0.0), n=120)
    for i in range(10):
        assert not est.update(t_last + 3600.0, (5.0, 0.0, 0.0), Q, arrival_s=t_last + LAT + i * 1e-3, seq=10_000 + i)
    assert est.counters["rejected_future"] == 10
    # Real samples keep being taken (a future stamp accepted would make them all "late").
    t = feed_line(est, v=(0.0, 0.0, 0.0), n=60, t0=t_last + 1 / 120, seq0=120)
    e = est.estimate(t + LAT)
    assert e.healthy and abs(e.position_m[0]) < 1e-9
    # Within the skew a stamp may lead its arrival (two hosts' clocks), beyond it not.
    assert est.update(t + 0.04, (0.0, 0.0, 0.0), Q, arrival_s=t + 0.001)
    assert not est.update(t + 0.2, (0.0, 0.0, 0.0), Q, arrival_s=t + 0.1)


def test_stamp_too_old_for_its_arrival_is_rejected():
    est = BodyEstimator(P)
    t = feed_line(est, n=10)
    assert not est.update(t + 0.01, (0.0, 0.0, 0.0), Q, arrival_s=t + 0.3)
    assert est.counters["rejected_late"] == 1


def test_freshness_is_judged_by_arrival_not_the_stamp():
    est = BodyEstimator(P)
    # Exposed at 10.0, arrived 0.2 s later (within max_latency_s): exposure age at
    # 10.25 is 0.25 s > stale_after_s, yet it arrived 0.05 s ago, so it is fresh.
    assert est.update(10.0, (1.0, 2.0, 3.0), Q, arrival_s=10.2)
    assert est.estimate(10.25).healthy
    assert est.estimate(10.25).age_s == pytest.approx(0.05)
    assert not est.estimate(10.31).healthy
    # An age that is negative (asked about a time before it arrived) is never healthy.
    assert not est.estimate(10.1).healthy


def test_seq_repeat_and_step_back_are_rejected_and_a_gap_is_noted():
    est = BodyEstimator(P)
    assert est.update(1.0, (0.0, 0.0, 0.0), Q, seq=100)
    assert not est.update(1.01, (0.0, 0.0, 0.0), Q, seq=100)
    assert not est.update(1.02, (0.0, 0.0, 0.0), Q, seq=99)
    assert est.counters["rejected_seq"] == 2
    assert est.update(1.03, (0.0, 0.0, 0.0), Q, seq=105)  # frames dropped: fine
    assert est.counters["seq_gaps"] == 1


def test_seq_far_ahead_cannot_lock_out_the_real_stream():
    # One plausible pose with seq 2^62 is taken; the real frames after it (seq far
    # below: what a restart looks like) re-acquire after a consistent run.
    est = BodyEstimator(P)
    t = feed_line(est, v=(0.0, 0.0, 0.0), n=60)
    assert est.update(t + 0.004, (0.0, 0.0, 0.0), Q, arrival_s=t + 0.004 + LAT, seq=2**62)
    got = [est.update(t + k / 120, (0.0, 0.0, 0.0), Q, arrival_s=t + k / 120 + LAT, seq=59 + k) for k in range(1, 6)]
    assert got == [False, False, True, True, True]
    assert est.counters["reinitialised"] == 1


def test_a_run_of_outliers_never_reinitialises_onto_them():
    # The old rule: five gated samples in a row re-initialised the filter on the outlier.
    est = BodyEstimator(P)
    t_last = feed_line(est, v=(0.0, 0.0, 0.0), n=100)
    for i in range(1, 50):
        t = t_last + i * 1e-3
        assert not est.update(t, (1.0, 0.0, 0.0), Q, arrival_s=t + LAT, seq=200 + i)
    assert est.counters["reinitialised"] == 0
    assert est.counters["rejected_jump"] == 49
    assert est.estimate(t_last + 0.05).position_m[0] == pytest.approx(0.0, abs=1e-9)


def test_jump_flood_at_1khz_is_gated_and_suspicious():
    # The tester's attack: a 5 m jump at 1 kHz for 2 s alongside the real 120 Hz stream.
    est = BodyEstimator(P)
    t0 = feed_line(est, v=(0.1, 0.0, 0.0), n=120)
    events = [(t0 + k / 120, "real", k) for k in range(1, 241)]
    events += [(t0 + k / 1000, "fake", k) for k in range(1, 2001)]
    worst = 0.0
    suspicious_at = None
    for t, kind, k in sorted(events):
        if kind == "real":
            est.update(t, (0.1 * t, 0.0, 0.0), Q, arrival_s=t + LAT, seq=119 + k)
        else:
            est.update(t, (0.1 * t + 5.0, 0.0, 0.0), Q, arrival_s=t + LAT, seq=10_000 + k)
        e = est.estimate(t + LAT)
        worst = max(worst, abs(e.position_m[0] - 0.1 * (t + LAT)))
        if suspicious_at is None and est.suspicious(t + LAT):
            suspicious_at = t - t0
    assert worst < P.gate_m
    assert est.counters["reinitialised"] == 0
    assert est.counters["rejected_jump"] >= 1900
    assert suspicious_at is not None and suspicious_at < 0.05  # 20 within 1 s at 1 kHz
    # Quiet again: after the window passes the body is no longer suspicious.
    assert not est.suspicious(t0 + 2.0 + 1.1)


def test_normal_outliers_do_not_make_a_body_suspicious():
    est = BodyEstimator(P)
    t = feed_line(est, v=(0.0, 0.0, 0.0), n=10)
    for i in range(P.reject_failsafe_count - 1):
        est.update(t + (i + 1) * 0.04, (0.3, 0.0, 0.0), Q)  # 19 marker swaps in 0.8 s
        est.update(t + (i + 1) * 0.04 + 0.01, (0.0, 0.0, 0.0), Q)
    assert not est.suspicious(t + 0.8)
    est.update(t + 0.9, (0.3, 0.0, 0.0), Q)
    assert est.suspicious(t + 0.9)


def test_reacquires_a_body_that_moved_while_unseen():
    est = BodyEstimator(P)
    t = feed_line(est, v=(0.0, 0.0, 0.0), n=60)
    # Occluded for 1 s, then seen 0.5 m away (it was carried: 0.5 m/s, plausible).
    ok = [est.update(t + 1.0 + k / 120, (0.5, 0.0, 0.0), Q, arrival_s=t + 1.0 + k / 120 + LAT) for k in range(5)]
    assert ok == [False, False, True, True, True]
    assert est.counters["reinitialised"] == 1
    e = est.estimate(t + 1.0 + 4 / 120 + LAT)
    assert e.healthy and e.position_m[0] == pytest.approx(0.5, abs=1e-6)


def test_reacquisition_rejects_candidates_beyond_the_bodys_reach():
    # 5 m away only 0.1 s after the last accepted sample: no body here moves 50 m/s.
    est = BodyEstimator(P)
    t = feed_line(est, v=(0.0, 0.0, 0.0), n=60)
    for k in range(20):
        assert not est.update(t + 0.1 + k / 120, (5.0, 0.0, 0.0), Q)
    assert est.counters["reinitialised"] == 0


def test_reacquisition_needs_candidates_consistent_with_each_other():
    est = BodyEstimator(P)
    t = feed_line(est, v=(0.0, 0.0, 0.0), n=60)
    # Alternating between two far-apart places (two marker sets): never one body's motion.
    for k in range(20):
        x = 2.0 if k % 2 else -2.0
        assert not est.update(t + 1.0 + k / 120, (x, 0.0, 0.0), Q)
    assert est.counters["reinitialised"] == 0


def test_a_wrong_first_sample_is_left_behind():
    est = BodyEstimator(P)
    assert est.update(0.0, (0.3, 0.0, 0.0), Q)  # an outlier happened to come first
    ok = [est.update(k / 120, (0.0, 0.0, 0.0), Q) for k in range(1, 8)]
    # 0.3 m is beyond reach (max_speed * elapsed + gate) until k = 4; three from there.
    assert ok == [False] * 5 + [True, True]
    assert est.counters["reinitialised"] == 1
    assert est.estimate(7 / 120).position_m[0] == pytest.approx(0.0, abs=1e-9)


def test_velocity_never_exceeds_the_bodys_speed():
    # Sub-gate steps at 1 us spacing would make beta * r / dt enormous.
    est = BodyEstimator(P)
    assert est.update(0.0, (0.0, 0.0, 0.0), Q)
    for k in range(1, 10):
        est.update(k * 1e-6, (0.0, 0.0, 0.0 if k % 2 else 1e-6 * P.max_speed_mps * 0.9), Q)
    v = est.estimate(1e-5).velocity_mps
    assert math.sqrt(sum(c * c for c in v)) <= P.max_speed_mps + 1e-9


def test_counters_name_every_reason():
    est = BodyEstimator(P)
    assert set(est.counters) >= {
        "accepted", "rejected_future", "rejected_late", "rejected_seq",
        "rejected_jump", "rejected_invalid", "reinitialised",
    }


def test_absurd_times_are_invalid_and_never_give_a_non_finite_healthy_pose():
    """Found by the property test (CI): stamps near the float maximum made x + v dt NaN
    while the estimate still said healthy."""
    e = BodyEstimator(P)
    assert e.update(1.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), arrival_s=1.008)
    huge = 1.7976931348623143e308
    assert not e.update(huge, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), arrival_s=huge)
    assert not e.update(-1.5e293, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), arrival_s=-1.5e293)
    assert e.counters["rejected_invalid"] == 2
    for t in (1.01, huge, -huge):
        est = e.estimate(t)
        assert not est.healthy or all(math.isfinite(v) for v in est.position_m)
