"""The station core: preflight gating, requests with retry, setpoints per phase, failsafes."""

import math

import pytest

from gcs.config import load_config
from gcs.core.frames import quat_from_euler
from gcs.core.mission import Phase
from gcs.core.station import Station, UavStatus, UgvStatus


def feed(st: Station, t: float, *, uav_z: float = 0.0, skip=()):
    cfg = st.cfg
    yaw = st.path.heading_at(0.0)
    if cfg.ugv.name not in skip:
        st.on_mocap(cfg.ugv.name, t, (*cfg.ugv.start_m, 0.15), quat_from_euler(0, 0, yaw))
    for f in cfg.team.followers:
        if f.name not in skip:
            st.on_mocap(f.name, t, (*f.start_m, uav_z), quat_from_euler(0, 0, yaw))


def statuses(st, **kw):
    base = dict(connected=True, armed=False, offboard=False, landed=True)
    base.update(kw)
    return {f.name: UavStatus(**base) for f in st.cfg.team.followers}


UGV = UgvStatus(alive=True, speed_mps=0.0)


def test_preflight_waits_for_everything_then_requests_offboard_then_arm_with_retry():
    st = Station(load_config())
    out = st.step(0.0, uavs=statuses(st), ugv=UGV)
    assert out.phase == Phase.PREFLIGHT and out.setpoints["uav1"] is None  # nothing tracked yet
    feed(st, 0.0)
    out = st.step(0.01, uavs=statuses(st, connected=False), ugv=UGV)
    assert out.phase == Phase.PREFLIGHT  # UAV link not up
    out = st.step(0.02, uavs=statuses(st), ugv=UGV)
    assert out.phase == Phase.ARMING
    sp = out.setpoints["uav1"]
    assert sp.thrust == 0.0  # setpoints stream (idle) before OFFBOARD is requested
    requests = []
    t = 0.02
    for _ in range(200):  # 2 s at 100 Hz, still not in offboard
        t += 0.01
        feed(st, t)
        requests += [(round(t, 2), r.action) for r in st.step(t, uavs=statuses(st), ugv=UGV).requests]
    offboard = [rt for rt, a in requests if a == "offboard"]
    assert len(offboard) == 2 and offboard[0] >= 0.32 and offboard[1] - offboard[0] == pytest.approx(1.0, abs=0.011)
    assert not [a for _, a in requests if a == "arm"]  # arm only once offboard
    t += 0.01
    feed(st, t)
    out = st.step(t, uavs=statuses(st, offboard=True), ugv=UGV)
    assert [r.action for r in out.requests] == ["arm"]
    t += 0.01
    feed(st, t)
    out = st.step(t, uavs=statuses(st, offboard=True, armed=True, landed=False), ugv=UGV)
    assert out.phase == Phase.TAKEOFF
    t += 0.5
    feed(st, t)
    out = st.step(t, uavs=statuses(st, offboard=True, armed=True, landed=False), ugv=UGV)
    ref = out.followers["uav1"].reference
    assert 0.0 < ref.position_m[2] < 1.0 and ref.velocity_mps[2] == pytest.approx(0.5)
    assert out.setpoints["uav1"].thrust > st.cfg.uav.position.hover_thrust  # climbing from rest


def test_mocap_loss_in_flight_is_a_failsafe_that_lands_and_never_emits_nan():
    st = Station(load_config())
    t = 0.0
    feed(st, t)
    st.step(t, uavs=statuses(st), ugv=UGV)
    flying = statuses(st, offboard=True, armed=True, landed=False)
    for _ in range(100):
        t += 0.01
        feed(st, t, uav_z=0.5)
        out = st.step(t, uavs=flying, ugv=UGV)
    assert out.phase == Phase.TAKEOFF
    events, requests = [], []
    for _ in range(60):  # the UAV's body disappears for 0.6 s
        t += 0.01
        feed(st, t, uav_z=0.5, skip=("uav1",))
        out = st.step(t, uavs=flying, ugv=UGV)
        events += out.events
        requests += [r.action for r in out.requests]
        sp = out.setpoints["uav1"]
        if sp is not None:  # while the pose is still fresh enough to fly on
            assert all(map(math.isfinite, (sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust)))
        assert out.drive.speed_mps == 0.0
    # Without its pose the GCS stops streaming and hands the UAV to its own landing.
    assert out.setpoints["uav1"] is None
    assert requests.count("land") == 1  # then retried once a second
    assert out.phase == Phase.LANDING
    assert st.mission.failsafes[0]["kind"] == "mocap_lost"
    assert [e.data["kind"] for e in events if e.kind == "failsafe"] == ["mocap_lost"]
    assert [e.data["to"] for e in events if e.kind == "phase"] == ["landing"]


def test_unknown_bodies_and_bad_samples_are_counted():
    st = Station(load_config())
    assert not st.on_mocap("nobody", 0.0, (0, 0, 0), (1, 0, 0, 0))
    assert st.mocap_unknown == 1
    assert st.on_mocap("uav1", 0.0, (0, 0, 0), (1, 0, 0, 0))
    assert not st.on_mocap("uav1", 0.01, (math.nan, 0, 0), (1, 0, 0, 0))
    assert st.mocap_rejected == 1
