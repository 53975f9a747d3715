"""Tracking errors (gcs/core/metrics.py) against cases computed by hand: a straight path
along +x, so arc length is x and the cross-track error is y."""

from __future__ import annotations

import json
import math

import pytest

from gcs.core.control.formation import FormationParams
from gcs.core.control.trajectory import Path
from gcs.core.metrics import PAPER_BOUNDS, SCHEMA, MetricsAccumulator, metrics_document, metrics_table
from helpers import needs_pure_python

STRAIGHT = Path.from_waypoints([[0.0, 0.0], [10.0, 0.0]], spacing_m=0.01)
ABOVE = FormationParams(mode="offset", distance_m=0.0, offset_m=(0.0, 0.0), height_m=1.0)
"""The reference right above the car, 1 m up: x_RF = the car's x, y."""

UAV_KEYS = ("x_max_m", "y_max_m", "z_max_m", "xy_rms_m", "along_max_m", "cross_max_m", "yaw_max_deg",
            "roll_max_deg", "pitch_max_deg")
UGV_KEYS = ("lateral_max_m", "lateral_rms_m", "longitudinal_max_m", "longitudinal_rms_m")


def drive(acc: MetricsAccumulator, rows) -> None:
    """rows: (t, ugv_x, ugv_y, ugv_yaw, s_ref, {name: (pos, rpy)})."""
    for t, x, y, yaw, s_ref, uavs in rows:
        acc.add(t, ugv_xy_m=(x, y), ugv_yaw_rad=yaw, ugv_velocity_mps=(0.3, 0.0), ugv_yaw_rate_radps=0.0,
                s_ref_m=s_ref, uavs=uavs)


def test_a_known_lateral_offset_gives_its_max_and_rms():
    acc = MetricsAccumulator(STRAIGHT, {})
    # +0.05 m (left) for 3 samples, -0.10 m (right) for 1: max 0.10, rms sqrt((3*0.0025+0.01)/4).
    lat = [0.05, 0.05, 0.05, -0.10]
    drive(acc, [(0.01 * i, 1.0 + 0.1 * i, y, 0.0, 1.0 + 0.1 * i, {}) for i, y in enumerate(lat)])
    assert acc.series.ugv_lateral_m == pytest.approx(lat, abs=1e-9)  # sign: left positive
    ugv = acc.summary()["ugv"]
    assert ugv["lateral_max_m"] == pytest.approx(0.10, abs=1e-9)
    assert ugv["lateral_rms_m"] == pytest.approx(math.sqrt((3 * 0.05**2 + 0.10**2) / 4), abs=1e-9)
    assert ugv["longitudinal_max_m"] == pytest.approx(0.0, abs=1e-9)


def test_a_known_longitudinal_lag_is_reference_minus_closest_point():
    acc = MetricsAccumulator(STRAIGHT, {})
    # The car 0.08 m behind the time-parameterised reference, then 0.02 m ahead of it.
    drive(acc, [(0.0, 2.0, 0.0, 0.0, 2.08, {}), (0.01, 2.1, 0.0, 0.0, 2.18, {}), (0.02, 2.2, 0.0, 0.0, 2.18, {})])
    assert acc.series.ugv_longitudinal_m == pytest.approx([0.08, 0.08, -0.02], abs=1e-9)
    ugv = acc.summary()["ugv"]
    assert ugv["longitudinal_max_m"] == pytest.approx(0.08, abs=1e-9)
    assert ugv["longitudinal_rms_m"] == pytest.approx(math.sqrt((2 * 0.08**2 + 0.02**2) / 3), abs=1e-9)
    assert ugv["lateral_max_m"] == pytest.approx(0.0, abs=1e-9)


