"""Eq. 5 geometry, its degenerate case, and the leader-frame offset mode."""

import math

import pytest

from gcs.core.control.formation import FormationParams, formation_reference

EQ5 = FormationParams(mode="eq5", distance_m=0.5, offset_m=(0.0, 0.0), height_m=1.0)


def ref(params, follower, leader=(1.0, 2.0), yaw=0.3, vel=(0.2, 0.1), rate=0.05, prev=None):
    return formation_reference(
        params,
        leader_xy_m=leader,
        leader_yaw_rad=yaw,
        leader_velocity_mps=vel,
        leader_yaw_rate_radps=rate,
        follower_xy_m=follower,
        previous_direction=prev,
    )


def test_eq5_on_the_leader_follower_line_at_distance_L():
    r = ref(EQ5, follower=(4.0, 6.0))  # 3-4-5 triangle from the leader
    assert (r.x_m, r.y_m) == pytest.approx((1.0 + 0.5 * 0.6, 2.0 + 0.5 * 0.8))
    assert math.hypot(r.x_m - 1.0, r.y_m - 2.0) == pytest.approx(0.5)
    assert r.yaw_rad == pytest.approx(0.3)  # psi_RF = psi_L
    assert r.z_m == 1.0
    # v_L + w z x (L d), L d = (0.3, 0.4): the leash turns with the leader.
    assert (r.vx_mps, r.vy_mps) == pytest.approx((0.2 - 0.05 * 0.4, 0.1 + 0.05 * 0.3))
    assert r.yaw_rate_radps == 0.05


def test_eq5_follower_already_in_place_has_zero_error():
    r = ref(EQ5, follower=(1.0, 2.5))
    assert (r.x_m, r.y_m) == pytest.approx((1.0, 2.5))


def test_eq5_degenerate_keeps_previous_direction_or_goes_behind():
    r = ref(EQ5, follower=(1.0, 2.0), prev=(0.0, -1.0))
    assert (r.x_m, r.y_m) == pytest.approx((1.0, 1.5))
    r = ref(EQ5, follower=(1.0, 2.0), yaw=0.0)
    assert (r.x_m, r.y_m) == pytest.approx((0.5, 2.0))  # behind a leader facing +x
    assert all(map(math.isfinite, (r.x_m, r.y_m, *r.direction)))


def test_offset_mode_rotates_with_leader_and_feeds_forward_rigid_velocity():
    p = FormationParams(mode="offset", distance_m=0.0, offset_m=(-0.5, 0.2), height_m=1.5)
    r = ref(p, follower=(9.0, 9.0), leader=(0.0, 0.0), yaw=math.pi / 2, vel=(0.0, 0.3), rate=0.4)
    # Facing +y: forward is +y, left is -x.
    assert (r.x_m, r.y_m) == pytest.approx((-0.2, -0.5))
    # v = v_L + w x r, r = (-0.2, -0.5): w x r = (0.4*0.5, -0.4*0.2)
    assert (r.vx_mps, r.vy_mps) == pytest.approx((0.2, 0.3 - 0.08))
    assert r.z_m == 1.5


def test_offset_feed_forward_is_the_exact_derivative_of_the_offset_point_on_a_turning_leader():
    # A leader on a curve whose turn rate itself changes (alpha != 0, as at the inflection
    # of an S): the offset point's velocity and acceleration, differentiated numerically
    # from its positions, must equal the feed-forward, whose acceleration carries the
    # centripetal -w^2 r and the angular-acceleration alpha z x r terms.
    p = FormationParams(mode="offset", distance_m=0.0, offset_m=(0.0, 0.6), height_m=1.0)

    def leader(t):
        # yaw(t) = 0.3 t + 0.4 t^2, position a polynomial path: all derivatives exact.
        return (0.5 * t + 0.1 * t**3, -0.2 * t**2, 0.3 * t + 0.4 * t**2), (0.5 + 0.3 * t**2, -0.4 * t), 0.3 + 0.8 * t, (0.6 * t, -0.4), 0.8

    def at(t):
        (x, y, yaw), vel, rate, acc, alpha = leader(t)
        return formation_reference(
            p, leader_xy_m=(x, y), leader_yaw_rad=yaw, leader_velocity_mps=vel, leader_yaw_rate_radps=rate,
            follower_xy_m=(0.0, 0.0), leader_accel_mps2=acc, leader_yaw_accel_radps2=alpha,
        )

    t, h = 0.7, 1e-4
    before, now, after = at(t - h), at(t), at(t + h)
    assert ((after.x_m - before.x_m) / (2 * h), (after.y_m - before.y_m) / (2 * h)) == pytest.approx(
        (now.vx_mps, now.vy_mps), abs=1e-6)
    assert ((after.vx_mps - before.vx_mps) / (2 * h), (after.vy_mps - before.vy_mps) / (2 * h)) == pytest.approx(
        (now.ax_mps2, now.ay_mps2), abs=1e-6)
    # The angular-acceleration term matters here: without it the acceleration is off.
    no_alpha = formation_reference(
        p, leader_xy_m=leader(t)[0][:2], leader_yaw_rad=leader(t)[0][2], leader_velocity_mps=leader(t)[1],
        leader_yaw_rate_radps=leader(t)[2], follower_xy_m=(0.0, 0.0), leader_accel_mps2=leader(t)[3],
    )
    assert math.hypot(no_alpha.ax_mps2 - now.ax_mps2, no_alpha.ay_mps2 - now.ay_mps2) == pytest.approx(0.8 * 0.6)


def test_eq5_feed_forward_rotates_the_leash_with_the_leader():
    # r = L d = 0.5 * (-1, 0) behind a leader turning at w = 0.8, alpha = 2: the leash
    # point moves as if fixed in the leader's frame (module docstring).
    r = formation_reference(
        EQ5, leader_xy_m=(0.0, 0.0), leader_yaw_rad=0.0, leader_velocity_mps=(0.3, 0.1), leader_yaw_rate_radps=0.8,
        follower_xy_m=(-1.0, 0.0), leader_accel_mps2=(0.05, 0.2), leader_yaw_accel_radps2=2.0,
    )
    rx, ry = -0.5, 0.0
    assert (r.x_m, r.y_m) == pytest.approx((rx, ry))
    assert (r.vx_mps, r.vy_mps) == pytest.approx((0.3 - 0.8 * ry, 0.1 + 0.8 * rx))  # (0.3, -0.3)
    assert (r.ax_mps2, r.ay_mps2) == pytest.approx((0.05 - 2.0 * ry - 0.64 * rx, 0.2 + 2.0 * rx - 0.64 * ry))
