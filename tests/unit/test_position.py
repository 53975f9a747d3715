"""Position PID -> roll/pitch/thrust (inverse of eq. 3's translational rows)."""

import math

import pytest

from gcs.core.control.position import (
    GRAVITY_MPS2,
    PositionPID,
    PositionPIDParams,
    PositionReference,
    attitude_from_accel,
)

PARAMS = PositionPIDParams(
    kp_xy_per_s2=4.0,
    ki_xy_per_s3=1.0,
    kd_xy_per_s=3.0,
    kp_z_per_s2=5.0,
    ki_z_per_s3=1.0,
    kd_z_per_s=3.0,
    integral_limit_mps2=1.0,
    accel_max_xy_mps2=3.0,
    accel_max_z_mps2=4.0,
    tilt_max_rad=0.35,
    hover_thrust=0.5,
)


def eq3_accel(roll, pitch, yaw, thrust_over_mass):
    """Translational rows of eq. 3 (with gravity), to invert against."""
    ax = thrust_over_mass * (math.cos(roll) * math.sin(pitch) * math.cos(yaw) + math.sin(roll) * math.sin(yaw))
    ay = thrust_over_mass * (math.cos(roll) * math.sin(pitch) * math.sin(yaw) - math.sin(roll) * math.cos(yaw))
    az = thrust_over_mass * math.cos(roll) * math.cos(pitch) - GRAVITY_MPS2
    return ax, ay, az


def test_hover_is_level_at_hover_thrust():
    assert attitude_from_accel((0.0, 0.0, 0.0), 0.7, tilt_max_rad=0.5, hover_thrust=0.4) == pytest.approx((0.0, 0.0, 0.4))


@pytest.mark.parametrize("yaw", [0.0, 0.8, -2.5])
@pytest.mark.parametrize("acc", [(1.0, 0.0, 0.0), (0.0, -1.5, 0.5), (0.7, 0.9, -1.0)])
def test_attitude_from_accel_inverts_eq3(acc, yaw):
    roll, pitch, thrust = attitude_from_accel(acc, yaw, tilt_max_rad=1.0, hover_thrust=0.5)
    t_over_m = thrust / 0.5 * GRAVITY_MPS2
    assert eq3_accel(roll, pitch, yaw, t_over_m) == pytest.approx(acc, abs=1e-9)


def test_tilt_limit_keeps_vertical():
    roll, pitch, thrust = attitude_from_accel((20.0, 0.0, 0.0), 0.0, tilt_max_rad=0.3, hover_thrust=0.5)
    assert math.hypot(roll, pitch) == pytest.approx(0.3)
    _, _, az = eq3_accel(roll, pitch, 0.0, thrust / 0.5 * GRAVITY_MPS2)
    assert az == pytest.approx(0.0, abs=1e-9)


def test_pid_signs_and_integral_clamp():
    pid = PositionPID(PARAMS)
    ref = PositionReference((1.0, 0.0, 1.0), yaw_rad=0.0)
    sp = pid.update(0.01, position_m=(0.0, 0.0, 1.0), velocity_mps=(0.0, 0.0, 0.0), yaw_rad=0.0, reference=ref)
    assert sp.pitch_rad > 0.0  # target ahead (+x, facing +x): nose down, ENU/FLU pitch > 0
    assert abs(sp.roll_rad) < 1e-12
    for _ in range(10_000):
        pid.update(0.01, position_m=(0.0, 0.0, 1.0), velocity_mps=(0.0, 0.0, 0.0), yaw_rad=0.0, reference=ref)
    assert pid.integral_mps2[0] == pytest.approx(PARAMS.integral_limit_mps2)
    ref_up = PositionReference((0.0, 0.0, 2.0))
    pid.reset()
    sp = pid.update(0.01, position_m=(0.0, 0.0, 1.0), velocity_mps=(0.0, 0.0, 0.0), yaw_rad=0.0, reference=ref_up)
    assert sp.thrust > PARAMS.hover_thrust


def test_target_to_the_left_rolls_left():
    pid = PositionPID(PARAMS)
    sp = pid.update(
        0.01,
        position_m=(0.0, 0.0, 1.0),
        velocity_mps=(0.0, 0.0, 0.0),
        yaw_rad=0.0,
        reference=PositionReference((0.0, 1.0, 1.0)),
    )
    # +roll about the forward axis raises the left side and tilts the thrust toward
    # -y (right), so accelerating toward +y (left) needs roll < 0.
    assert sp.roll_rad < 0.0


def test_nonfinite_never_reaches_the_output():
    pid = PositionPID(PARAMS)
    sp = pid.update(
        0.01,
        position_m=(math.nan, 0.0, 1.0),
        velocity_mps=(0.0, 0.0, 0.0),
        yaw_rad=0.0,
        reference=PositionReference((0.0, 0.0, 1.0)),
    )
    assert all(map(math.isfinite, (sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust)))
    assert sp.thrust == PARAMS.hover_thrust
    assert pid.integral_mps2 == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("yaw_measured", "yaw_ref"), [(0.0, 0.6), (1.2, 0.9), (3.0, -3.0)])
def test_roll_pitch_are_for_the_yaw_that_is_sent(yaw_measured, yaw_ref):
    # The autopilot tracks (roll, pitch, yaw_ref) as one attitude, so the thrust it
    # produces points along R(yaw_ref, pitch, roll) e_z: that must give the PID's
    # acceleration, whatever the measured yaw is during a turn.
    pid = PositionPID(PARAMS)
    ref = PositionReference((0.3, -0.2, 1.1), yaw_rad=yaw_ref)
    sp = pid.update(0.01, position_m=(0.0, 0.0, 1.0), velocity_mps=(0.0, 0.0, 0.0), yaw_rad=yaw_measured,
                    reference=ref)
    assert sp.yaw_rad == yaw_ref
    # The acceleration the PID asks for, from its definition (first step, no saturation).
    e = (0.3, -0.2, 0.1)
    a_d = tuple(kp * ei + ki * ei * 0.01 for kp, ki, ei in zip(
        (PARAMS.kp_xy_per_s2, PARAMS.kp_xy_per_s2, PARAMS.kp_z_per_s2),
        (PARAMS.ki_xy_per_s3, PARAMS.ki_xy_per_s3, PARAMS.ki_z_per_s3), e))
    got = eq3_accel(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust / PARAMS.hover_thrust * GRAVITY_MPS2)
    assert got == pytest.approx(a_d, abs=1e-9)
