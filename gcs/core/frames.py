"""Frame and rotation conventions, in one place.

Inside tandem the world frame is ENU (x east, y north, z up; yaw counter-clockwise
from +x, as the paper has it), the body frame is FLU (forward, left, up), and
quaternions are ``(w, x, y, z)`` rotating body vectors into the world. Euler angles are
ZYX (yaw psi, then pitch theta, then roll phi: the paper's R_b^e in the order
psi-theta-phi).

Two boundaries use other conventions and convert here, nowhere else:

- MAVLink (PX4/ArduPilot) uses NED world and FRD body frames.
- OptiTrack Motive streams in a Y-up frame by default; the mocap adapter maps its axes
  through :func:`motive_yup_to_enu` and :func:`quat_motive_yup_to_enu`.

All functions take and return plain tuples of floats so they can sit on hot paths
without numpy's per-call overhead on tiny arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_SQRT1_2 = math.sqrt(0.5)


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Quaternion (w, x, y, z) of the ZYX Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q: Sequence[float]) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) in rad of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    sinp = 2.0 * (w * y - z * x)
    # Clamp: rounding can push |sinp| a hair past 1 at +-90 deg pitch.
    sinp = 1.0 if sinp > 1.0 else (-1.0 if sinp < -1.0 else sinp)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(sinp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def yaw_from_quat(q: Sequence[float]) -> float:
    """Heading (ZYX yaw) in rad of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a * b of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Sequence[float]) -> Quat:
    w, x, y, z = q
    return (w, -x, -y, -z)


def quat_normalize(q: Sequence[float]) -> Quat:
    """Unit quaternion with w >= 0 (one sign for each rotation, so comparisons work)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise quaternion {tuple(q)!r}")
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """Rotate vector v by unit quaternion q (body to world for an attitude quaternion)."""
    w, x, y, z = q
    vx, vy, vz = v
    # v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


# --- MAVLink boundary: ENU/FLU <-> NED/FRD -------------------------------------------

# The rotation taking ENU world axes to NED world axes swaps x and y and flips z; the
# body FLU -> FRD change flips y and z. For attitude quaternions:
#   q_ned_frd = Q_ENU2NED * q_enu_flu * Q_FLU2FRD^-1
# with Q_ENU2NED the quaternion of (x<->y, z -> -z) and Q_FLU2FRD a 180 deg roll.
_Q_ENU_TO_NED: Quat = (0.0, _SQRT1_2, _SQRT1_2, 0.0)
_Q_FLU_TO_FRD: Quat = (0.0, 1.0, 0.0, 0.0)


def enu_to_ned(v: Sequence[float]) -> Vec3:
    """A world vector (position, velocity) from ENU to NED."""
    return (v[1], v[0], -v[2])


def ned_to_enu(v: Sequence[float]) -> Vec3:
    """A world vector (position, velocity) from NED to ENU (the same swap, its own inverse)."""
    return (v[1], v[0], -v[2])


def flu_to_frd(v: Sequence[float]) -> Vec3:
    """A body vector (rates, forces) from FLU to FRD."""
    return (v[0], -v[1], -v[2])


def frd_to_flu(v: Sequence[float]) -> Vec3:
    return (v[0], -v[1], -v[2])


def quat_enu_flu_to_ned_frd(q: Sequence[float]) -> Quat:
    """Attitude quaternion (w, x, y, z) from ENU/FLU to NED/FRD (MAVLink's)."""
    return quat_normalize(
        quat_multiply(quat_multiply(_Q_ENU_TO_NED, q), quat_conjugate(_Q_FLU_TO_FRD))
    )


def quat_ned_frd_to_enu_flu(q: Sequence[float]) -> Quat:
    """Attitude quaternion (w, x, y, z) from NED/FRD (MAVLink's) to ENU/FLU."""
    return quat_normalize(
        quat_multiply(quat_multiply(quat_conjugate(_Q_ENU_TO_NED), q), _Q_FLU_TO_FRD)
    )


def yaw_enu_to_ned(yaw_rad: float) -> float:
    """Heading: ENU's counter-clockwise-from-east to NED's clockwise-from-north."""
    return wrap_pi(0.5 * math.pi - yaw_rad)


def yaw_ned_to_enu(yaw_rad: float) -> float:
    return wrap_pi(0.5 * math.pi - yaw_rad)


# --- Mocap boundary: Motive Y-up -> ENU ----------------------------------------------


def motive_yup_to_enu(v: Sequence[float]) -> Vec3:
    """Motive's default Y-up frame (x, y up, z) to ENU, with Motive's +x as east and
    Motive's +z pointing south (a right-handed Y-up frame: x east, y up, z = x cross y
    = south)."""
    return (v[0], -v[2], v[1])


def quat_motive_yup_to_enu(q: Sequence[float]) -> Quat:
    """A rigid body's orientation (w, x, y, z) streamed in Motive's Y-up frame to ENU.

    Motive's body frame is defined at calibration to coincide with its world frame, so
    the body axes are remapped by the same rotation as the world axes (a +90 deg
    rotation about x): q_enu = R * q_yup * R^-1.
    """
    r = (_SQRT1_2, _SQRT1_2, 0.0, 0.0)
    return quat_normalize(quat_multiply(quat_multiply(r, q), quat_conjugate(r)))
