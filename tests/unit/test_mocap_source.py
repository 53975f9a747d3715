"""The mocap bridge's pure half (gcs/adapters/mocap_source.py) and its [mocap.source] config."""

import math
import os

import pytest

from gcs.adapters.mocap_source import RateBook, pose_to_enu
from gcs.config import ConfigError, load_config
from gcs.core.frames import euler_from_quat, quat_from_euler


def motive_yaw(psi_rad):
    """A turn by psi about Motive's up axis (+Y), as (w, x, y, z)."""
    return (math.cos(psi_rad / 2), 0.0, math.sin(psi_rad / 2), 0.0)


def test_y_up_keeps_x_puts_motive_y_up_and_motive_z_south():
    p, q = pose_to_enu((1.5, 0.8, -2.0), (1.0, 0.0, 0.0, 0.0), "y")
    assert p == pytest.approx((1.5, 2.0, 0.8))
    assert euler_from_quat(q) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize("psi", [0.4, -1.2, 2.9])
def test_y_up_turn_about_motive_up_is_enu_yaw(psi):
    _, q = pose_to_enu((0.0, 0.0, 0.0), motive_yaw(psi), "y")
    roll, pitch, yaw = euler_from_quat(q)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert yaw == pytest.approx(psi, abs=1e-12)


def test_y_up_body_axes_map_like_world_axes():
    # A body pitched nose-up in ENU seen from Motive: Motive's frame rotates the ENU
    # vectors by -90 deg about x; back through pose_to_enu it must be the same attitude.
    from gcs.core.frames import quat_conjugate, quat_multiply

    r = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)  # ENU <- Motive
    q_enu = quat_from_euler(0.2, -0.3, 1.0)
    q_motive = quat_multiply(quat_multiply(quat_conjugate(r), q_enu), r)
    _, q = pose_to_enu((0, 0, 0), q_motive, "y")
    assert euler_from_quat(q) == pytest.approx((0.2, -0.3, 1.0), abs=1e-12)