def test_uav_errors_are_position_minus_the_formation_reference():
    acc = MetricsAccumulator(STRAIGHT, {"uav1": ABOVE})
    rows = [
        (0.0, 1.0, 0.0, 0.0, 1.0, {"uav1": ((1.05, -0.03, 1.02), (0.0, 0.0, 0.0))}),
        (0.01, 1.1, 0.0, 0.0, 1.1, {"uav1": ((1.08, 0.04, 0.90), (0.0, 0.0, 0.0))}),
    ]
    drive(acc, rows)
    u = acc.series.uav["uav1"]
    assert u["ex"] == pytest.approx([0.05, -0.02], abs=1e-9)
    assert u["ey"] == pytest.approx([-0.03, 0.04], abs=1e-9)
    assert u["ez"] == pytest.approx([0.02, -0.10], abs=1e-9)
    assert [c for xy in u["ref_xy"] for c in xy] == pytest.approx([1.0, 0.0, 1.1, 0.0])
    s = acc.summary()["followers"]["uav1"]
    assert s["x_max_m"] == pytest.approx(0.05)
    assert s["y_max_m"] == pytest.approx(0.04)
    assert s["z_max_m"] == pytest.approx(0.10)
    # xy rms is over the horizontal distance: |(0.05,-0.03)|^2 = 0.0034, |(-0.02,0.04)|^2 = 0.0020.
    assert s["xy_rms_m"] == pytest.approx(math.sqrt((0.0034 + 0.0020) / 2))


def test_eq5_reference_sits_distance_l_from_the_leader_towards_the_follower():
    eq5 = FormationParams(mode="eq5", distance_m=0.5, offset_m=(0.0, 0.0), height_m=1.0)
    acc = MetricsAccumulator(STRAIGHT, {"uav1": eq5})
    # Follower 0.8 m behind the car: the reference is 0.5 m behind, so x error = -0.3.
    drive(acc, [(0.0, 3.0, 0.0, 0.0, 3.0, {"uav1": ((2.2, 0.0, 1.0), (0.0, 0.0, 0.0))})])
    u = acc.series.uav["uav1"]
    assert u["ref_xy"][0] == pytest.approx((2.5, 0.0))
    assert u["ex"] == pytest.approx([-0.3]) and u["ey"] == pytest.approx([0.0])


def test_yaw_error_wraps_across_plus_minus_pi():
    acc = MetricsAccumulator(STRAIGHT, {"uav1": ABOVE})
    # The car at +179 deg, the UAV at -179 deg: 2 deg apart, not 358.
    car = math.radians(179.0)
    drive(acc, [(0.0, 1.0, 0.0, car, 1.0, {"uav1": ((1.0, 0.0, 1.0), (0.0, 0.0, math.radians(-179.0)))})])
    assert acc.series.uav["uav1"]["eyaw"][0] == pytest.approx(math.radians(2.0))
    assert acc.summary()["uav"]["yaw_max_deg"] == pytest.approx(2.0)


def test_roll_and_pitch_maxima_are_absolute_angles_in_degrees():
    acc = MetricsAccumulator(STRAIGHT, {"uav1": ABOVE})
    rpys = [(math.radians(3.0), math.radians(-1.0), 0.0), (math.radians(-4.5), math.radians(2.0), 0.0)]
    drive(acc, [(0.01 * i, 1.0, 0.0, 0.0, 1.0, {"uav1": ((1.0, 0.0, 1.0), rpy)}) for i, rpy in enumerate(rpys)])
    uav = acc.summary()["uav"]
    assert uav["roll_max_deg"] == pytest.approx(4.5)
    assert uav["pitch_max_deg"] == pytest.approx(2.0)


def test_uav_summary_is_the_worst_follower_per_key():
    acc = MetricsAccumulator(STRAIGHT, {"a": ABOVE, "b": ABOVE})
    drive(acc, [(0.0, 1.0, 0.0, 0.0, 1.0, {
        "a": ((1.10, 0.0, 1.0), (0.0, 0.0, 0.0)),  # worse in x
        "b": ((1.0, 0.0, 1.0), (math.radians(7.0), 0.0, 0.0)),  # worse in roll
    })])
    s = acc.summary()
    assert s["uav"]["x_max_m"] == pytest.approx(0.10) and s["followers"]["b"]["x_max_m"] == pytest.approx(0.0)
    assert s["uav"]["roll_max_deg"] == pytest.approx(7.0) and s["followers"]["a"]["roll_max_deg"] == 0.0


