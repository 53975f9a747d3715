"""Quadrotor.step writes eq. 2-3 out inline at each RK4 stage (for speed); this holds
it to the bit against the same RK4 built from the one readable copy of the equations,
``_rigid_body_derivative`` and ``_motor_wrench``, so the two cannot drift apart."""

from __future__ import annotations

import math

import pytest

from vehicles_sim.models import quadrotor as qm


def reference_step(q: qm.Quadrotor, dt: float, u: tuple[float, float, float, float],
                   wind: tuple[float, float, float]) -> tuple[float, ...]:
    """One RK4 step in the air (inputs already in range), by the derivative function."""
    k = q._k
    a_half = math.exp(-0.5 * dt / q.params.motor_time_constant_s)
    a_full = a_half * a_half
    m = q.motor_speeds_radps
    e = [m[i] - u[i] for i in range(4)]
    n_full = [u[i] + e[i] * a_full for i in range(4)]
    n_half = [u[i] + e[i] * a_half for i in range(4)]
    w0, w1, w2 = q._motor_wrench(*m), q._motor_wrench(*n_half), q._motor_wrench(*n_full)
    f = qm._rigid_body_derivative
    vx, vy, vz = q.velocity_mps
    qw, qx, qy, qz = q.quaternion_wxyz
    p, qq, r = q.rates_radps
    x0 = (vx, vy, vz, qw, qx, qy, qz, p, qq, r)
    h = 0.5 * dt
    a1 = f(k, *x0, *w0, *wind)
    s1 = tuple(x0[i] + h * a1[i] for i in range(10))
    a2 = f(k, *s1, *w1, *wind)
    s2 = tuple(x0[i] + h * a2[i] for i in range(10))
    a3 = f(k, *s2, *w1, *wind)
    s3 = tuple(x0[i] + dt * a3[i] for i in range(10))
    a4 = f(k, *s3, *w2, *wind)
    h6 = dt / 6.0
    pos = tuple(q.position_m[i] + h6 * (x0[i] + 2.0 * (s1[i] + s2[i]) + s3[i]) for i in range(3))
    x = [x0[i] + h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]) for i in range(10)]
    inv = 1.0 / math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6])
    quat = (x[3] * inv, x[4] * inv, x[5] * inv, x[6] * inv)
    return (*pos, *x[:3], *quat, *x[7:], *n_full)


@pytest.mark.parametrize("case", range(4))
def test_inline_step_equals_the_derivative_rk4_to_the_bit(case: int) -> None:
    # Tilted, turning, climbing, with unequal motors and wind: every term is exercised.
    q = qm.Quadrotor(qm.QuadrotorParams(), position_m=(0.3, -0.2, 1.0 + 0.1 * case), yaw_rad=0.7 * case,
                     roll_rad=0.1, pitch_rad=-0.05 * case, velocity_mps=(0.3, -0.1, 0.05),
                     rates_radps=(0.4, -0.3 * case, 0.2), motor_speeds_radps=(690.0, 720.0, 700.0, 715.0))
    u = (705.0 + 10 * case, 698.0, 731.0 - 5 * case, 702.0)
    wind = (0.3, 0.1 * case, -0.05)
    for _ in range(25):
        want = reference_step(q, 0.002, u, wind)
        q.step(0.002, u, wind)
        got = (*q.position_m, *q.velocity_mps, *q.quaternion_wxyz, *q.rates_radps, *q.motor_speeds_radps)
        assert got == want  # exact: same operations in the same order