def test_z_up_is_enu_as_streamed_and_normalised():
    p, q = pose_to_enu((1.0, 2.0, 3.0), (2.0, 0.0, 0.0, 0.0), "z")
    assert p == (1.0, 2.0, 3.0)
    assert q == pytest.approx((1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        pose_to_enu((0, 0, 0), (1, 0, 0, 0), "x")


def test_rate_book_rates_ages_missing_and_band():
    t0 = 10_000_000_000
    book = RateBook(["ugv1", "uav1"], rate_min_hz=100.0, rate_max_hz=200.0, t_start_ns=t0)
    period = 1_000_000_000 // 120
    for i in range(1, 241):  # 2 s at 120 Hz; uav1 only in every other frame (60 Hz)
        t = t0 + i * period
        tracked = {"ugv1": t - 5_000_000}
        if i % 2 == 0:
            tracked["uav1"] = t - 5_000_000
        book.frame(t, tracked)
    now = t0 + 240 * period
    rep = book.report(now)
    assert rep["rate_hz"] == pytest.approx(120.0, abs=1.5)
    assert rep["body_rate_hz"]["ugv1"] == pytest.approx(120.0, abs=1.5)
    assert rep["body_rate_hz"]["uav1"] == pytest.approx(60.0, abs=1.5)
    assert rep["body_age_s"]["ugv1"] == pytest.approx(0.005)
    assert rep["missing"] == []
    assert any(w.startswith("uav1 at 6") and "outside [100, 200] Hz" in w for w in rep["warnings"]) and not any("ugv1" in w for w in rep["warnings"])
    assert book.frames == 240

    # ugv1 then lost for over a second: missing, warned, its age grows from its last exposure.
    for i in range(241, 400):
        t = t0 + i * period
        book.frame(t, {"uav1": t})
    rep = book.report(t0 + 399 * period)
    assert rep["missing"] == ["ugv1"]
    assert "ugv1 not tracked in the last second" in rep["warnings"]
    assert rep["body_age_s"]["ugv1"] == pytest.approx((399 - 240) * period / 1e9 + 0.005, abs=1e-6)


def test_rate_book_no_band_warning_in_the_first_second():
    t0 = 0
    book = RateBook(["a"], rate_min_hz=100.0, rate_max_hz=200.0, t_start_ns=t0)
    book.frame(100_000_000, {"a": 100_000_000})
    rep = book.report(200_000_000)
    assert rep["rate_hz"] == pytest.approx(5.0)  # one frame in 0.2 s
    assert rep["warnings"] == []
    rep = book.report(1_500_000_000)  # the frame has left the window: nothing in the last second
    assert rep["rate_hz"] == 0.0 and rep["missing"] == ["a"]
    assert any("frame rate 0.0 Hz" in w for w in rep["warnings"])


MC = {"mavlink": {"vision_path": "gcs"},
      "mocap": {"source": {"backend": "motioncapture", "hostname": "10.0.0.2", "bodies": {"ugv1": "car", "uav1": "drone"}}}}


def _with(**source):
    return {**MC, "mocap": {"source": {**MC["mocap"]["source"], **source}}}


def test_default_is_zenoh_and_motioncapture_loads():
    assert load_config().mocap.source.backend == "zenoh"
    src = load_config(overrides=MC).mocap.source
    assert (src.system, src.up_axis, src.bodies) == ("optitrack", "y", {"ugv1": "car", "uav1": "drone"})


@pytest.mark.parametrize("overrides, key, reason", [
    (_with(bodies={"ugv1": "car", "uav1": "drone", "uav9": "x"}), "mocap.source.bodies", "unknown ['uav9']"),
    (_with(system="kinect"), "mocap.source.system", "'kinect' is not one of"),
    (_with(hostname=""), "mocap.source.hostname", "required"),
    (_with(rate_min_hz=300.0, rate_max_hz=200.0), "mocap.source.rate_min_hz", "<= rate_max_hz"),
    (_with(up_axis="x"), "mocap.source.up_axis", "Invalid enum value"),
    (_with(connect_timeout_s=0.0), "mocap.source.connect_timeout_s", "Expected"),
    (_with(options={"hostname": "a"}), "mocap.source.options", "own key"),
    (_with(bodies={"ugv1": "same", "uav1": "same"}), "mocap.source.bodies", "unique"),
    ({**MC, "mavlink": {"vision_path": "direct"}}, "mocap.source.backend", 'vision_path = "gcs"'),
])
def test_bad_source_names_key_and_reason(overrides, key, reason):
    with pytest.raises(ConfigError) as exc:
        load_config(overrides=overrides)
    assert exc.value.key == key
    assert reason in exc.value.reason


def test_bodies_must_cover_every_vehicle():
    # Overrides merge into the default mapping, so replace it from a dict config.
    from gcs.config import config_from_dict, config_to_dict

    d = config_to_dict(load_config(overrides=MC))
    d["mocap"]["source"]["bodies"] = {"ugv1": "car"}
    with pytest.raises(ConfigError) as exc:
        config_from_dict(d)
    assert exc.value.key == "mocap.source.bodies" and "missing ['uav1']" in exc.value.reason


@pytest.mark.parametrize("position, quat", [
    ((math.nan, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
    ((0.0, math.inf, 1.0), (1.0, 0.0, 0.0, 0.0)),
    ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)),
    ((0.0, 0.0, 1.0), (math.nan, 0.0, 0.0, 0.0)),
    ((0.0, 0.0, 1.0), (1.0, math.inf, 0.0, 0.0)),
])
@pytest.mark.parametrize("up_axis", ["y", "z"])
def test_an_unusable_pose_is_a_bad_pose(position, quat, up_axis):
    from gcs.adapters.mocap_source import BadPose

    with pytest.raises(BadPose):
        pose_to_enu(position, quat, up_axis)


def test_one_bad_body_is_dropped_for_its_frame_counted_and_the_others_go_out():
    # What the bridge does with each frame from its reader (gcs/processes/mocap_bridge.py).
    from gcs.processes.mocap_bridge import frame_poses

    t0 = 10_000_000_000
    book = RateBook(["ugv1", "uav1"], rate_min_hz=1.0, rate_max_hz=1000.0, t_start_ns=t0)
    vehicle_of = {"car": "ugv1", "drone": "uav1"}
    good_car = ["car", 1.0, 2.0, 0.1, 1.0, 0.0, 0.0, 0.0]
    frames = [
        [good_car, ["drone", 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]],        # zero quaternion
        [good_car, ["drone", math.nan, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]],   # NaN position
        [good_car, ["drone", 0.5, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0]],        # fine again
    ]
    out = []
    for i, bodies in enumerate(frames):
        t = t0 + (i + 1) * 10_000_000
        poses = frame_poses(bodies, vehicle_of, "z", book, t)
        book.frame(t, {v: t for v, _, _ in poses})
        out.append([v for v, _, _ in poses])
    assert out == [["ugv1"], ["ugv1"], ["ugv1", "uav1"]]
    assert book.dropped == {"ugv1": 0, "uav1": 2}
    warnings = book.report(t0 + 40_000_000)["warnings"]
    assert any(w.startswith("uav1: 2 pose(s) dropped in the last second") and "non-finite position" in w
               for w in warnings), warnings
    # A second later the drops are out of the window: the warning clears, the count stays.
    later = t0 + 2_000_000_000
    assert not any("dropped" in w for w in book.report(later)["warnings"]) and book.dropped["uav1"] == 2


def test_the_bridge_config_is_never_readable_by_others(tmp_path, monkeypatch):
    # BridgeSupervisor writes the GCS's config (it may hold a signing key) for its child:
    # the file must be 0600 while it is written, not only after a chmod.
    import threading

    from gcs.processes import mocap_bridge

    modes = []
    real_save = mocap_bridge.save_config

    def save_and_look(cfg, path):
        out = real_save(cfg, path)
        modes.append(path.stat().st_mode & 0o777)
        return out

    monkeypatch.setattr(mocap_bridge, "save_config", save_and_look)
    (tmp_path / "mocap_bridge.toml").write_text("old")
    (tmp_path / "mocap_bridge.toml").chmod(0o644)  # a previous run's file with a loose mode
    old_umask = os.umask(0o022)
    try:
        sup = mocap_bridge.BridgeSupervisor(load_config(), tmp_path)
        sup._thread = threading.Thread(target=lambda: None)  # no child process in a unit test
        with sup:
            pass
    finally:
        os.umask(old_umask)
    assert modes == [0o600]
    assert (tmp_path / "mocap_bridge.toml").stat().st_mode & 0o777 == 0o600
    assert load_config(tmp_path / "mocap_bridge.toml") == load_config()
