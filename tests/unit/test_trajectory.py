"""Path geometry, projection and the speed profile (gcs.core.control.trajectory)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core.control.trajectory import DEFAULT_WAYPOINTS_M, Path, SpeedProfile


def _circle_waypoints(radius_m: float, sweep_rad: float, n: int) -> list[tuple[float, float]]:
    """Points on a counter-clockwise circle centred at the origin, starting at (R, 0)."""
    return [
        (radius_m * math.cos(a), radius_m * math.sin(a)) for a in np.linspace(0.0, sweep_rad, n)
    ]


# --------------------------------------------------------------------------- Path


def test_two_waypoints_give_an_exact_straight_line() -> None:
    path = Path.from_waypoints([(1.0, 2.0), (4.0, 6.0)], spacing_m=0.1)
    assert path.length_m == pytest.approx(5.0, abs=1e-12)
    heading = math.atan2(4.0, 3.0)
    for s in (0.0, 1.234, 5.0):
        assert path.heading_at(s) == pytest.approx(heading, abs=1e-12)
        assert path.curvature_at(s) == 0.0
    assert path.point_at(2.5) == pytest.approx((2.5, 4.0), abs=1e-12)
    # Clamped outside [0, length].
    assert path.point_at(-1.0) == pytest.approx((1.0, 2.0))
    assert path.point_at(99.0) == pytest.approx((4.0, 6.0))
    # Resampled at no more than the requested spacing.
    assert np.max(np.diff(path.s_m)) <= 0.1 + 1e-12


def test_lateral_is_positive_left_and_negative_right() -> None:
    path = Path.from_waypoints([(0.0, 0.0), (10.0, 0.0)])  # heading +x: left is +y
    left = path.project(3.0, 0.4)
    right = path.project(3.0, -0.25)
    assert left.lateral_m == pytest.approx(0.4)
    assert right.lateral_m == pytest.approx(-0.25)
    assert left.s_m == pytest.approx(3.0) and right.s_m == pytest.approx(3.0)
    # Reversed direction flips the sign for the same point.
    back = Path.from_waypoints([(10.0, 0.0), (0.0, 0.0)])
    assert back.project(3.0, 0.4).lateral_m == pytest.approx(-0.4)
    assert back.project(3.0, 0.4).s_m == pytest.approx(7.0)


def test_project_is_continuous_not_snapped_to_vertices() -> None:
    # Vertices every 0.5 m; the projection must still land between them.
    path = Path.from_waypoints([(0.0, 0.0), (2.0, 0.0)], spacing_m=0.5)
    assert path.s_m.size == 5
    proj = path.project(0.37, 0.1)
    assert proj.s_m == pytest.approx(0.37, abs=1e-12)
    assert (proj.x_m, proj.y_m) == pytest.approx((0.37, 0.0))
    assert proj.index == 0
    # Sliding the query point along the path moves s smoothly (no jumps).
    s_values = [path.project(x, 0.2).s_m for x in np.linspace(0.0, 2.0, 201)]
    assert np.max(np.abs(np.diff(s_values) - 0.01)) < 1e-9


def test_circle_path_curvature_length_and_projection() -> None:
    radius = 1.5
    sweep = 1.5 * math.pi
    for smoothing in ("cubic", "catmull_rom"):
        path = Path.from_waypoints(_circle_waypoints(radius, sweep, 25), smoothing=smoothing)
        assert path.length_m == pytest.approx(radius * sweep, rel=2e-3), smoothing
        middle = path.s_m[(path.s_m > 0.2 * path.length_m) & (path.s_m < 0.8 * path.length_m)]
        kappa = np.array([path.curvature_at(s) for s in middle])
        assert np.all(np.abs(kappa * radius - 1.0) < 0.03), smoothing  # ccw: positive
        # A point 0.2 m inside the circle is 0.2 m LEFT of a ccw path.
        a = 0.4 * sweep
        proj = path.project(1.3 * math.cos(a), 1.3 * math.sin(a))
        assert proj.lateral_m == pytest.approx(0.2, abs=2e-3), smoothing
        assert proj.s_m == pytest.approx(radius * a, abs=5e-3), smoothing
        expected = math.remainder(a + math.pi / 2, 2 * math.pi)
        assert proj.heading_rad == pytest.approx(expected, abs=5e-3), smoothing


def test_windowed_projection_agrees_with_global_search() -> None:
    path = Path.from_waypoints(DEFAULT_WAYPOINTS_M)
    rng = np.random.default_rng(1)
    s_hint = None
    for s in np.linspace(0.0, path.length_m, 400):
        x, y = path.point_at(s)
        qx, qy = x + rng.uniform(-0.1, 0.1), y + rng.uniform(-0.1, 0.1)
        local = path.project(qx, qy, s_hint_m=s_hint)
        full = path.project(qx, qy)
        assert local.s_m == pytest.approx(full.s_m, abs=1e-9)
        # At a vertex either neighbouring segment may be chosen; their tangents
        # differ by ~1 mrad, hence the looser bound on lateral.
        assert local.lateral_m == pytest.approx(full.lateral_m, abs=1e-6)
        s_hint = local.s_m


def test_stale_hint_falls_back_to_global_search() -> None:
    path = Path.from_waypoints(DEFAULT_WAYPOINTS_M)
    x, y = path.point_at(3.0)
    proj = path.project(x, y, s_hint_m=0.0, window_m=0.3)  # the answer is 3 m away
    assert proj.s_m == pytest.approx(3.0, abs=1e-6)
    assert abs(proj.lateral_m) < 1e-6


def test_project_beyond_the_ends_clamps_s_and_measures_from_the_tangent() -> None:
    path = Path.from_waypoints([(0.0, 0.0), (1.0, 0.0)])
    past_end = path.project(1.3, 0.05, s_hint_m=0.95)
    assert past_end.s_m == pytest.approx(1.0)
    assert past_end.lateral_m == pytest.approx(0.05)  # not hypot(0.3, 0.05)
    before_start = path.project(-0.2, -0.1)
    assert before_start.s_m == 0.0
    assert before_start.lateral_m == pytest.approx(-0.1)


def test_heading_is_wrapped_to_plus_pi_not_minus_pi() -> None:
    path = Path.from_waypoints([(0.0, 0.0), (-1.0, 0.0)])
    assert path.heading_at(0.5) == pytest.approx(math.pi)
    assert path.project(-0.5, 0.1).heading_rad == pytest.approx(math.pi)


@pytest.mark.parametrize(
    ("waypoints", "match"),
    [
        ([(0.0, 0.0)], "at least 2"),
        ([], "at least 2"),
        ([(0.0, 0.0), (1.0, 1.0), (1.0, 1.0), (2.0, 0.0)], "repeat"),
        ([(0.0, 0.0), (float("nan"), 1.0)], "not finite"),
        ([(0.0, 0.0), (1.0, float("inf"))], "not finite"),
        ([(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)], "shape"),
        ([("a", 0.0), (1.0, 1.0)], "numbers"),
    ],
)
def test_bad_waypoints_raise_with_a_reason(waypoints: list, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Path.from_waypoints(waypoints)


def test_bad_options_raise() -> None:
    with pytest.raises(ValueError, match="spacing_m"):
        Path.from_waypoints([(0.0, 0.0), (1.0, 0.0)], spacing_m=0.0)
    with pytest.raises(ValueError, match="smoothing"):
        Path.from_waypoints([(0.0, 0.0), (1.0, 0.0), (2.0, 1.0)], smoothing="bezier")  # type: ignore[arg-type]


def test_default_scenario_joins_the_paper_points_with_gentle_curves() -> None:
    for smoothing in ("cubic", "catmull_rom"):
        path = Path.from_waypoints(DEFAULT_WAYPOINTS_M, smoothing=smoothing)
        assert path.point_at(0.0) == pytest.approx((-2.0, -0.2))
        assert path.point_at(path.length_m) == pytest.approx((0.5, 1.6))
        for wx, wy in DEFAULT_WAYPOINTS_M:  # interpolating, not approximating
            assert abs(path.project(wx, wy).lateral_m) < 1e-4
        # A QCar (l = 0.256 m, 0.5 rad) turns down to ~0.47 m; keep well above.
        assert 1.0 / np.max(np.abs(path.curvature_1pm)) > 0.6, smoothing
    assert not Path.from_waypoints(DEFAULT_WAYPOINTS_M).x_m.flags.writeable


# --------------------------------------------------------------------------- SpeedProfile

_LIMITS = {"speed_max_mps": 0.8, "accel_max_mps2": 0.6, "lateral_accel_max_mps2": 0.4}


@pytest.fixture(scope="module")
def default_profile() -> SpeedProfile:
    return SpeedProfile.plan(Path.from_waypoints(DEFAULT_WAYPOINTS_M), **_LIMITS)


def test_profile_starts_and_ends_at_rest(default_profile: SpeedProfile) -> None:
    prof = default_profile
    end = prof.path.length_m
    for t, s in ((-1.0, 0.0), (0.0, 0.0), (prof.duration_s, end), (prof.duration_s + 5.0, end)):
        ref = prof.reference_at(t)
        assert ref.speed_mps == 0.0 and ref.accel_mps2 == 0.0
        assert ref.s_m == pytest.approx(s)
    assert prof.speed_knots_mps[0] == 0.0 and prof.speed_knots_mps[-1] == 0.0
    assert prof.reference_at(0.5 * prof.duration_s).speed_mps > 0.1


def test_profile_respects_speed_and_curvature_limits(default_profile: SpeedProfile) -> None:
    prof = default_profile
    v = prof.speed_knots_mps
    kappa = np.abs(prof.path.curvature_1pm)
    assert np.max(v) <= _LIMITS["speed_max_mps"] + 1e-12
    assert np.max(v**2 * kappa) <= _LIMITS["lateral_accel_max_mps2"] * (1 + 1e-9)
    # The curve limit actually binds on this path (the test would be vacuous otherwise).
    assert np.max(v**2 * kappa) > 0.95 * _LIMITS["lateral_accel_max_mps2"]
    assert np.max(prof.speed_mps) <= _LIMITS["speed_max_mps"] + 1e-12


def test_profile_acceleration_is_bounded(default_profile: SpeedProfile) -> None:
    prof = default_profile
    a_max = _LIMITS["accel_max_mps2"]
    assert np.max(np.abs(prof.accel_segments_mps2)) <= a_max * (1 + 1e-9)
    # Finite differences of the sampled speed agree within the sampling.
    dv_dt = np.diff(prof.speed_mps) / np.diff(prof.t_s)
    assert np.max(np.abs(dv_dt)) <= a_max * (1 + 1e-6)


def test_profile_s_of_t_is_monotonic_and_reaches_the_end(default_profile: SpeedProfile) -> None:
    prof = default_profile
    assert np.all(np.diff(prof.s_m) >= 0.0)
    assert prof.s_m[-1] == pytest.approx(prof.path.length_m)
    assert prof.t_s[-1] == pytest.approx(prof.duration_s)
    ts = np.linspace(0.0, prof.duration_s, 997)
    s = [prof.reference_at(t).s_m for t in ts]
    assert np.all(np.diff(s) >= 0.0)
    # ds/dt of the closed form equals its speed (central differences).
    h = 1e-5
    for t in (0.3, 1.7, 0.5 * prof.duration_s, prof.duration_s - 0.4):
        slope = (prof.reference_at(t + h).s_m - prof.reference_at(t - h).s_m) / (2 * h)
        assert slope == pytest.approx(prof.reference_at(t).speed_mps, abs=1e-4)


def test_profile_on_a_straight_line_matches_the_trapezoid() -> None:
    straight = Path.from_waypoints([(0.0, 0.0), (5.0, 0.0)])
    prof = SpeedProfile.plan(straight, speed_max_mps=1.0, accel_max_mps2=1.0, lateral_accel_max_mps2=1.0)
    assert prof.duration_s == pytest.approx(5.0 / 1.0 + 1.0 / 1.0, rel=1e-9)  # L/v + v/a
    ref = prof.reference_at(0.5)
    assert (ref.s_m, ref.speed_mps, ref.accel_mps2) == pytest.approx((0.125, 0.5, 1.0))
    assert (ref.x_m, ref.y_m, ref.heading_rad) == pytest.approx((0.125, 0.0, 0.0))
    # Too short to reach top speed: a triangle, T = 2 sqrt(L / a).
    short = SpeedProfile.plan(
        Path.from_waypoints([(0.0, 0.0), (0.5, 0.0)]),
        speed_max_mps=1.0, accel_max_mps2=1.0, lateral_accel_max_mps2=1.0,
    )  # fmt: skip
    assert short.duration_s == pytest.approx(2.0 * math.sqrt(0.5), rel=1e-9)


def test_profile_rejects_bad_limits() -> None:
    path = Path.from_waypoints([(0.0, 0.0), (1.0, 0.0)])
    with pytest.raises(ValueError, match="accel_max_mps2"):
        SpeedProfile.plan(path, speed_max_mps=1.0, accel_max_mps2=0.0, lateral_accel_max_mps2=1.0)
    with pytest.raises(ValueError, match="speed_max_mps"):
        SpeedProfile.plan(path, speed_max_mps=float("nan"), accel_max_mps2=1.0, lateral_accel_max_mps2=1.0)


def test_smooth_stop_has_no_deceleration_step() -> None:
    """The station's final stop (smooth_stop): the deceleration grows from zero and
    returns to zero at rest, peaking at accel_max, where the trapezoid steps to it."""
    straight = Path.from_waypoints([(0.0, 0.0), (5.0, 0.0)])
    lim = {"speed_max_mps": 0.3, "accel_max_mps2": 0.25, "lateral_accel_max_mps2": 1.0}
    hard = SpeedProfile.plan(straight, **lim)
    soft = SpeedProfile.plan(straight, **lim, smooth_stop=True)
    a_hard, a_soft = hard.accel_segments_mps2, soft.accel_segments_mps2
    # Braking starts at full deceleration in the trapezoid, from ~0 in the smooth stop.
    assert a_hard[np.argmax(a_hard < -1e-9)] == pytest.approx(-0.25)
    brake = a_soft[np.argmax(a_soft < -1e-9):]
    assert brake[0] > -0.01
    # ... and changes by little from one 1 cm knot segment to the next (the last one
    # into rest keeps the discretisation's -0.15 m/s^2: v ~ d^(2/3) near the end).
    assert np.max(np.abs(np.diff(brake[:-1]))) < 0.1 * 0.25
    assert np.min(a_soft) >= -0.25 * (1 + 1e-9) and np.min(a_soft) < -0.24
    assert np.max(a_soft) <= 0.25 * (1 + 1e-9)  # the start is unchanged
    assert soft.speed_knots_mps[-1] == 0.0 and soft.reference_at(soft.duration_s).s_m == pytest.approx(5.0)
    # Raised cosine from 0.3 m/s: T = pi v0 / (2 a) = 1.885 s over v0 T / 2 = 0.283 m,
    # against 1.2 s over 0.18 m: the stop takes T - 1.2 - (0.283 - 0.18) / 0.3 longer,
    # less the cosine's slow tail (v ~ d^(2/3)) in the last 1 cm knot segment, which is
    # flown at constant deceleration (0.37 s instead of 0.52 s).
    t_stop = math.pi * 0.3 / (2 * 0.25)
    extra = t_stop - 1.2 - (0.3 * t_stop / 2 - 0.18) / 0.3
    assert extra - 0.2 < soft.duration_s - hard.duration_s < extra
    # The beginning is the same trapezoid.
    assert soft.reference_at(2.0).s_m == pytest.approx(hard.reference_at(2.0).s_m, abs=1e-12)
