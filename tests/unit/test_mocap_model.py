"""The OptiTrack-like mocap model: noise level, latency window, dropouts, determinism."""

import dataclasses
import numpy as np
import pytest

from vehicles_sim.models.mocap import MocapModel, MocapParams

P = MocapParams(
    rate_hz=120.0,
    position_noise_m=0.001,
    attitude_noise_rad=0.0,
    latency_s=0.008,
    jitter_s=0.002,
    dropout_probability=0.05,
    outlier_probability=0.0,
    outlier_m=0.3,
)


def run(seed, n=4000, params=P):
    m = MocapModel(params, rng=np.random.default_rng(seed))
    out = [m.sample("b", i / 120.0, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0)) for i in range(n)]
    return m, out


def test_noise_latency_dropouts():
    m, out = run(1)
    got = [s for s in out if s is not None]
    assert m.dropped == len(out) - len(got)
    assert 0.03 < m.dropped / len(out) < 0.07
    x = np.array([s.position_m[0] for s in got])
    assert np.std(x) == pytest.approx(0.001, rel=0.1)
    lat = np.array([s.t_arrival_s - s.t_exposure_s for s in got])
    assert lat.min() >= 0.008 and lat.max() <= 0.010
    assert all(s.quaternion_wxyz == pytest.approx((1.0, 0.0, 0.0, 0.0)) for s in got[:10])


def test_same_seed_same_samples_and_outliers():
    _, a = run(5, n=500)
    _, b = run(5, n=500)
    assert a == b
    params = dataclasses.replace(P, outlier_probability=0.5, dropout_probability=0.0)
    m, out = run(2, n=400, params=params)
    far = sum(1 for s in out if abs(s.position_m[0] - 1.0) > 0.2)
    assert far == m.outliers and 150 < far < 250
