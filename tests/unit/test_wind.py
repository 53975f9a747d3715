"""Wind model: Gauss-Markov gust statistics, determinism, calm case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicles_sim.models.wind import WindModel, WindParams

GUSTY = WindParams(mean_mps=(2.0, -1.0, 0.0), gust_std_mps=(0.8, 0.5, 0.2), gust_time_constant_s=1.5)


def sample(params: WindParams, dt_s: float, n: int, seed: int = 1) -> np.ndarray:
    model = WindModel(params, rng=np.random.default_rng(seed))
    return np.array([model.step(dt_s) for _ in range(n)])


def test_stationary_mean_and_std():
    # 5000 s is ~1700 correlation times: the std estimate is good to ~2 %.
    w = sample(GUSTY, 0.1, 50_000)
    np.testing.assert_allclose(w.std(axis=0), GUSTY.gust_std_mps, rtol=0.10)
    np.testing.assert_allclose(w.mean(axis=0), GUSTY.mean_mps, atol=0.1)
    # Axes are independent.
    corr = np.corrcoef(w.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 0.1)


def test_std_does_not_depend_on_the_step():
    # Exact discretisation: a coarse step keeps the stationary std.
    w = sample(GUSTY, 1.0, 20_000, seed=2)
    np.testing.assert_allclose(w.std(axis=0), GUSTY.gust_std_mps, rtol=0.10)


def test_correlation_time():
    dt, tau = 0.1, GUSTY.gust_time_constant_s
    g = sample(GUSTY, dt, 50_000)[:, 0] - GUSTY.mean_mps[0]
    g = g - g.mean()

    def autocorr(lag: int) -> float:
        return float(np.dot(g[:-lag], g[lag:]) / np.dot(g, g))

    # Lag one step: rho = exp(-dt/tau), so tau = -dt / ln(rho).
    tau_est = -dt / math.log(autocorr(1))
    assert tau_est == pytest.approx(tau, rel=0.10)
    # One correlation time apart the correlation has fallen to 1/e.
    assert autocorr(round(tau / dt)) == pytest.approx(math.exp(-1.0), abs=0.06)


def test_same_seed_same_sequence_and_other_seed_differs():
    a = sample(GUSTY, 0.002, 20_000, seed=42)  # crosses a block refill
    b = sample(GUSTY, 0.002, 20_000, seed=42)
    c = sample(GUSTY, 0.002, 20_000, seed=43)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_zero_std_returns_the_mean_exactly_and_draws_nothing():
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    model = WindModel(WindParams(mean_mps=(1.5, -0.25, 0.1)), rng=rng)
    for _ in range(1000):
        assert model.step(0.002) == (1.5, -0.25, 0.1)
    assert rng.bit_generator.state == before


def test_axis_with_zero_std_stays_at_its_mean():
    params = WindParams(mean_mps=(0.0, 3.0, 0.0), gust_std_mps=(0.5, 0.0, 0.0))
    w = sample(params, 0.01, 2000)
    assert np.all(w[:, 1] == 3.0) and np.all(w[:, 2] == 0.0)
    assert w[:, 0].std() > 0.1


def test_wind_mps_reads_without_advancing():
    model = WindModel(GUSTY, rng=np.random.default_rng(0))
    now = model.step(0.01)
    assert model.wind_mps == now == model.wind_mps


@pytest.mark.parametrize(
    "kwargs",
    [{"gust_std_mps": (0.1, -0.1, 0.0)}, {"gust_time_constant_s": 0.0}, {"mean_mps": (math.nan, 0.0, 0.0)}],
)
def test_invalid_params_rejected(kwargs):
    with pytest.raises(ValueError):
        WindParams(**kwargs)
