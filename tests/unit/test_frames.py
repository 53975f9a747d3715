"""ENU/NED, FLU/FRD, Motive Y-up and quaternion conventions (gcs/frames.py)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gcs.core import frames

angles = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
small = st.floats(min_value=-1.4, max_value=1.4, allow_nan=False)


def test_wrap_pi_range_and_identity():
    assert frames.wrap_pi(math.pi) == pytest.approx(math.pi)
    assert frames.wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert frames.wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert frames.wrap_pi(0.25) == pytest.approx(0.25)
    assert frames.wrap_pi(0.25 + 8 * math.pi) == pytest.approx(0.25)


@settings(max_examples=200, deadline=None)
@given(roll=small, pitch=small, yaw=angles)
def test_euler_round_trip_and_scipy_agreement(roll, pitch, yaw):
    q = frames.quat_from_euler(roll, pitch, yaw)
    r2, p2, y2 = frames.euler_from_quat(q)
    assert (r2, p2, y2) == pytest.approx((roll, pitch, yaw), abs=1e-9)
    # scipy's intrinsic ZYX is the paper's psi-theta-phi order; scipy stores xyzw.
    w, x, y, z = q
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    assert np.allclose(np.abs(np.dot(ref, [x, y, z, w])), 1.0, atol=1e-9)


def test_quat_rotate_matches_matrix():
    q = frames.quat_from_euler(0.1, -0.2, 0.7)
    w, x, y, z = q
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    v = (0.3, -1.2, 2.0)
    assert frames.quat_rotate(q, v) == pytest.approx(tuple(R @ np.array(v)), abs=1e-12)


def test_enu_ned_vectors():
    assert frames.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert frames.ned_to_enu(frames.enu_to_ned((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)
    assert frames.flu_to_frd((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)


@pytest.mark.parametrize(
    ("yaw_enu", "yaw_ned"),
    [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, -math.pi / 2), (-math.pi / 2, math.pi)],
)
def test_yaw_enu_ned(yaw_enu, yaw_ned):
    # ENU yaw 0 faces east; NED yaw (from north, clockwise) of east is +90 deg.
    assert frames.wrap_pi(frames.yaw_enu_to_ned(yaw_enu) - yaw_ned) == pytest.approx(0.0, abs=1e-12)
    assert frames.wrap_pi(frames.yaw_ned_to_enu(yaw_ned) - yaw_enu) == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(roll=small, pitch=small, yaw=angles)
def test_attitude_quaternion_enu_to_ned(roll, pitch, yaw):
    """A body vector mapped FLU->FRD and rotated by the NED attitude equals the
    ENU-rotated vector mapped ENU->NED: the two quaternions are one attitude."""
    q_enu = frames.quat_from_euler(roll, pitch, yaw)
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    v_flu = (0.4, -0.7, 1.3)
    lhs = frames.quat_rotate(q_ned, frames.flu_to_frd(v_flu))
    rhs = frames.enu_to_ned(frames.quat_rotate(q_enu, v_flu))
    assert lhs == pytest.approx(rhs, abs=1e-9)
    back = frames.quat_ned_frd_to_enu_flu(q_ned)
    assert np.allclose(np.abs(np.dot(back, q_enu)), 1.0, atol=1e-9)


def test_ned_euler_of_level_east_heading():
    # Level, facing east in ENU: in NED this is roll 0, pitch 0, yaw +90 deg.
    q_ned = frames.quat_enu_flu_to_ned_frd(frames.quat_from_euler(0.0, 0.0, 0.0))
    assert frames.euler_from_quat(q_ned) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-12)
    # ENU/FLU pitch +0.2 turns the nose down (about +y, the left axis); FRD's positive
    # pitch is nose up, so the same attitude has NED pitch -0.2.
    r, p, y = frames.euler_from_quat(frames.quat_enu_flu_to_ned_frd(frames.quat_from_euler(0.0, 0.2, 0.0)))
    assert p == pytest.approx(-0.2, abs=1e-12)


def test_motive_yup():
    # Motive: x east, y up, z south.
    assert frames.motive_yup_to_enu((1.0, 2.0, 3.0)) == (1.0, -3.0, 2.0)
    # A body yawed +90 deg (CCW seen from above) in ENU is a rotation about Motive's +y.
    q_yup = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)
    roll, pitch, yaw = frames.euler_from_quat(frames.quat_motive_yup_to_enu(q_yup))
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-12)


def test_normalize_rejects_zero_and_nan():
    with pytest.raises(ValueError):
        frames.quat_normalize((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        frames.quat_normalize((math.nan, 0.0, 0.0, 1.0))
