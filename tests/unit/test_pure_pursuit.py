"""Pure pursuit, eq. 22 (gcs.core.control.pure_pursuit), open loop and closed on the bicycle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core.control.pure_pursuit import PurePursuit, PurePursuitParams
from gcs.core.control.speed import SpeedPI, SpeedPIParams, along_track_speed
from gcs.core.control.trajectory import DEFAULT_WAYPOINTS_M, Path, SpeedProfile
from vehicles_sim.models.bicycle import Bicycle, BicycleParams

L = 0.256  # QCar wheelbase


def _straight(length_m: float = 10.0, spacing_m: float = 0.01) -> Path:
    return Path.from_waypoints([(0.0, 0.0), (length_m, 0.0)], spacing_m=spacing_m)


def _fixed_lookahead(ld_m: float, **kw: float) -> PurePursuitParams:
    return PurePursuitParams(lookahead_gain_s=0.0, lookahead_min_m=ld_m, lookahead_max_m=ld_m, **kw)


def test_on_the_line_and_aligned_steers_zero_and_aims_ld_ahead() -> None:
    pp = PurePursuit(_fixed_lookahead(0.4), _straight())
    cmd = pp.update(0.0, x_m=2.0, y_m=0.0, yaw_rad=0.0, speed_mps=1.0)
    assert cmd.steer_rad == 0.0
    assert (cmd.target_x_m, cmd.target_y_m) == pytest.approx((2.4, 0.0), abs=1e-12)
    assert cmd.s_closest_m == pytest.approx(2.0) and cmd.lateral_m == 0.0 and cmd.valid


def test_right_of_the_path_steers_left_and_left_steers_right() -> None:
    pp = PurePursuit(_fixed_lookahead(0.5), _straight())
    right = pp.update(0.0, x_m=2.0, y_m=-0.1, yaw_rad=0.0, speed_mps=1.0)
    pp.reset()
    left = pp.update(0.0, x_m=2.0, y_m=0.1, yaw_rad=0.0, speed_mps=1.0)
    assert right.steer_rad > 0.0 and right.lateral_m == pytest.approx(-0.1)
    assert left.steer_rad == pytest.approx(-right.steer_rad)
    # Hand check of eq. 22: target at (2 + sqrt(0.25 - 0.01), 0), sin(alpha) = 0.1 / 0.5.
    assert right.target_x_m == pytest.approx(2.0 + math.sqrt(0.24), abs=1e-12)
    assert right.steer_rad == pytest.approx(math.atan(2 * L * 0.2 / 0.5), abs=1e-12)


@pytest.mark.parametrize("radius_m", [1.0, 2.0])
def test_on_a_circle_steers_the_circle_curvature(radius_m: float) -> None:
    angles = np.linspace(0.0, math.pi, 60)
    path = Path.from_waypoints([(radius_m * math.cos(a), radius_m * math.sin(a)) for a in angles])
    pp = PurePursuit(_fixed_lookahead(0.15), path)
    a = 0.4 * math.pi
    cmd = pp.update(0.0, x_m=radius_m * math.cos(a), y_m=radius_m * math.sin(a), yaw_rad=a + math.pi / 2, speed_mps=0.5)
    assert cmd.steer_rad == pytest.approx(math.atan(L / radius_m), abs=2e-3)


def test_target_is_the_exact_circle_intersection_ahead() -> None:
    # Coarse vertices (0.3 m): the target must still lie exactly on the circle,
    # between vertices, and ahead of the car rather than behind it.
    path = Path.from_waypoints([(0.0, 0.0), (3.0, 0.0)], spacing_m=0.3)
    pp = PurePursuit(_fixed_lookahead(0.35), path)
    cmd = pp.update(0.0, x_m=1.0, y_m=0.2, yaw_rad=0.0, speed_mps=0.0)
    assert math.hypot(cmd.target_x_m - 1.0, cmd.target_y_m - 0.2) == pytest.approx(0.35, abs=1e-12)
    assert cmd.target_x_m == pytest.approx(1.0 + math.sqrt(0.35**2 - 0.2**2), abs=1e-12)
    assert cmd.target_y_m == pytest.approx(0.0, abs=1e-15)


def test_lookahead_grows_with_speed_and_is_clamped() -> None:
    params = PurePursuitParams(lookahead_gain_s=0.5, lookahead_min_m=0.2, lookahead_max_m=0.6)
    pp = PurePursuit(params, _straight())
    for v, expected in ((0.0, 0.2), (0.4, 0.4), (-0.4, 0.4), (3.0, 0.6)):
        cmd = pp.update(0.0, x_m=1.0, y_m=0.0, yaw_rad=0.0, speed_mps=v)
        assert cmd.lookahead_m == pytest.approx(expected)
        assert cmd.target_x_m == pytest.approx(1.0 + expected)


def test_steering_is_clipped_to_the_limit() -> None:
    pp = PurePursuit(_fixed_lookahead(0.2), _straight())
    cmd = pp.update(0.0, x_m=1.0, y_m=-0.15, yaw_rad=0.0, speed_mps=0.5)
    assert math.atan(2 * L * (0.15 / 0.2) / 0.2) > 0.5  # eq. 22 asks for more...
    assert cmd.steer_rad == 0.5  # ...and gets the limit


def test_far_from_the_path_aims_at_the_closest_point() -> None:
    pp = PurePursuit(_fixed_lookahead(0.3), _straight())
    cmd = pp.update(0.0, x_m=2.0, y_m=-1.0, yaw_rad=0.0, speed_mps=0.5)
    assert (cmd.target_x_m, cmd.target_y_m) == pytest.approx((2.0, 0.0))
    # Eq. 22 with the 1 m distance to that point and alpha = 90 deg: an arc of radius 0.5 m.
    assert cmd.steer_rad == pytest.approx(math.atan(2 * L * 1.0 / 1.0))


def test_target_behind_turns_hard_towards_it() -> None:
    # Facing backwards along the path: eq. 22 with sin(alpha) ~ 0 would drive away.
    pp = PurePursuit(_fixed_lookahead(0.3), _straight())
    cmd = pp.update(0.0, x_m=2.0, y_m=-0.05, yaw_rad=math.pi - 0.1, speed_mps=0.5)
    assert cmd.target_x_m > 2.0  # still the point ahead along the path
    assert cmd.steer_rad == -0.5  # target is to the car's right-behind: full right


def test_near_the_end_the_target_lies_on_the_extended_tangent() -> None:
    path = Path.from_waypoints(DEFAULT_WAYPOINTS_M)
    end_x, end_y = path.point_at(path.length_m)
    heading = path.heading_at(path.length_m)
    pp = PurePursuit(_fixed_lookahead(0.4), path)
    # 0.1 m before the end, 0.02 m left of the path.
    bx, by = path.point_at(path.length_m - 0.1)
    hb = path.heading_at(path.length_m - 0.1)
    x, y = bx - 0.02 * math.sin(hb), by + 0.02 * math.cos(hb)
    for car in ((x, y), (end_x + 0.2 * math.cos(heading), end_y + 0.2 * math.sin(heading))):
        cmd = pp.update(0.0, x_m=car[0], y_m=car[1], yaw_rad=heading, speed_mps=0.3)
        dx, dy = cmd.target_x_m - end_x, cmd.target_y_m - end_y
        along = dx * math.cos(heading) + dy * math.sin(heading)
        across = -dx * math.sin(heading) + dy * math.cos(heading)
        assert along > 0.2  # beyond the end...
        assert across == pytest.approx(0.0, abs=1e-5)  # ...on the final tangent (last 1 cm chord)
        assert math.hypot(cmd.target_x_m - car[0], cmd.target_y_m - car[1]) == pytest.approx(0.4)
    assert cmd.steer_rad == pytest.approx(0.0, abs=1e-4)  # on the extension, aligned: straight


def test_non_finite_input_gives_zero_steer_and_keeps_working() -> None:
    pp = PurePursuit(_fixed_lookahead(0.3), _straight())
    pp.update(0.0, x_m=1.0, y_m=-0.1, yaw_rad=0.0, speed_mps=0.5)
    for bad in ({"x_m": math.nan}, {"yaw_rad": math.inf}, {"speed_mps": math.nan}):
        kwargs = {"x_m": 1.0, "y_m": -0.1, "yaw_rad": 0.0, "speed_mps": 0.5} | bad
        cmd = pp.update(0.0, **kwargs)
        assert cmd.steer_rad == 0.0 and not cmd.valid
    cmd = pp.update(0.0, x_m=1.01, y_m=-0.1, yaw_rad=0.0, speed_mps=0.5)
    assert cmd.valid and cmd.steer_rad > 0.0


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="lookahead_max_m"):
        PurePursuitParams(lookahead_min_m=0.5, lookahead_max_m=0.4)
    with pytest.raises(ValueError, match="steer_limit_rad"):
        PurePursuitParams(steer_limit_rad=2.0)


# --------------------------------------------------------------------------- closed loop


def test_closed_loop_converges_onto_a_straight_line_from_an_offset() -> None:
    path = _straight(8.0)
    car = Bicycle(BicycleParams(), x_m=0.0, y_m=-0.3, yaw_rad=0.0)
    pp = PurePursuit(PurePursuitParams(), path)
    dt = 0.01
    lateral = []
    while car.x_m < 6.0:
        cmd = pp.update(0.0, x_m=car.x_m, y_m=car.y_m, yaw_rad=car.yaw_rad, speed_mps=car.speed_mps)
        car.step(dt, speed_cmd_mps=0.8, steer_cmd_rad=cmd.steer_rad)
        lateral.append((car.x_m, cmd.lateral_m))
    late = [abs(lat) for x, lat in lateral if x > 3.0]
    assert max(late) < 0.01
    # It approaches from the right without overshooting much to the left.
    assert max(lat for _, lat in lateral) < 0.03


def _follow(path: Path, profile: SpeedProfile, *, extra_s: float = 2.0) -> dict[str, float]:
    """The UGV loop as the station runs it: pure pursuit + along-track + PI, 100 Hz."""
    pi_params = SpeedPIParams()
    pp = PurePursuit(PurePursuitParams(), path)
    pi = SpeedPI(pi_params)
    x0, y0 = path.point_at(0.0)
    car = Bicycle(BicycleParams(), x_m=x0, y_m=y0, yaw_rad=path.heading_at(0.0))
    dt = 0.01
    lat_max = lon_max = 0.0
    for k in range(int((profile.duration_s + extra_s) / dt)):
        t = k * dt
        ref = profile.reference_at(t)
        cmd = pp.update(t, x_m=car.x_m, y_m=car.y_m, yaw_rad=car.yaw_rad, speed_mps=car.speed_mps)
        v_d = along_track_speed(
            ref.speed_mps, ref.s_m, cmd.s_closest_m,
            k_s_per_s=pi_params.k_s_per_s, max_correction_mps=pi_params.along_track_max_mps,
        )  # fmt: skip
        u = pi.update(dt, v_desired_mps=v_d, v_measured_mps=car.speed_mps)
        car.step(dt, speed_cmd_mps=u, steer_cmd_rad=cmd.steer_rad)
        lat_max = max(lat_max, abs(cmd.lateral_m))
        lon_max = max(lon_max, abs(ref.s_m - cmd.s_closest_m))
    end_x, end_y = path.point_at(path.length_m)
    return {
        "lateral_max_m": lat_max,
        "longitudinal_max_m": lon_max,
        "end_miss_m": math.hypot(car.x_m - end_x, car.y_m - end_y),
        "final_speed_mps": car.speed_mps,
    }


def test_closed_loop_follows_the_default_scenario_within_3_cm() -> None:
    path = Path.from_waypoints(DEFAULT_WAYPOINTS_M)
    profile = SpeedProfile.plan(path, speed_max_mps=1.0, accel_max_mps2=1.0, lateral_accel_max_mps2=1.0)
    result = _follow(path, profile)
    assert result["lateral_max_m"] < 0.03
    assert result["longitudinal_max_m"] < 0.05  # the paper reports < 0.1 m (Fig. 9)
    assert result["end_miss_m"] < 0.05
    assert result["final_speed_mps"] == 0.0
