"""The in-process simulation flies the vehicles the processes fly, failsafes included,
on the simulated clock (each test here runs in well under a second of wall time)."""

import math
import time

import pytest

from gcs.config import load_config
from gcs.core.control.position import PositionReference
from gcs.core.interfaces import Action, DriveCommand, dispatch
from gcs.core.mission import Phase
from vehicles_sim.autopilot.commander import Autopilot, Nav
from vehicles_sim.inprocess import InProcessUav, InProcessUgv, simulate
from vehicles_sim.nodes.uav_node import UavNode
from vehicles_sim.uav import SimUav
from vehicles_sim.ugv import SimUgv

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_simulate_and_the_uav_process_fly_the_same_autopilot(cfg):
    res = simulate(cfg)
    assert res.completed
    node = UavNode(cfg, "uav1")  # constructs the process's vehicle; opens no socket
    in_process = res.uavs["uav1"]
    assert type(in_process) is type(node.sim) is SimUav
    assert type(in_process.ap) is type(node.ap) is Autopilot
    assert type(res.ugv) is SimUgv


def _fly_up(cfg, *, height_m=1.0):
    """A SimUav taken off to ``height_m`` under OFFBOARD position setpoints, with vision
    from its own truth at 50 Hz (as the mocap's direct path gives it)."""
    uav = SimUav(cfg, "uav1", t0_s=0.0)
    link = InProcessUav(uav)
    x0, y0, _ = uav.quad.position_m
    hold = PositionReference((x0, y0, height_m), yaw_rad=uav.quad.rpy_rad()[2])

    def run(seconds, *, setpoints=True, vision=True, each=None):
        n = round(seconds / uav.dt_s)
        for _ in range(n):
            if uav.k % 10 == 0:  # 50 Hz
                t_ns = int(uav.t_s * 1e9)
                if vision:
                    link.send_vision_pose(t_ns, uav.quad.position_m, uav.quad.quaternion_wxyz)
                if setpoints:
                    link.send_position_target(hold)
            uav.step()
            if each is not None:
                each(uav)

    run(0.5)
    assert dispatch(link, Action.OFFBOARD) == 0  # MAV_RESULT_ACCEPTED
    assert dispatch(link, Action.ARM) == 0
    run(6.0)
    assert abs(uav.quad.position_m[2] - height_m) < 0.1, uav.quad.position_m
    return uav, link, run


def _track_touchdown(samples):
    def each(uav):
        samples.append((uav.t_s, uav.quad.position_m, uav.quad.velocity_mps[2], uav.ap.armed, uav.ap.nav))

    return each


def test_offboard_loss_holds_then_lands_in_place(cfg):
    wall0 = time.perf_counter()
    uav, link, run = _fly_up(cfg)
    here = uav.quad.position_m
    samples = []
    run(14.0, setpoints=False, each=_track_touchdown(samples))  # the GCS is gone; vision is not
    navs = [s[4] for s in samples]
    assert uav.ap.failsafe is None or uav.ap.failsafe == "offboard_loss"
    # PX4's sequence: hold (AUTO_LOITER) for COM_FAIL_ACT_T, then COM_OBL_RC_ACT = land.
    first_hold = navs.index(Nav.AUTO_LOITER)
    first_land = navs.index(Nav.AUTO_LAND)
    loss_t = cfg.sim.uav.params.get("COM_OF_LOSS_T", 1.0)
    assert samples[first_hold][0] - samples[0][0] == pytest.approx(loss_t, abs=0.05)
    assert samples[first_land][0] - samples[first_hold][0] == pytest.approx(uav.ap.params["COM_FAIL_ACT_T"], abs=0.05)
    end = uav.quad.position_m
    assert end[2] < 0.02 and not uav.ap.armed  # down, and auto-disarmed
    assert math.hypot(end[0] - here[0], end[1] - here[1]) < 0.5
    assert max(-s[2] for s in samples) <= 0.75  # MPC_LAND_SPEED 0.7 m/s, plus the loop's overshoot
    assert time.perf_counter() - wall0 < 3.0  # on the simulated clock: far faster than real time


def test_vision_loss_descends_in_place(cfg):
    uav, link, run = _fly_up(cfg)
    here = uav.quad.position_m
    samples = []
    run(8.0, setpoints=True, vision=False, each=_track_touchdown(samples))
    assert Nav.DESCEND in [s[4] for s in samples]
    end = uav.quad.position_m
    assert end[2] < 0.02
    assert math.hypot(end[0] - here[0], end[1] - here[1]) < 1.0  # no position: 1 m, as the issue bounds it
    assert max(-s[2] for s in samples) <= 0.75


