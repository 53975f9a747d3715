"""The simulated UGV plant, eq. 1 plus actuators (vehicles_sim.models.bicycle)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from vehicles_sim.models.bicycle import Bicycle, BicycleParams

DT = 0.01


def _run(car: Bicycle, seconds: float, *, speed: float, steer: float) -> None:
    for _ in range(round(seconds / DT)):
        car.step(DT, speed_cmd_mps=speed, steer_cmd_rad=steer)


def test_straight_drive_covers_v_times_t() -> None:
    p = BicycleParams()
    car = Bicycle(p, x_m=1.0, y_m=2.0, yaw_rad=math.pi / 2)
    _run(car, 3.0, speed=1.0, steer=0.0)  # settle: 20 drive time constants
    # Fixed point of the discrete lag: (g u - v)(1 - exp(-dt/tau)) = f dt, i.e. about
    # g u - f tau = 0.9 - 0.0075 for small dt.
    lag = 1.0 - math.exp(-DT / p.drive_time_constant_s)
    v_ss = p.drive_gain * 1.0 - p.rolling_friction_mps2 * DT / lag
    assert v_ss == pytest.approx(0.9 - 0.0075, abs=5e-4)
    assert car.speed_mps == pytest.approx(v_ss, abs=1e-6)
    y0 = car.y_m
    _run(car, 2.0, speed=1.0, steer=0.0)
    assert car.y_m - y0 == pytest.approx(v_ss * 2.0, abs=1e-6)
    assert car.x_m == pytest.approx(1.0, abs=1e-12)
    assert car.yaw_rad == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("steer", [0.3, -0.2])
def test_constant_steer_drives_a_circle_of_radius_l_over_tan_delta(steer: float) -> None:
    car = Bicycle(BicycleParams())
    _run(car, 2.0, speed=0.5, steer=steer)  # steering and speed settled
    radius = 0.256 / math.tan(abs(steer))
    side = math.copysign(1.0, steer)  # centre to the left for a left turn

    def centre() -> tuple[float, float]:
        return (
            car.x_m - side * radius * math.sin(car.yaw_rad),
            car.y_m + side * radius * math.cos(car.yaw_rad),
        )

    c0 = centre()
    points = []
    for _ in range(300):
        car.step(DT, speed_cmd_mps=0.5, steer_cmd_rad=steer)
        points.append((car.x_m, car.y_m))
        # Exact arc integration: the turning centre does not drift at all.
        assert centre() == pytest.approx(c0, abs=1e-9)
    assert all(math.hypot(x - c0[0], y - c0[1]) == pytest.approx(radius, abs=1e-9) for x, y in points)
    assert car.yaw_rate_radps == pytest.approx(car.speed_mps * math.tan(steer) / 0.256)


def test_commands_are_clipped_to_the_limits() -> None:
    p = BicycleParams()
    car = Bicycle(p)
    last_steer = last_speed = 0.0
    for _ in range(500):
        car.step(DT, speed_cmd_mps=10.0, steer_cmd_rad=2.0)
        assert car.steer_rad - last_steer <= p.steer_rate_limit_radps * DT + 1e-12
        assert car.speed_mps - last_speed <= p.accel_max_mps2 * DT + 1e-12
        assert car.steer_rad <= p.steer_limit_rad
        last_steer, last_speed = car.steer_rad, car.speed_mps
    assert car.steer_rad == pytest.approx(p.steer_limit_rad)
    assert car.speed_mps <= p.drive_gain * p.speed_max_mps
    assert car.speed_mps == pytest.approx(p.drive_gain * p.speed_max_mps, abs=0.01)
    # The first step from rest is slew-limited: 3 rad/s * 10 ms, not the lag's jump.
    fresh = Bicycle(p)
    fresh.step(DT, speed_cmd_mps=0.0, steer_cmd_rad=0.5)
    assert fresh.steer_rad == pytest.approx(p.steer_rate_limit_radps * DT)


def test_friction_stops_the_car_without_reversing() -> None:
    car = Bicycle(BicycleParams(drive_time_constant_s=2.0, rolling_friction_mps2=0.02))
    _run(car, 30.0, speed=0.4, steer=0.0)
    assert car.speed_mps > 0.3  # ~ 0.9 * 0.4 - 0.02 * 2
    speeds = []
    for _ in range(2000):
        car.step(DT, speed_cmd_mps=0.0, steer_cmd_rad=0.0)
        speeds.append(car.speed_mps)
    assert min(speeds) == 0.0 and speeds[-1] == 0.0
    assert all(a >= b for a, b in zip(speeds, speeds[1:]))  # monotone down to rest


def test_nan_commands_keep_the_state_finite() -> None:
    car = Bicycle(BicycleParams())
    _run(car, 1.0, speed=0.5, steer=0.2)
    steer_before = car.steer_rad
    for _ in range(200):
        car.step(DT, speed_cmd_mps=math.nan, steer_cmd_rad=math.nan)
    state = car.snapshot()
    assert all(math.isfinite(v) for v in dataclasses.astuple(state))
    assert car.steer_rad == pytest.approx(steer_before, abs=1e-3)  # NaN steer holds the last one
    assert car.speed_mps < 0.05  # NaN speed means stop
    car.step(DT, speed_cmd_mps=math.inf, steer_cmd_rad=-math.inf)
    assert all(math.isfinite(v) for v in dataclasses.astuple(car.snapshot()))
    with pytest.raises(ValueError, match="dt_s"):
        car.step(math.nan, speed_cmd_mps=0.0, steer_cmd_rad=0.0)


def test_yaw_stays_wrapped_and_snapshot_is_a_frozen_copy() -> None:
    assert Bicycle(BicycleParams(), yaw_rad=-math.pi).yaw_rad == math.pi
    assert Bicycle(BicycleParams(), yaw_rad=3 * math.pi + 0.1).yaw_rad == pytest.approx(-math.pi + 0.1)
    car = Bicycle(BicycleParams())
    for _ in range(2000):  # several full circles
        car.step(DT, speed_cmd_mps=1.0, steer_cmd_rad=0.5)
        assert -math.pi < car.yaw_rad <= math.pi
    snap = car.snapshot()
    assert (snap.x_m, snap.y_m, snap.yaw_rad, snap.speed_mps) == (car.x_m, car.y_m, car.yaw_rad, car.speed_mps)
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.x_m = 0.0  # type: ignore[misc]
    car.step(DT, speed_cmd_mps=1.0, steer_cmd_rad=0.5)
    assert snap.x_m != car.x_m


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="wheelbase_m"):
        BicycleParams(wheelbase_m=0.0)
    with pytest.raises(ValueError, match="steer_limit_rad"):
        BicycleParams(steer_limit_rad=1.6)
