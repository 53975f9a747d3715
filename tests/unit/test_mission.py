"""Mission phases: the nominal sequence, requests and failsafes."""

from gcs.core.mission import Mission, MissionInputs, MissionTiming, Phase

T = MissionTiming(hover_s=1.0, join_s=1.0, settle_s=0.5, stop_hold_s=1.0, timeout_s=60.0, trajectory_s=5.0)


def inputs(**kw):
    base = dict(
        bodies_tracked=True,
        uavs_connected=True,
        ugv_alive=True,
        uavs_armed=False,
        uavs_offboard=False,
        uavs_landed=True,
        uavs_at_height=False,
        ugv_stopped=True,
        takeoff_ramp_done=False,
    )
    base.update(kw)
    return MissionInputs(**base)


def test_nominal_sequence_and_events():
    m = Mission(T)
    assert m.update(0.0, inputs(bodies_tracked=False)) == Phase.PREFLIGHT
    assert m.update(0.1, inputs()) == Phase.ARMING
    assert m.update(0.2, inputs(uavs_armed=True, uavs_offboard=True)) == Phase.TAKEOFF
    flying = dict(uavs_armed=True, uavs_offboard=True, uavs_landed=False)
    assert m.update(1.0, inputs(**flying, takeoff_ramp_done=True, uavs_at_height=False)) == Phase.TAKEOFF
    assert m.update(2.0, inputs(**flying, takeoff_ramp_done=True, uavs_at_height=True)) == Phase.HOVER
    assert m.update(2.5, inputs(**flying)) == Phase.HOVER
    assert m.update(3.0, inputs(**flying)) == Phase.JOIN
    assert m.update(4.5, inputs(**flying)) == Phase.COOPERATIVE
    assert m.update(9.0, inputs(**flying, ugv_stopped=True)) == Phase.COOPERATIVE  # profile not done
    assert m.update(9.6, inputs(**flying, ugv_stopped=False)) == Phase.COOPERATIVE  # still moving
    assert m.update(9.7, inputs(**flying, ugv_stopped=True)) == Phase.STOP
    assert m.update(10.7, inputs(**flying)) == Phase.LANDING
    assert m.update(11.0, inputs(uavs_armed=True, uavs_landed=True)) == Phase.LANDING  # still armed
    assert m.update(11.5, inputs(uavs_armed=False, uavs_landed=True)) == Phase.DONE
    phases = [e.data["to"] for e in m.drain_events() if e.kind == "phase"]
    assert phases == ["arming", "takeoff", "hover", "join", "cooperative", "stop", "landing", "done"]
    assert m.drain_events() == []


def test_failsafe_in_flight_lands_and_ends_aborted():
    m = Mission(T)
    m.update(0.0, inputs())
    m.update(0.1, inputs(uavs_armed=True, uavs_offboard=True))
    assert m.phase == Phase.TAKEOFF
    m.failsafe(0.5, "mocap_lost", "uav1: no mocap")
    assert m.phase == Phase.LANDING
    assert m.update(2.0, inputs(uavs_armed=False, uavs_landed=True)) == Phase.ABORTED
    assert m.failsafes[0]["kind"] == "mocap_lost"


def test_timeout_and_requests():
    m = Mission(MissionTiming(hover_s=1, join_s=1, settle_s=0, stop_hold_s=0, timeout_s=5, trajectory_s=1,
                              arming_timeout_s=100))
    m.update(0.0, inputs(bodies_tracked=False))
    # Waiting in preflight (vehicles coming up, the operator's Start) is not the mission.
    assert m.update(60.0, inputs(bodies_tracked=False)) == Phase.PREFLIGHT
    assert m.update(61.0, inputs()) == Phase.ARMING
    assert m.update(65.0, inputs()) == Phase.ARMING
    assert m.update(66.5, inputs()) == Phase.ABORTED
    assert m.failsafes[0]["kind"] == "mission_timeout"
    m = Mission(T)
    m.update(0.0, inputs())
    m.update(0.1, inputs(uavs_armed=True, uavs_offboard=True))
    m.request_land(0.2)
    assert m.update(0.3, inputs(uavs_armed=True, uavs_offboard=True, uavs_landed=False)) == Phase.LANDING
    assert not m.failsafes


def test_arming_timeout():
    m = Mission(T)
    m.update(0.0, inputs())
    assert m.update(11.0, inputs()) == Phase.ABORTED
    assert m.failsafes[0]["kind"] == "arming_timeout"


def test_stop_before_the_formation_is_refused_not_latched():
    m = Mission(T)
    m.update(0.0, inputs())
    m.update(0.1, inputs(uavs_armed=True, uavs_offboard=True))
    assert m.phase == Phase.TAKEOFF
    m.request_stop(0.2)
    flying = dict(uavs_armed=True, uavs_offboard=True, uavs_landed=False)
    assert m.update(1.0, inputs(**flying, takeoff_ramp_done=True, uavs_at_height=True)) == Phase.HOVER
    assert m.update(1.1, inputs(**flying)) == Phase.HOVER  # the early press did not fire now
    req = [e for e in m.drain_events() if e.kind == "request"]
    assert req[0].data["accepted"] is False
    m.request_stop(1.2)
    assert m.update(1.3, inputs(**flying)) == Phase.STOP