def test_metrics_document_has_the_schema_fields():
    acc = MetricsAccumulator(STRAIGHT, {"uav1": ABOVE}, source="mocap")
    drive(acc, [(0.0, 1.0, 0.02, 0.0, 1.0, {"uav1": ((1.0, 0.0, 1.0), (0.0, 0.0, 0.0))})])
    fs = [{"kind": "uav_disarmed", "t_s": 3.0, "detail": "x"}]
    doc = metrics_document(acc, completed=False, sim_time_s=12.0, wall_time_s=0.25, failsafes=fs)
    assert doc["schema"] == SCHEMA == "tandem.metrics.v1"
    assert set(doc) == {"schema", "completed", "source", "sim_time_s", "wall_time_s", "realtime_factor",
                        "ugv", "uav", "followers", "failsafes"}
    assert doc["completed"] is False and doc["source"] == "mocap"
    assert doc["realtime_factor"] == pytest.approx(48.0)
    assert set(doc["ugv"]) == set(UGV_KEYS) and set(doc["uav"]) == set(UAV_KEYS)
    assert set(doc["followers"]["uav1"]) == set(UAV_KEYS)
    assert doc["ugv"]["lateral_max_m"] == pytest.approx(0.02)
    assert doc["failsafes"] == fs and doc["failsafes"] is not fs  # a copy: later failsafes do not leak in
    # No wall time (nothing ran): a factor of 0, not a division by zero.
    assert metrics_document(acc, completed=True, sim_time_s=1.0, wall_time_s=0.0, failsafes=[])["realtime_factor"] == 0.0


def test_no_cooperative_samples_give_nan_not_zero():
    """An empty run must not look perfect: every error is NaN (the recorder writes null)."""
    acc = MetricsAccumulator(STRAIGHT, {"uav1": ABOVE})
    doc = metrics_document(acc, completed=False, sim_time_s=0.0, wall_time_s=1.0, failsafes=[])
    assert all(math.isnan(doc["ugv"][k]) for k in UGV_KEYS)
    assert all(math.isnan(doc["uav"][k]) for k in UAV_KEYS)
    # Without any follower the worst-of is NaN too (max over nothing).
    empty = MetricsAccumulator(STRAIGHT, {}).summary()
    assert all(math.isnan(empty["uav"][k]) for k in UAV_KEYS) and empty["followers"] == {}
    with pytest.raises(ValueError):
        json.dumps(doc, allow_nan=False)  # why the recorder must clean it


def test_metrics_table_lists_every_figure_beside_the_paper_bound():
    acc = MetricsAccumulator(STRAIGHT, {"uav1": ABOVE})
    drive(acc, [(0.0, 1.0, 0.05, 0.0, 1.0, {"uav1": ((1.0, 0.0, 1.0), (0.0, 0.0, 0.0))})])
    doc = metrics_document(acc, completed=True, sim_time_s=30.0, wall_time_s=0.5,
                           failsafes=[{"kind": "a"}, {"kind": "b"}])
    table = metrics_table(doc)
    lines = table.splitlines()
    assert lines[0].split() == ["metric", "value", "paper"]
    by_name = {ln.split()[0]: ln for ln in lines[1:]}
    for (group, key), bound in PAPER_BOUNDS.items():
        assert f"<= {bound}" in by_name[f"{group}.{key}"]
    assert "0.0500" in by_name["ugv.lateral_max_m"]
    assert "paper" not in by_name["uav.xy_rms_m"] and "<=" not in by_name["uav.xy_rms_m"]  # no bound for rms
    assert by_name["completed"].split()[1] == "True"
    assert by_name["realtime_factor"].split()[1] == "60.0000"
    assert by_name["failsafes"].split()[1] == "2"
    assert len(lines) == 1 + len(UGV_KEYS) + len(UAV_KEYS) + 4


