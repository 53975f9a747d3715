"""Quadrotor model (eq. 2-3): equilibria, signs, contact, convergence, robustness."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vehicles_sim.models.quadrotor import (
    Quadrotor,
    QuadrotorParams,
    QuadrotorState,
    allocation_matrix,
    mix,
)

P = QuadrotorParams()
W_HOVER = P.hover_motor_speed_radps
HOVER4 = (W_HOVER,) * 4


def speeds_for_thrust(params: QuadrotorParams, thrust_N: float) -> tuple[float, ...]:
    """Four equal motor speeds whose collective thrust is thrust_N."""
    return (math.sqrt(thrust_N / (4.0 * params.thrust_coeff_N_per_radps2)),) * 4


def run(quad: Quadrotor, cmd, seconds: float, dt_s: float = 0.002, wind=(0.0, 0.0, 0.0)) -> None:
    for _ in range(round(seconds / dt_s)):
        quad.step(dt_s, cmd, wind)


# ---------------------------------------------------------------- parameters


def test_default_params_hover_near_half_thrust_and_thrust_to_weight_two():
    assert 0.45 <= P.hover_thrust_fraction <= 0.55
    assert P.thrust_to_weight == pytest.approx(2.0, abs=0.1)
    assert P.max_thrust_N == pytest.approx(4 * P.thrust_coeff_N_per_radps2 * P.motor_speed_max_radps**2)
    assert 4 * P.thrust_coeff_N_per_radps2 * W_HOVER**2 == pytest.approx(P.mass_kg * 9.81)
    assert P.inertia_kgm2 == (0.0110, 0.0120, 0.0210)


def test_params_accept_lists_and_stay_hashable():
    params = QuadrotorParams(inertia_kgm2=[0.0110, 0.0120, 0.0210], drag_coeff_Ns_per_m=[0.2, 0.2, 0.3])
    assert params == P and hash(params) == hash(P)


@pytest.mark.parametrize(
    "change",
    [
        {"mass_kg": 0.0},
        {"inertia_kgm2": (0.01, -0.01, 0.02)},
        {"motor_speed_min_radps": 1000.0},
        {"motor_speed_max_radps": 500.0},  # hover (707 rad/s) out of reach
        {"drag_coeff_Ns_per_m": (0.1, 0.1)},
    ],
)
def test_invalid_params_rejected(change):
    with pytest.raises(ValueError):
        dataclasses.replace(P, **change)


# ---------------------------------------------------------------- equilibrium and torques


def test_hover_equilibrium_holds_for_5_s():
    quad = Quadrotor(P, position_m=(0.5, -1.0, 1.0), yaw_rad=0.3)
    q0 = quad.quaternion_wxyz
    run(quad, HOVER4, 5.0)
    moved = math.dist(quad.position_m, (0.5, -1.0, 1.0))
    assert moved < 1e-6
    assert max(abs(a - b) for a, b in zip(quad.quaternion_wxyz, q0)) < 1e-12
    assert quad.rpy_rad()[2] == pytest.approx(0.3, abs=1e-12)
    assert not quad.landed
    # An ideal accelerometer in hover reads +g along body z.
    assert quad.specific_force_body_mps2 == pytest.approx((0.0, 0.0, 9.81), abs=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_torque_pattern_gives_tau_over_j(axis):
    tau = [0.0, 0.0, 0.0]
    tau[axis] = 0.03
    speeds = mix(P, P.mass_kg * P.gravity_mps2, tau)
    quad = Quadrotor(P, position_m=(0.0, 0.0, 5.0), motor_speeds_radps=speeds)
    expected = [0.0, 0.0, 0.0]
    expected[axis] = 0.03 / P.inertia_kgm2[axis]
    assert quad.angular_acceleration_radps2 == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # And the integrator agrees: rate gained over one short step / dt.
    dt = 1e-4
    quad.step(dt, speeds)
    measured = [w / dt for w in quad.rates_radps]
    assert measured[axis] == pytest.approx(expected[axis], rel=0.01)
    for other in {0, 1, 2} - {axis}:
        assert abs(measured[other]) < 1e-3 * expected[axis]


def test_torque_signs_follow_flu_and_px4_numbering():
    kf = P.thrust_coeff_N_per_radps2
    base = kf * W_HOVER**2

    def wrench(extra_on):
        f = np.full(4, base)
        for i in extra_on:
            f[i - 1] += 0.1
        return allocation_matrix(P) @ f

    assert wrench([2, 3])[1] > 0  # left motors up -> +roll (right side down)
    assert wrench([2, 4])[2] > 0  # rear motors up -> +pitch (nose down)
    assert wrench([3, 4])[3] > 0  # CW motors up -> +yaw (counter-clockwise from above)


@pytest.mark.parametrize(
    ("thrust_N", "torque_Nm"),
    [
        (10.791, (0.0, 0.0, 0.0)),
        (10.791, (0.05, -0.03, 0.01)),
        (14.0, (-0.1, 0.08, -0.02)),
        (6.0, (0.02, 0.02, 0.02)),
    ],
)
def test_mix_round_trips_through_allocation_when_unsaturated(thrust_N, torque_Nm):
    speeds = np.array(mix(P, thrust_N, torque_Nm))
    assert np.all(speeds > P.motor_speed_min_radps) and np.all(speeds < P.motor_speed_max_radps)
    wrench = allocation_matrix(P) @ (P.thrust_coeff_N_per_radps2 * speeds**2)
    np.testing.assert_allclose(wrench, [thrust_N, *torque_Nm], rtol=1e-9, atol=1e-12)


def test_mix_saturation_sacrifices_yaw_first():
    # Near hover there is ~5.4 N of headroom per motor; ask for an impossible yaw.
    speeds = np.array(mix(P, P.weight_N, (0.05, -0.04, 5.0)))
    wrench = allocation_matrix(P) @ (P.thrust_coeff_N_per_radps2 * speeds**2)
    assert wrench[0] == pytest.approx(P.weight_N, rel=1e-9)
    assert wrench[1:3] == pytest.approx([0.05, -0.04], rel=1e-9)
    assert 0.0 < wrench[3] < 5.0  # reduced, same sign
    assert speeds.min() >= P.motor_speed_min_radps and speeds.max() <= P.motor_speed_max_radps
    assert speeds.max() == pytest.approx(P.motor_speed_max_radps) or speeds.min() == pytest.approx(
        P.motor_speed_min_radps
    )


def test_mix_keeps_roll_pitch_at_full_thrust_by_lowering_collective():
    speeds = np.array(mix(P, P.max_thrust_N, (0.3, 0.0, 0.0)))
    wrench = allocation_matrix(P) @ (P.thrust_coeff_N_per_radps2 * speeds**2)
    assert wrench[1] == pytest.approx(0.3, rel=1e-9)
    assert wrench[0] < P.max_thrust_N
    assert speeds.max() == pytest.approx(P.motor_speed_max_radps)


def test_mix_always_within_motor_limits():
    rng = np.random.default_rng(7)
    for _ in range(300):
        thrust = rng.uniform(-5.0, 30.0)
        torque = rng.normal(0.0, 0.5, 3)
        speeds = np.array(mix(P, thrust, torque))
        assert np.all(speeds >= P.motor_speed_min_radps - 1e-9)
        assert np.all(speeds <= P.motor_speed_max_radps + 1e-9)
    assert mix(P, math.nan, (0.0, math.inf, 0.0)) == (P.motor_speed_min_radps,) * 4


# ---------------------------------------------------------------- translation


@pytest.mark.parametrize(("yaw_rad", "axis", "sign"), [(0.0, 1, -1.0), (math.pi / 2, 0, +1.0)])
def test_positive_roll_lifts_left_side_and_accelerates_right(yaw_rad, axis, sign):
    # Roll +0.1 rad about body x (forward) turns body +y (left) towards +z: left side
    # up, thrust leans to the vehicle's right, i.e. world -y at yaw 0, world +x at yaw 90 deg.
    phi = 0.1
    quad = Quadrotor(P, position_m=(0.0, 0.0, 5.0), roll_rad=phi, yaw_rad=yaw_rad)
    thrust = P.weight_N  # hover motor speeds
    acc = quad.acceleration_mps2
    assert acc[axis] == pytest.approx(sign * thrust * math.sin(phi) / P.mass_kg, rel=1e-9)
    assert abs(acc[1 - axis]) < 1e-12
    assert acc[2] == pytest.approx(thrust * math.cos(phi) / P.mass_kg - 9.81, rel=1e-9)
    # The accelerometer sees only thrust (drag is zero at rest), along body z.
    assert quad.specific_force_body_mps2 == pytest.approx((0.0, 0.0, thrust / P.mass_kg), abs=1e-12)
    run(quad, HOVER4, 0.1, dt_s=0.001)
    v = quad.velocity_mps
    assert sign * v[axis] == pytest.approx(0.1 * thrust * math.sin(phi) / P.mass_kg, rel=0.02)
    assert quad.rpy_rad() == pytest.approx((phi, 0.0, math.remainder(yaw_rad, 2 * math.pi)), abs=1e-12)


def test_steady_wind_pushes_downwind_with_the_drag_time_constant():
    # Level hover thrust balances weight; horizontally m dv/dt = -d (v - w) only, so
    # v(t) = w (1 - exp(-t d/m)) and x(t) = w (t - m/d (1 - exp(-t d/m))).
    wind = (3.0, 0.0, 0.0)
    quad = Quadrotor(P, position_m=(0.0, 0.0, 2.0))
    run(quad, HOVER4, 2.0, wind=wind)
    d, m, t = P.drag_coeff_Ns_per_m[0], P.mass_kg, 2.0
    decay = math.exp(-t * d / m)
    assert quad.velocity_mps[0] == pytest.approx(3.0 * (1 - decay), rel=1e-9)
    assert quad.position_m[0] == pytest.approx(3.0 * (t - m / d * (1 - decay)), rel=1e-9)
    assert quad.position_m[0] > 0.5  # downwind
    assert abs(quad.position_m[1]) < 1e-12 and quad.position_m[2] == pytest.approx(2.0, abs=1e-9)


def test_terminal_climb_rate_is_m_a_over_drag():
    params = dataclasses.replace(P, drag_coeff_Ns_per_m=(1.0, 1.0, 1.0))
    a_excess = 1.0  # thrust = m (g + 1 m/s^2)
    speeds = speeds_for_thrust(params, params.mass_kg * (params.gravity_mps2 + a_excess))
    quad = Quadrotor(params, position_m=(0.0, 0.0, 1.0), motor_speeds_radps=speeds)
    run(quad, speeds, 15.0, dt_s=0.01)  # 13.6 time constants m/d
    assert quad.velocity_mps[2] == pytest.approx(params.mass_kg * a_excess / 1.0, rel=1e-4)


# ---------------------------------------------------------------- ground contact


def test_free_fall_stops_on_the_ground():
    idle = (P.motor_speed_min_radps,) * 4
    quad = Quadrotor(P, position_m=(1.0, 2.0, 2.0), motor_speeds_radps=idle)
    assert not quad.landed
    heights = []
    for _ in range(750):  # 1.5 s; falls 2 m in ~0.65 s
        quad.step(0.002, idle)
        heights.append(quad.position_m[2])
    assert min(heights) == 0.0  # reached the ground, never below it
    assert heights[100] < 2.0 - 0.5 * 9.0 * 0.2**2  # actually fell (~g minus idle thrust)
    assert quad.landed
    assert quad.position_m == pytest.approx((1.0, 2.0, 0.0))
    assert quad.velocity_mps == (0.0, 0.0, 0.0) and quad.rates_radps == (0.0, 0.0, 0.0)
    assert quad.acceleration_mps2 == (0.0, 0.0, 0.0)


def test_lift_off_when_thrust_exceeds_weight():
    quad = Quadrotor(P, yaw_rad=0.7)  # z = 0: starts landed, motors idle
    assert quad.landed and quad.motor_speeds_radps == (P.motor_speed_min_radps,) * 4
    cmd = speeds_for_thrust(P, 1.3 * P.weight_N)
    run(quad, cmd, 1.0)
    # 0.3 g net for ~1 s (less the motor spin-up and a little drag): ~1.4 m.
    assert not quad.landed
    assert 1.0 < quad.position_m[2] < 0.5 * 0.3 * 9.81
    roll, pitch, yaw = quad.rpy_rad()
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12 and yaw == pytest.approx(0.7)


def test_stays_grounded_below_weight_even_with_torques():
    quad = Quadrotor(P, position_m=(0.0, 0.0, 0.0), yaw_rad=-1.2)
    cmd = mix(P, 0.9 * P.weight_N, (0.05, 0.05, 0.02))
    run(quad, cmd, 2.0, wind=(4.0, 0.0, 0.0))
    assert quad.landed
    assert quad.position_m == (0.0, 0.0, 0.0)
    assert quad.velocity_mps == (0.0, 0.0, 0.0) and quad.rates_radps == (0.0, 0.0, 0.0)
    assert quad.rpy_rad() == pytest.approx((0.0, 0.0, -1.2), abs=1e-12)
    assert quad.motor_speeds_radps == pytest.approx(cmd)  # motors still spin up


# ---------------------------------------------------------------- gyroscopic term


def test_gyroscopic_term_matches_eq3():
    # CCW motors (1, 2) faster than CW motors (3, 4): no roll/pitch torque, net rotor
    # momentum J_r Omega_r along body +z with Omega_r = w1 + w2 - w3 - w4 = 4 delta.
    delta = 50.0
    w1, w2, w3, w4 = W_HOVER + delta, W_HOVER + delta, W_HOVER - delta, W_HOVER - delta
    jx, jy, _ = P.inertia_kgm2
    jr = P.rotor_inertia_kgm2
    # Eq. 3 with the paper's sequential numbering (odd rotors CCW) = ours (1, 3, 2, 4).
    paper = (w1, w3, w2, w4)
    pattern = -paper[0] + paper[1] - paper[2] + paper[3]  # = -4 delta

    q_rate = 2.0  # theta_dot
    quad = Quadrotor(P, position_m=(0.0, 0.0, 5.0), rates_radps=(0.0, q_rate, 0.0),
                     motor_speeds_radps=(w1, w2, w3, w4))
    p_dot, q_dot, _ = quad.angular_acceleration_radps2
    expected = jr / jx * pattern * q_rate
    assert expected == pytest.approx(-jr * 4 * delta * q_rate / jx)  # ~ -1.09 rad/s^2
    assert p_dot == pytest.approx(expected, rel=1e-9)
    assert q_dot == pytest.approx(0.0, abs=1e-12)
    dt = 1e-4
    quad.step(dt, (w1, w2, w3, w4))
    assert quad.rates_radps[0] / dt == pytest.approx(expected, rel=0.01)

    p_rate = 2.0  # phi_dot: pitch term has the opposite sign in eq. 3
    quad = Quadrotor(P, position_m=(0.0, 0.0, 5.0), rates_radps=(p_rate, 0.0, 0.0),
                     motor_speeds_radps=(w1, w2, w3, w4))
    assert quad.angular_acceleration_radps2[1] == pytest.approx(-jr / jy * pattern * p_rate, rel=1e-9)

    no_rotor = Quadrotor(dataclasses.replace(P, rotor_inertia_kgm2=0.0), position_m=(0.0, 0.0, 5.0),
                         rates_radps=(0.0, q_rate, 0.0), motor_speeds_radps=(w1, w2, w3, w4))
    assert no_rotor.angular_acceleration_radps2[0] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_euler_coupling_terms_match_eq3_at_nonzero_rates(seed):
    # Eq. 3 in vector form: J dw/dt = tau - w x (J w) - w x h, h = [0, 0, J_r Omega_r]
    # (rotor momentum, CCW motors 1 and 2 positive about body +z). Computed here with
    # numpy from its definition, at rates where both coupling terms are a large part of
    # dw/dt, so a flipped sign or a swapped inertia difference in either term shows.
    rng = np.random.default_rng(seed)
    rates = rng.uniform(1.0, 3.0, 3) * rng.choice([-1.0, 1.0], 3)
    speeds = W_HOVER + rng.uniform(-80.0, 80.0, 4)
    quad = Quadrotor(P, position_m=(0.0, 0.0, 5.0), roll_rad=0.1, pitch_rad=-0.2, yaw_rad=0.7,
                     rates_radps=tuple(rates), motor_speeds_radps=tuple(speeds))
    j = np.diag(P.inertia_kgm2)
    forces = P.thrust_coeff_N_per_radps2 * speeds**2
    tau = (allocation_matrix(P) @ forces)[1:]
    h = np.array([0.0, 0.0, P.rotor_inertia_kgm2 * (speeds[0] + speeds[1] - speeds[2] - speeds[3])])
    euler = np.cross(rates, j @ rates)
    gyro = np.cross(rates, h)
    expected = np.linalg.solve(j, tau - euler - gyro)
    np.testing.assert_allclose(quad.angular_acceleration_radps2, expected, rtol=1e-9, atol=1e-9)
    # Both terms matter at these rates (else the check above could not see their signs).
    assert np.max(np.abs(np.linalg.solve(j, euler))) > 0.1
    assert np.max(np.abs(np.linalg.solve(j, gyro))) > 0.01
    # And the integrator uses the same dw/dt: one short step moves the rates by dt dw/dt.
    dt = 1e-5
    quad.step(dt, tuple(speeds))
    np.testing.assert_allclose((np.array(quad.rates_radps) - rates) / dt, expected, rtol=1e-3, atol=1e-3)


# ---------------------------------------------------------------- integration quality


def _manoeuvre_end_state(dt_s: float) -> np.ndarray:
    quad = Quadrotor(P, position_m=(0.0, 0.0, 50.0), roll_rad=0.2, pitch_rad=-0.1, yaw_rad=0.4,
                     velocity_mps=(1.0, -0.5, 0.2), rates_radps=(0.5, -0.3, 0.8))
    wind = (2.0, -1.0, 0.5)
    first = (W_HOVER + 30, W_HOVER - 20, W_HOVER + 10, W_HOVER - 25)
    second = (W_HOVER - 15, W_HOVER + 25, W_HOVER - 5, W_HOVER + 10)
    n = round(0.5 / dt_s)  # the command switch at 0.5 s lies on every grid
    for cmd in (first, second):
        for _ in range(n):
            quad.step(dt_s, cmd, wind)
    s = quad.snapshot()
    return np.array([*s.position_m, *s.velocity_mps, *s.quaternion_wxyz, *s.rates_radps])


def test_rk4_is_fourth_order():
    reference = _manoeuvre_end_state(0.01 / 16)
    errors = [np.max(np.abs(_manoeuvre_end_state(dt) - reference)) for dt in (0.01, 0.005, 0.0025)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert errors[0] > 1e-9  # the manoeuvre is non-trivial enough to measure
    assert all(r > 12.0 for r in ratios), (errors, ratios)  # ~16 for order 4
    assert abs(np.linalg.norm(reference[6:10]) - 1.0) < 1e-12


# ---------------------------------------------------------------- robustness and API


def test_nonfinite_inputs_never_reach_the_state():
    quad = Quadrotor(P, position_m=(0.0, 0.0, 3.0))
    for _ in range(100):
        quad.step(0.002, (math.nan, math.inf, -math.inf, W_HOVER), (math.nan, 0.0, 0.0))
    s = quad.snapshot()
    values = [*s.position_m, *s.velocity_mps, *s.quaternion_wxyz, *s.rates_radps,
              *s.motor_speeds_radps, *s.acceleration_mps2]
    assert all(math.isfinite(v) for v in values)
    assert quad.nonfinite_inputs == 400
    assert s.motor_speeds_radps[:3] == pytest.approx((P.motor_speed_min_radps,) * 3, rel=0.01)
    with pytest.raises(ValueError):
        quad.step(math.nan, HOVER4)
    with pytest.raises(ValueError):
        quad.step(0.0, HOVER4)


def test_motor_lag_is_exact_first_order():
    quad = Quadrotor(P, position_m=(0.0, 0.0, 10.0))
    target = W_HOVER + 100.0
    quad.step(0.05, (target,) * 4)  # one long step: exact solution, no RK4 error
    expected = target + (W_HOVER - target) * math.exp(-0.05 / P.motor_time_constant_s)
    assert quad.motor_speeds_radps == pytest.approx((expected,) * 4, rel=1e-12)
    quad.step(0.002, (5000.0,) * 4)  # commands clip to the motor range
    assert max(quad.motor_speeds_radps) <= P.motor_speed_max_radps


def test_snapshot_is_frozen_and_consistent():
    quad = Quadrotor(P, position_m=(1.0, 2.0, 3.0), yaw_rad=0.5)
    quad.step(0.002, (W_HOVER + 5, W_HOVER, W_HOVER, W_HOVER))
    s = quad.snapshot()
    assert isinstance(s, QuadrotorState)
    assert s.position_m == quad.position_m and s.quaternion_wxyz == quad.quaternion_wxyz
    assert s.motor_speeds_radps == quad.motor_speeds_radps and s.rpy_rad == quad.rpy_rad()
    assert s.landed is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.landed = True  # type: ignore[misc]
