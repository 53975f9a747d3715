"""Feedforward + PI speed control, eq. 23 (gcs.core.control.speed)."""

from __future__ import annotations

import math

import pytest

from gcs.core.control.speed import SpeedPI, SpeedPIParams, along_track_speed
from vehicles_sim.models.bicycle import Bicycle, BicycleParams


def test_feedforward_only_is_kf_times_the_desired_speed() -> None:
    pi = SpeedPI(SpeedPIParams(kf=1.1, kp=0.0, ki=0.0, u_min_mps=-2.0, u_max_mps=2.0))
    for v_d, v in ((0.0, 0.3), (0.5, 0.1), (-0.4, 0.2), (1.2, 1.2)):
        assert pi.update(0.01, v_desired_mps=v_d, v_measured_mps=v) == pytest.approx(1.1 * v_d)
    assert pi.update(0.01, v_desired_mps=5.0, v_measured_mps=0.0) == 2.0  # clipped


def test_pi_terms_by_hand() -> None:
    pi = SpeedPI(SpeedPIParams(kf=1.0, kp=0.5, ki=2.0, u_min_mps=-5.0, u_max_mps=5.0))
    u1 = pi.update(0.1, v_desired_mps=1.0, v_measured_mps=0.6)  # e = 0.4, integral 0.04
    assert u1 == pytest.approx(1.0 + 0.5 * 0.4 + 2.0 * 0.04)
    u2 = pi.update(0.1, v_desired_mps=1.0, v_measured_mps=0.8)  # e = 0.2, integral 0.06
    assert u2 == pytest.approx(1.0 + 0.5 * 0.2 + 2.0 * 0.06)
    assert pi.integral_m == pytest.approx(0.06)
    pi.reset()
    assert pi.integral_m == 0.0


def _drive(params: SpeedPIParams, v_d: float, seconds: float) -> float:
    car = Bicycle(BicycleParams())  # drive_gain 0.9 and rolling friction
    pi = SpeedPI(params)
    dt = 0.01
    for _ in range(int(seconds / dt)):
        u = pi.update(dt, v_desired_mps=v_d, v_measured_mps=car.speed_mps)
        car.step(dt, speed_cmd_mps=u, steer_cmd_rad=0.0)
    return car.speed_mps


def test_integral_removes_the_steady_state_error_of_a_lossy_drive() -> None:
    with_i = _drive(SpeedPIParams(), 0.6, 8.0)
    p_only = _drive(SpeedPIParams(ki=0.0), 0.6, 8.0)
    assert with_i == pytest.approx(0.6, abs=1e-3)
    # Without it the 0.9 drive gain leaves a clear deficit (~ 0.6 * 0.1 / (0.9 * 1.8)).
    assert 0.6 - p_only > 0.02


def _naive_pi(params: SpeedPIParams):  # type: ignore[no-untyped-def]
    """Eq. 23 with a plain integrator and the same output clipping: the baseline."""
    integral = 0.0

    def update(dt_s: float, v_d: float, v: float) -> float:
        nonlocal integral
        e = v_d - v
        integral += e * dt_s
        u = params.kf * v_d + params.kp * e + params.ki * integral
        return min(max(u, params.u_min_mps), params.u_max_mps)

    return update


def test_anti_windup_leaves_saturation_promptly_when_the_error_flips() -> None:
    params = SpeedPIParams(kf=1.0, kp=0.8, ki=4.0, u_min_mps=0.0, u_max_mps=1.0)
    pi = SpeedPI(params)
    naive = _naive_pi(params)
    dt = 0.01
    # 1 s stuck (wheel against a kerb): wants 0.9 m/s, measures 0 -> saturated at 1.0.
    for _ in range(100):
        assert pi.update(dt, v_desired_mps=0.9, v_measured_mps=0.0) == 1.0
        assert naive(dt, 0.9, 0.0) == 1.0
    # Released: now it overshoots, the error flips sign.
    ticks_pi = ticks_naive = None
    for k in range(1, 2000):
        if ticks_pi is None and pi.update(dt, v_desired_mps=0.9, v_measured_mps=1.1) < 1.0:
            ticks_pi = k
        if ticks_naive is None and naive(dt, 0.9, 1.1) < 1.0:
            ticks_naive = k
    assert ticks_pi is not None and ticks_pi <= 2
    # The naive integrator holds 0.9 m of windup, unwound at 0.2 m/s: about 4 s.
    assert ticks_naive is not None and ticks_naive > 300
    # The held integral is what it was when saturation began (the first tick).
    assert pi.integral_m < 0.02


def test_integrator_still_unwinds_while_saturated_if_the_error_helps() -> None:
    params = SpeedPIParams(kf=1.0, kp=0.0, ki=1.0, u_min_mps=0.0, u_max_mps=1.0)
    pi = SpeedPI(params)
    for _ in range(100):
        pi.update(0.01, v_desired_mps=0.5, v_measured_mps=0.0)  # integral 0.5, u = 1.0
    before = pi.integral_m
    # Desired 2.0 saturates high, but the error is negative: integration must continue.
    pi.update(0.01, v_desired_mps=2.0, v_measured_mps=2.5)
    assert pi.integral_m == pytest.approx(before - 0.005)


def test_non_finite_inputs_hold_the_integrator_and_output_zero() -> None:
    pi = SpeedPI(SpeedPIParams())
    pi.update(0.01, v_desired_mps=0.5, v_measured_mps=0.3)
    held = pi.integral_m
    assert pi.update(0.01, v_desired_mps=math.nan, v_measured_mps=0.3) == 0.0
    assert pi.update(0.01, v_desired_mps=0.5, v_measured_mps=math.inf) == 0.0
    assert pi.update(math.nan, v_desired_mps=0.5, v_measured_mps=0.3) == 0.0
    assert pi.integral_m == held
    with pytest.raises(ValueError, match="dt_s"):
        pi.update(-0.01, v_desired_mps=0.5, v_measured_mps=0.3)


def test_along_track_correction_is_bounded_and_never_reverses() -> None:
    kw = {"k_s_per_s": 2.0, "max_correction_mps": 0.3}
    assert along_track_speed(0.5, 1.0, 0.95, **kw) == pytest.approx(0.6)  # behind: speed up
    assert along_track_speed(0.5, 1.0, 1.05, **kw) == pytest.approx(0.4)  # ahead: slow down
    assert along_track_speed(0.5, 1.0, 0.0, **kw) == pytest.approx(0.8)  # bounded
    assert along_track_speed(0.1, 1.0, 1.5, **kw) == 0.0  # never negative
    assert along_track_speed(0.5, 1.0, math.nan, **kw) == 0.5  # no correction from NaN


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="u_min_mps < u_max_mps"):
        SpeedPIParams(u_min_mps=1.0, u_max_mps=1.0)
    with pytest.raises(ValueError, match="ki"):
        SpeedPIParams(ki=-1.0)