@needs_pure_python("patches formation_reference (vacuous when compiled)")
def test_scoring_does_not_use_the_controllers_formation_reference(monkeypatch):
    # A wrong eq. 5 in the controller must show in the score: metrics computes x_RF from
    # the paper's definition itself, so corrupting the controller's function changes nothing.
    import gcs.core.control.formation as formation

    def wrong(*args, **kwargs):
        raise AssertionError("metrics must not call the controller's formation_reference")

    monkeypatch.setattr(formation, "formation_reference", wrong)
    # And any name metrics may have imported it under (raising=False: absent is fine).
    import gcs.core.metrics as metrics_mod

    monkeypatch.setattr(metrics_mod, "formation_reference", wrong, raising=False)
    eq5 = FormationParams(mode="eq5", distance_m=0.5, offset_m=(0.0, 0.0), height_m=1.0)
    acc = MetricsAccumulator(STRAIGHT, {"uav1": eq5})
    # Leader at (2, 0), follower 1 m away along (-0.6, 0.8).
    drive(acc, [(0.0, 2.0, 0.0, 0.0, 2.0, {"uav1": ((2.0 - 0.6, 0.8, 1.0), (0.0, 0.0, 0.0))})])
    u = acc.series.uav["uav1"]
    # |(-0.6, 0.8)| = 1: x_RF = leader + 0.5 (-0.6, 0.8).
    assert u["ref_xy"][0] == pytest.approx((2.0 - 0.3, 0.4))
    assert (u["ex"][0], u["ey"][0]) == pytest.approx((-0.3, 0.4))


def test_eq5_lag_around_the_ugv_shows_in_along_and_cross_not_in_x_y():
    # The eq. 5 follower exactly L from the car but beside it (left), not behind: x/y error
    # is zero (the reference is on its own line), along/cross from the point L behind is
    # (+L, +L): it is L ahead of that point and L to its left.
    eq5 = FormationParams(mode="eq5", distance_m=0.5, offset_m=(0.0, 0.0), height_m=1.0)
    acc = MetricsAccumulator(STRAIGHT, {"uav1": eq5})
    drive(acc, [(0.0, 3.0, 0.0, 0.0, 3.0, {"uav1": ((3.0, 0.5, 1.0), (0.0, 0.0, 0.0))})])
    u = acc.series.uav["uav1"]
    assert (u["ex"][0], u["ey"][0]) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert (u["e_along"][0], u["e_cross"][0]) == pytest.approx((0.5, 0.5))
    s = acc.summary()["followers"]["uav1"]
    assert s["x_max_m"] == pytest.approx(0.0, abs=1e-12) and s["along_max_m"] == pytest.approx(0.5)
    assert s["cross_max_m"] == pytest.approx(0.5)


@pytest.mark.parametrize("yaw", [0.0, 0.9, -2.4])
def test_along_and_cross_track_are_the_offset_error_on_the_ugv_heading(yaw):
    # Offset mode, UGV heading yaw: a UAV 0.04 m ahead of and 0.03 m to the right of its
    # offset point (in the UGV's frame) scores along +0.04, cross -0.03 at any heading,
    # while its world x/y errors are that vector rotated by the heading.
    side = FormationParams(mode="offset", distance_m=0.0, offset_m=(-0.2, 0.6), height_m=1.0)
    acc = MetricsAccumulator(STRAIGHT, {"uav1": side})
    c, s = math.cos(yaw), math.sin(yaw)
    ref = (1.0 + c * -0.2 - s * 0.6, 0.0 + s * -0.2 + c * 0.6)
    err = (c * 0.04 - s * -0.03, s * 0.04 + c * -0.03)
    drive(acc, [(0.0, 1.0, 0.0, yaw, 1.0, {"uav1": ((ref[0] + err[0], ref[1] + err[1], 1.0), (0.0, 0.0, yaw))})])
    u = acc.series.uav["uav1"]
    assert (u["ex"][0], u["ey"][0]) == pytest.approx(err, abs=1e-12)
    assert (u["e_along"][0], u["e_cross"][0]) == pytest.approx((0.04, -0.03), abs=1e-12)
