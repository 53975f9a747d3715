"""The quadrotor's airframe: its parameters and its X motor allocation and mixer.

Apart from :mod:`vehicles_sim.models.quadrotor` (the plant's dynamics, eq. 2-3) because
two sides read it: the plant integrates the wrench the motors make, and the simulated
autopilot (:mod:`vehicles_sim.autopilot.commander`) inverts it with :func:`mix` to
command them, knowing the airframe but never the plant's state. The plant's RK4 writes
the forward allocation out inline for speed; :func:`allocation_matrix` is its readable
form and the definition of the numbering below.

Airframe: X configuration with PX4's quad-X numbering. Seen from above, with the nose
up the page::

          front (+x body)
        3 (CW)    1 (CCW)
             \\   /
              [ ]          left = +y body
             /   \\
        2 (CCW)   4 (CW)

    motor  position (x, y) body       spin (from above)  yaw reaction on the body
    1      (+d, -d)  front-right      CCW                -k_m f_1   (clockwise)
    2      (-d, +d)  rear-left        CCW                -k_m f_2
    3      (+d, +d)  front-left       CW                 +k_m f_3   (counter-clockwise)
    4      (-d, -d)  rear-right       CW                 +k_m f_4

with ``d = arm_length_m / sqrt(2)``. A rotor's drag torque opposes its spin, so the
body is pushed the other way: speeding up the CW pair (3, 4) yaws the vehicle
counter-clockwise (positive r about z up). Each motor thrusts ``f_i = k_f w_i^2``
along body +z.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["QuadrotorParams", "allocation_matrix", "mix"]

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]

_SQRT1_2 = math.sqrt(0.5)
_isfinite = math.isfinite


@dataclass(frozen=True, kw_only=True)
class QuadrotorParams:
    """Airframe parameters of a Quanser QDrone-sized X quadrotor (SI units).

    The defaults match ``config/default.toml`` ``[uav.airframe]``. Derived: hover at
    ~50 % of maximum thrust (thrust-to-weight ~2.0), hover speed ~707 rad/s.
    """

    mass_kg: float = 1.10
    """All-up mass with battery (QDrone class, ~1.1 kg)."""
    inertia_kgm2: Sequence[float] = (0.0110, 0.0120, 0.0210)  # a Vec3 after __post_init__
    """Principal moments (J_x, J_y, J_z) about body FLU axes; fixed by the team
    (0.36 m X frame, battery on the belly, slightly asymmetric)."""
    arm_length_m: float = 0.18
    """Centre to motor axis (estimate: ~0.36 m motor-to-motor diagonal)."""
    thrust_coeff_N_per_radps2: float = 5.4e-6
    """k_f in f = k_f w^2; sized so 4 k_f w_max^2 = 21.6 N = 2.0 x weight."""
    torque_coeff_m: float = 0.016
    """k_m / k_f: rotor drag torque per newton of thrust (typical 0.01-0.02 m)."""
    rotor_inertia_kgm2: float = 3.0e-5
    """J_r of one rotor (propeller + motor bell) about its spin axis, eq. 3's J_rz
    (order of magnitude for an ~8-inch propeller at these speeds)."""
    motor_time_constant_s: float = 0.02
    """First-order ESC + motor speed lag (typical 15-30 ms for this class)."""
    motor_speed_min_radps: float = 100.0
    """Idle speed while armed (~10 % of max speed, ~1 % of max thrust per motor)."""
    motor_speed_max_radps: float = 1000.0
    """Full-throttle speed (~9500 rpm); with k_f above, hover is at ~71 % of it."""
    drag_coeff_Ns_per_m: Sequence[float] = (0.20, 0.20, 0.30)  # a Vec3 after __post_init__
    """Linear (rotor + body) drag per world axis on air-relative velocity (estimate;
    identified values for ~1 kg quadrotors are of order 0.1-0.5 N s/m)."""
    gravity_mps2: float = 9.81
    # mix()'s constants (set in __post_init__). Declared so that a compiled (mypyc)
    # build has the slot; not an init argument, not compared, not shown.
    _mix_k: tuple[float, ...] = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Accept any 3-sequence (config lists) but store hashable float tuples.
        for name in ("inertia_kgm2", "drag_coeff_Ns_per_m"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        checks = (
            (self.mass_kg > 0.0, "mass_kg must be > 0"),
            (len(self.inertia_kgm2) == 3 and all(j > 0.0 for j in self.inertia_kgm2),
             "inertia_kgm2 must be three values > 0"),
            (self.arm_length_m > 0.0, "arm_length_m must be > 0"),
            (self.thrust_coeff_N_per_radps2 > 0.0, "thrust_coeff_N_per_radps2 must be > 0"),
            (self.torque_coeff_m >= 0.0, "torque_coeff_m must be >= 0"),
            (self.rotor_inertia_kgm2 >= 0.0, "rotor_inertia_kgm2 must be >= 0"),
            (self.motor_time_constant_s >= 0.0, "motor_time_constant_s must be >= 0"),
            (0.0 <= self.motor_speed_min_radps < self.motor_speed_max_radps,
             "need 0 <= motor_speed_min_radps < motor_speed_max_radps"),
            (len(self.drag_coeff_Ns_per_m) == 3 and all(d >= 0.0 for d in self.drag_coeff_Ns_per_m),
             "drag_coeff_Ns_per_m must be three values >= 0"),
            (self.gravity_mps2 >= 0.0, "gravity_mps2 must be >= 0"),
        )
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
        # mix()'s constants, computed once (it runs at every attitude tick).
        kf, w_min, w_max = self.thrust_coeff_N_per_radps2, self.motor_speed_min_radps, self.motor_speed_max_radps
        object.__setattr__(self, "_mix_k", (
            kf, w_min, w_max, kf * w_min * w_min, kf * w_max * w_max,
            0.25 / (self.arm_length_m * _SQRT1_2), self.torque_coeff_m, 1.0 / kf,
        ))
        if not self.motor_speed_min_radps <= self.hover_motor_speed_radps <= self.motor_speed_max_radps:
            raise ValueError(
                f"hover speed {self.hover_motor_speed_radps:.1f} rad/s is outside "
                f"[{self.motor_speed_min_radps}, {self.motor_speed_max_radps}] rad/s: cannot hover"
            )

    @property
    def weight_N(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def max_thrust_N(self) -> float:
        """Collective thrust with all four motors at motor_speed_max_radps."""
        return 4.0 * self.thrust_coeff_N_per_radps2 * self.motor_speed_max_radps**2

    @property
    def hover_motor_speed_radps(self) -> float:
        """Equal motor speed whose thrust balances the weight."""
        return math.sqrt(self.weight_N / (4.0 * self.thrust_coeff_N_per_radps2))

    @property
    def hover_thrust_fraction(self) -> float:
        """Hover thrust over maximum thrust (PX4's MPC_THR_HOVER in thrust terms)."""
        return self.weight_N / self.max_thrust_N

    @property
    def thrust_to_weight(self) -> float:
        return self.max_thrust_N / self.weight_N



def allocation_matrix(params: QuadrotorParams) -> np.ndarray:
    """Forward X allocation: per-motor thrusts f (N, motors 1-4) to [T, tau_x, tau_y, tau_z].

    ``T`` in N along body z; torques in N m about body FLU axes (roll, pitch, yaw): the
    rotor lift moments and anti-torque moments of eq. 2-3 (Gamma_phi, Gamma_theta,
    Gamma_psi).
    """
    d = params.arm_length_m * _SQRT1_2
    k = params.torque_coeff_m
    return np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [-d, d, d, -d],  # tau_x = sum y_i f_i: left motors (2, 3) roll right side down
            [-d, d, -d, d],  # tau_y = -sum x_i f_i: rear motors (2, 4) pitch nose down
            [-k, -k, k, k],  # CCW rotors (1, 2) react clockwise
        ]
    )


