"""The station fails safe on implausible mocap (a spoofed or broken source), not only on
missing mocap: a 1 kHz stream of 5 m jumps next to the real poses."""

import math

from gcs.config import load_config
from gcs.core.frames import quat_from_euler
from gcs.core.mission import Phase
from gcs.core.station import Station, UavStatus, UgvStatus

UGV = UgvStatus(alive=True, speed_mps=0.0)


def test_a_flood_of_jumped_poses_is_a_mocap_implausible_failsafe_and_never_moves_the_uav():
    cfg = load_config()
    st = Station(cfg)
    f = cfg.team.followers[0]
    yaw = st.path.heading_at(0.0)
    q = quat_from_euler(0, 0, yaw)

    def feed(t, z):
        st.on_mocap(cfg.ugv.name, t, (*cfg.ugv.start_m, 0.15), q, arrival_s=t + 0.008)
        st.on_mocap(f.name, t, (*f.start_m, z), q, arrival_s=t + 0.008)

    flying = {f.name: UavStatus(connected=True, armed=True, offboard=True, landed=False)}
    t = 0.0
    feed(t, 0.0)
    st.step(t + 0.008, uavs={f.name: UavStatus(connected=True, armed=False, offboard=False, landed=True)}, ugv=UGV)
    for _ in range(100):
        t += 0.01
        feed(t, 0.5)
        st.step(t + 0.008, uavs=flying, ugv=UGV)
    assert st.mission.phase == Phase.TAKEOFF and not st.mission.failsafes
    events = []
    for _ in range(50):  # 0.5 s: real poses at 100 Hz, fake ones 5 m off at 1 kHz
        t += 0.01
        for k in range(10):
            tk = t + k * 1e-3
            st.on_mocap(f.name, tk, (f.start_m[0] + 5.0, f.start_m[1], 0.5), q, arrival_s=tk + 0.008)
        feed(t, 0.5)
        out = st.step(t + 0.008, uavs=flying, ugv=UGV)
        events += out.events
        e = st.estimate(f.name, t + 0.008)
        assert e.healthy and abs(e.position_m[0] - f.start_m[0]) < cfg.estimation.gate_m
        sp = out.setpoints[f.name]
        assert sp is None or all(map(math.isfinite, (sp.roll_rad, sp.pitch_rad, sp.thrust)))
    kinds = [e.data["kind"] for e in events if e.kind == "failsafe"]
    assert kinds == ["mocap_implausible"]
    assert st.mission.phase == Phase.LANDING
    assert st.estimators[f.name].counters["rejected_jump"] >= cfg.estimation.reject_failsafe_count
