"""Mocap fusion: alpha-beta filter, outlier gate, staleness, prediction."""

import math

import numpy as np
import pytest

from gcs.core.estimation import BodyEstimator, EstimatorParams
from gcs.core.frames import quat_from_euler

P = EstimatorParams(position_gain=0.5, velocity_gain=0.1, gate_m=0.15, stale_after_s=0.1)


def feed_line(est, v=(0.3, -0.1, 0.0), n=600, rate=120.0, noise=0.0, yaw_rate=0.0, seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        t = i / rate
        pos = tuple(v[j] * t + noise * rng.standard_normal() for j in range(3))
        est.update(t, pos, quat_from_euler(0.0, 0.0, yaw_rate * t))
    return (n - 1) / rate


def test_constant_velocity_converges():
    est = BodyEstimator(P)
    t_last = feed_line(est, yaw_rate=0.5)
    e = est.estimate(t_last)
    assert e.velocity_mps == pytest.approx((0.3, -0.1, 0.0), abs=1e-3)
    assert e.yaw_rate_radps == pytest.approx(0.5, abs=1e-3)
    assert e.healthy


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
        est.update(t, (0.001 * np.random.default_rng(i).standard_normal(), 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
        if i > 200:
            rng_v.append(est.estimate(t).velocity_mps[0])
    # 1 mm noise differentiated at 120 Hz would be ~0.17 m/s; the filter keeps it small.
    assert float(np.std(rng_v)) < 0.03


def test_outlier_is_gated_then_reinit_after_a_run():
    est = BodyEstimator(P)
    t_last = feed_line(est, v=(0.0, 0.0, 0.0), n=100)
    q = (1.0, 0.0, 0.0, 0.0)
    assert not est.update(t_last + 1 / 120, (0.3, 0.0, 0.0), q)
    assert est.estimate(t_last + 1 / 120).position_m[0] == pytest.approx(0.0, abs=1e-9)
    # A real jump (the body was moved): after a run of gated samples it re-initialises.
    for i in range(2, 8):
        est.update(t_last + i / 120, (1.0, 0.0, 0.0), q)
    assert est.reinitialised == 1
    assert est.estimate(t_last + 8 / 120).position_m[0] == pytest.approx(1.0, abs=1e-6)


def test_stale_invalid_and_out_of_order():
    est = BodyEstimator(P)
    assert not est.estimate(0.0).healthy
    assert math.isinf(est.estimate(0.0).age_s)
    q = (1.0, 0.0, 0.0, 0.0)
    assert est.update(1.0, (0.0, 0.0, 0.0), q)
    assert not est.update(0.99, (0.0, 0.0, 0.0), q)  # late frame
    assert not est.update(1.01, (math.nan, 0.0, 0.0), q)
    assert not est.update(1.02, (0.0, 0.0, 0.0), q, tracking_valid=False)
    assert est.estimate(1.05).healthy
    assert not est.estimate(1.2).healthy