def mix(params: QuadrotorParams, thrust_N: float, torque_Nm: Sequence[float]) -> Vec4:
    """Motor speed commands (rad/s, motors 1-4) for a collective thrust and body torques.

    Inverts :func:`allocation_matrix` (its rows are orthogonal, so the inverse is the
    scaled transpose), then converts per-motor thrust to speed by ``sqrt(f / k_f)``.
    Saturation follows PX4's sequential desaturation in spirit, with priorities

    1. roll and pitch torque: scaled down (keeping their ratio, i.e. the direction of
       the attitude correction) only if their spread alone exceeds the motors' range;
    2. collective thrust: shifted by the least amount that makes room for roll/pitch;
    3. yaw torque: reduced first, to the largest fraction that fits what is left;
    4. every motor clipped to [motor_speed_min_radps, motor_speed_max_radps].

    Non-finite inputs are treated as zero (so a NaN thrust gives idle motors).
    """
    tau_x, tau_y, tau_z = torque_Nm
    thrust_N = thrust_N if _isfinite(thrust_N) else 0.0
    tau_x = tau_x if _isfinite(tau_x) else 0.0
    tau_y = tau_y if _isfinite(tau_y) else 0.0
    tau_z = tau_z if _isfinite(tau_z) else 0.0

    kf, w_min, w_max, f_min, f_max, inv_4d, km, inv_kf = params._mix_k
    rx, ry = tau_x * inv_4d, tau_y * inv_4d
    yz = 0.25 * tau_z / km if km > 0.0 else 0.0

    # Roll/pitch share of each motor (columns of the inverse allocation). Motors 1/2
    # and 3/4 are diagonal opposites, so the shares come in +-pairs.
    a, b = rx + ry, rx - ry  # motor 2 gets +a, motor 3 gets +b
    spread = abs(a) if abs(a) > abs(b) else abs(b)
    if 2.0 * spread > f_max - f_min:
        scale = (f_max - f_min) / (2.0 * spread)
        a, b, spread = a * scale, b * scale, 0.5 * (f_max - f_min)
    collective = 0.25 * thrust_N
    if collective < f_min + spread:
        collective = f_min + spread
    elif collective > f_max - spread:
        collective = f_max - spread
    f1, f2, f3, f4 = collective - a, collective + a, collective + b, collective - b

    # Yaw: the largest fraction of the request that keeps every motor in range. The
    # CCW pair (1, 2) gets -yz, the CW pair (3, 4) +yz.
    if yz != 0.0:
        if yz > 0.0:
            room = min(f1 - f_min, f2 - f_min, f_max - f3, f_max - f4)
        else:
            room = min(f_max - f1, f_max - f2, f3 - f_min, f4 - f_min)
        ay = abs(yz)
        if room < ay:
            yz = yz * (room / ay) if room > 0.0 else 0.0
        f1, f2, f3, f4 = f1 - yz, f2 - yz, f3 + yz, f4 + yz

    w1 = math.sqrt(f1 * inv_kf) if f1 > 0.0 else 0.0
    w2 = math.sqrt(f2 * inv_kf) if f2 > 0.0 else 0.0
    w3 = math.sqrt(f3 * inv_kf) if f3 > 0.0 else 0.0
    w4 = math.sqrt(f4 * inv_kf) if f4 > 0.0 else 0.0
    return (
        w_min if w1 < w_min else (w_max if w1 > w_max else w1),
        w_min if w2 < w_min else (w_max if w2 > w_max else w2),
        w_min if w3 < w_min else (w_max if w3 > w_max else w3),
        w_min if w4 < w_min else (w_max if w4 > w_max else w4),
    )