def test_ugv_deadman_in_process(cfg):
    ugv = SimUgv(cfg, now_ns=0)
    link = InProcessUgv(ugv, valid_for_ms=cfg.ugv.command_valid_for_ms)
    dt_ns = int(1e9 / cfg.rates.ugv_hz)
    t = 0
    for _ in range(200):  # 2 s of commands: it drives
        link.send_drive(t, DriveCommand(0.5, 0.0))
        t += dt_ns
        ugv.step(t)
    assert ugv.model.speed_mps > 0.3
    for _ in range(200):  # then none: the deadman brakes it to rest
        t += dt_ns
        ugv.step(t)
    assert ugv.mode == "stopped" and abs(ugv.model.speed_mps) < 0.02


def test_a_disarm_in_flight_aborts_the_mission_in_process(cfg):
    """A stranger's force-disarm in hover (done here to the autopilot directly): the GCS
    sees it and the run is not completed (it was completed=true before)."""
    hit = {}

    def on_cycle(t, out, uavs, ugv):
        if out.phase == Phase.COOPERATIVE and "t" not in hit:
            hit["t"] = t
            uavs["uav1"].ap.disarm(t, force=True)

    res = simulate(cfg, on_cycle=on_cycle)
    assert not res.completed
    kinds = [f["kind"] for f in res.metrics["failsafes"]]
    assert "uav_disarmed" in kinds
    assert res.station.mission.phase == Phase.ABORTED


def test_a_stale_descending_attitude_setpoint_is_not_flown_into_the_ground(cfg):
    """The GCS dies while it streams a descent (thrust below hover): the autopilot flies
    that setpoint for ATTITUDE_SETPOINT_VALID_S at most, then holds, then the loss
    failsafe lands it gently. (Before, it flew the descent for COM_OF_LOSS_T, 1 s, and
    hit the ground at 1.7 m/s.)"""
    from gcs.core.control.position import AttitudeTarget
    from vehicles_sim.autopilot.types import ATTITUDE_SETPOINT_VALID_S

    uav, link, run = _fly_up(cfg)
    hover = uav.ap.params["MPC_THR_HOVER"]
    yaw = uav.quad.rpy_rad()[2]
    descend = AttitudeTarget(roll_rad=0.0, pitch_rad=0.0, yaw_rad=yaw, thrust=0.6 * hover)
    for _ in range(25):  # 50 ms of the descending stream, then silence
        link.send_attitude_target(descend)
        uav.step()
    z0 = uav.quad.position_m[2]
    samples = []
    run(1.0, setpoints=False, each=_track_touchdown(samples))
    assert min(s[1][2] for s in samples) > z0 - 0.25  # held, not dropped
    assert ATTITUDE_SETPOINT_VALID_S <= 0.1
    run(14.0, setpoints=False, each=_track_touchdown(samples))
    assert uav.quad.position_m[2] < 0.02
    assert max(-s[2] for s in samples) <= 0.7


def test_vision_loss_while_moving_brakes_before_it_descends(cfg):
    """Lost its position while following the car at 0.5 m/s: DESCEND brakes the motion
    it dead-reckons from its attitude, and lands within 1 m of where vision was lost
    (level at once, it slid on ~1.3 m)."""
    uav, link, run = _fly_up(cfg)
    x0, y0, z0 = uav.quad.position_m
    v = 0.5
    for k in range(round(4.0 / uav.dt_s)):  # follow a point moving at v along +x
        if k % 10 == 0:
            t = k * uav.dt_s
            link.send_vision_pose(int(uav.t_s * 1e9), uav.quad.position_m, uav.quad.quaternion_wxyz)
            link.send_position_target(PositionReference((x0 + v * t, y0, z0), (v, 0.0, 0.0)))
        uav.step()
    assert uav.quad.velocity_mps[0] > 0.4
    here = uav.quad.position_m
    samples = []
    run(8.0, setpoints=False, vision=False, each=_track_touchdown(samples))
    assert Nav.DESCEND in [s[4] for s in samples]
    end = uav.quad.position_m
    assert end[2] < 0.02
    assert math.hypot(end[0] - here[0], end[1] - here[1]) < 0.6
    assert max(-s[2] for s in samples) <= 0.7


def test_simulate_warns_that_it_flies_an_ardupilot_follower_as_px4():
    # The in-process links have no MAVLink handshake to fly the ArduPilot flavour with:
    # the run must say so instead of silently flying PX4 under that name.
    import msgspec

    cfg = load_config()
    f = msgspec.structs.replace(cfg.team.followers[0], autopilot="ardupilot")
    cfg = msgspec.structs.replace(cfg, team=msgspec.structs.replace(cfg.team, followers=[f]))
    with pytest.warns(UserWarning, match=r"uav1 with the PX4 flavour"):
        simulate(cfg, seed=1)
