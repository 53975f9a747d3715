"""The PX4-like autopilot (vehicles_sim/autopilot/commander.py) driven directly.

The :class:`Autopilot` is built as vehicles_sim/uav.py builds it and fed its sensors
(attitude, rates, barometer, ground contact), vision, setpoints and commands by a small
rig on a simulated clock: the commander's rules are tested without MAVLink and without
physics. One closed-loop test flies it inside :class:`SimUav` (the quadrotor model).
"""

from __future__ import annotations

import math

import pytest

from gcs.config import load_config, params_from
from gcs.core.control.fuzzy import FuzzyAttitudeController, design_for
from gcs.core.control.position import PositionPIDParams
from gcs.core.estimation import EstimatorParams
from gcs.core.frames import quat_from_euler
from vehicles_sim.autopilot import px4_params
from vehicles_sim.autopilot.commander import Autopilot
from vehicles_sim.autopilot.px4_params import Params
from vehicles_sim.autopilot.types import (
    ATTITUDE_SETPOINT_VALID_S,
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STABILIZED,
    OFFBOARD_SETPOINT_TIMEOUT_S,
    STATE_ACTIVE,
    STATE_CRITICAL,
    STATE_STANDBY,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_RTL,
    SUB_TAKEOFF,
    VISION_TIMEOUT_S,
    AttitudeSetpoint,
    LandedState,
    Nav,
    PositionSetpoint,
    Result,
)
from vehicles_sim.params import quadrotor_params
from vehicles_sim.uav import SimUav, autopilot_params, follower

LEVEL = (1.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def design(cfg):
    return design_for(cfg)


class Rig:
    """An :class:`Autopilot` with synthetic sensors on a simulated clock at the attitude
    rate: the vehicle is wherever ``pos`` says (vision and barometer agree with it),
    ``contact`` is the landing gear, and setpoint/vision streams run at 50 Hz while on."""

    def __init__(self, cfg, design, **overrides: float) -> None:
        f = follower(cfg, "uav1")
        base = autopilot_params(cfg, f).as_dict()
        base.update(overrides)
        self.ap = Autopilot(
            airframe=quadrotor_params(cfg.uav.airframe),
            attitude=FuzzyAttitudeController(design),
            position=params_from(cfg.uav.position, PositionPIDParams),
            estimation=params_from(cfg.estimation, EstimatorParams),
            params=Params(overrides=base),
            t_s=0.0,
        )
        self.dt = 1.0 / cfg.rates.attitude_hz
        self.k = 0
        self.pos = (0.0, 0.0, 0.0)
        self.contact = True
        self.vision = True
        self.stream: AttitudeSetpoint | PositionSetpoint | None = None
        self.motors = (0.0, 0.0, 0.0, 0.0)
        self.trace: list[tuple[float, Nav, bool, str | None]] = []

    @property
    def t(self) -> float:
        return self.k * self.dt

    def send(self, sp) -> bool:
        if isinstance(sp, AttitudeSetpoint):
            return self.ap.attitude_setpoint(self.t, sp)
        return self.ap.position_setpoint(self.t, sp)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.dt)):
            self.k += 1
            t = self.t
            if self.k % 5 == 0:  # 50 Hz at 250 Hz
                if self.vision:
                    self.ap.vision(t, stamp_s=t, position_m=self.pos, quaternion_wxyz=LEVEL)
                if self.stream is not None:
                    self.send(self.stream)
            self.motors = self.ap.update(t, rpy_rad=(0.0, 0.0, 0.0), rates_radps=(0.0, 0.0, 0.0),
                                         baro_alt_m=self.pos[2], ground_contact=self.contact)
            assert all(math.isfinite(m) for m in self.motors)  # NaN never reaches a motor
            self.trace.append((t, self.ap.nav, self.ap.armed, self.ap.failsafe))

    def texts(self) -> list[str]:
        return [text for _, text in self.ap.events]

    def airborne(self, *, stream=None, z_m: float = 1.0) -> None:
        """Armed on the ground in POSCTL, then in the air at ``z_m`` (the gear off the
        ground), with ``stream`` running and OFFBOARD entered if it is given."""
        self.stream = stream
        self.run(0.3)
        assert self.ap.position_valid
        assert self.ap.arm(self.t) == Result.ACCEPTED
        if stream is not None:
            assert self.ap.set_mode(self.t, MAIN_OFFBOARD) == Result.ACCEPTED
        self.pos = (0.0, 0.0, z_m)
        self.contact = False
        self.run(0.3)
        assert self.ap.armed and not self.ap.landed


def hold_at(z_m: float = 1.0) -> PositionSetpoint:
    return PositionSetpoint(position_m=(0.0, 0.0, z_m), yaw_rad=0.0)


def first(trace, pred, *, after_s: float = -math.inf):
    for row in trace:
        if row[0] > after_s and pred(row):
            return row
    return None


# ----------------------------------------------------------------------------- arming


def test_arming_is_refused_in_flight_unless_forced(cfg, design):
    rig = Rig(cfg, design)
    rig.pos, rig.contact = (0.0, 0.0, 1.0), False  # disarmed in the air (e.g. after a forced disarm)
    rig.run(0.3)
    assert rig.ap.arming_blocker(rig.t) == "not landed"
    assert rig.ap.arm(rig.t) == Result.TEMPORARILY_REJECTED
    assert not rig.ap.armed
    assert "Arming denied: not landed" in rig.texts()
    assert rig.ap.arm(rig.t, force=True) == Result.ACCEPTED
    assert rig.ap.armed and rig.ap.system_status == STATE_ACTIVE


def test_arming_in_offboard_needs_a_fresh_setpoint_unless_forced(cfg, design):
    rig = Rig(cfg, design)
    rig.stream = hold_at(0.0)
    rig.run(0.3)
    assert rig.ap.set_mode(rig.t, MAIN_OFFBOARD) == Result.ACCEPTED
    rig.stream = None
    rig.run(OFFBOARD_SETPOINT_TIMEOUT_S + 0.1)  # the stream is now older than 0.5 s
    assert rig.ap.system_status == STATE_STANDBY
    assert rig.ap.arm(rig.t) == Result.TEMPORARILY_REJECTED
    assert "Arming denied: no offboard setpoints" in rig.texts()
    assert not rig.ap.armed
    assert rig.send(hold_at(0.0))  # one fresh setpoint is enough
    assert rig.ap.arm(rig.t) == Result.ACCEPTED
    assert rig.ap.disarm(rig.t) == Result.ACCEPTED  # on the ground: no force needed
    rig.run(OFFBOARD_SETPOINT_TIMEOUT_S + 0.1)
    assert rig.ap.arm(rig.t, force=True) == Result.ACCEPTED


def test_arming_without_a_position_is_refused_in_a_position_mode(cfg, design):
    rig = Rig(cfg, design)
    rig.vision = False
    rig.run(0.3)
    assert rig.ap.nav == Nav.POSCTL and not rig.ap.position_valid
    assert rig.ap.arm(rig.t) == Result.TEMPORARILY_REJECTED
    assert "Arming denied: no local position estimate" in rig.texts()


def test_disarming_in_flight_needs_force(cfg, design):
    rig = Rig(cfg, design)
    rig.airborne()
    assert rig.ap.disarm(rig.t) == Result.TEMPORARILY_REJECTED
    assert rig.ap.armed and "Disarming denied: not landed" in rig.texts()
    rig.run(0.1)
    assert any(m > 0.0 for m in rig.motors)
    assert rig.ap.disarm(rig.t, force=True) == Result.ACCEPTED
    rig.run(rig.dt)
    assert not rig.ap.armed and rig.motors == (0.0, 0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- modes


def test_offboard_needs_a_setpoint_younger_than_half_a_second(cfg, design):
    rig = Rig(cfg, design)
    rig.run(0.3)
    assert rig.ap.set_mode(rig.t, MAIN_OFFBOARD) == Result.TEMPORARILY_REJECTED  # none ever
    assert "Mode switch rejected: no offboard setpoints" in rig.texts()
    assert rig.send(hold_at(0.0))
    rig.run(OFFBOARD_SETPOINT_TIMEOUT_S - 0.1)
    assert rig.ap.set_mode(rig.t, MAIN_OFFBOARD) == Result.ACCEPTED  # 0.4 s old
    assert rig.ap.nav == Nav.OFFBOARD and rig.ap.custom_mode == (MAIN_OFFBOARD, 0)
    assert rig.ap.set_mode(rig.t, MAIN_POSCTL) == Result.ACCEPTED
    rig.run(0.2)  # now 0.6 s old
    assert rig.ap.set_mode(rig.t, MAIN_OFFBOARD) == Result.TEMPORARILY_REJECTED
    assert rig.ap.nav == Nav.POSCTL


def test_position_modes_need_vision_and_attitude_offboard_does_not(cfg, design):
    rig = Rig(cfg, design)
    rig.vision = False
    rig.run(0.3)
    for sub in (SUB_TAKEOFF, SUB_LOITER, SUB_LAND, SUB_RTL):
        assert rig.ap.set_mode(rig.t, MAIN_AUTO, sub) == Result.TEMPORARILY_REJECTED, sub
    assert rig.texts().count("Mode switch rejected: no local position estimate") == 4
    assert rig.ap.takeoff(rig.t) == Result.TEMPORARILY_REJECTED
    # Offboard position setpoints need the estimate too; attitude setpoints do not.
    assert rig.send(hold_at(1.0))
    assert rig.ap.set_mode(rig.t, MAIN_OFFBOARD) == Result.TEMPORARILY_REJECTED
    assert "Mode switch rejected: offboard position setpoints need a local position estimate" in rig.texts()
    assert rig.send(AttitudeSetpoint(LEVEL, thrust=0.0))
    assert rig.ap.set_mode(rig.t, MAIN_OFFBOARD) == Result.ACCEPTED
    # ... and from there POSCTL is refused (no position), so the mode stays.
    assert rig.ap.set_mode(rig.t, MAIN_POSCTL) == Result.TEMPORARILY_REJECTED
    assert rig.ap.nav == Nav.OFFBOARD
    # With vision the same switches go through.
    rig.vision = True
    rig.run(0.3)
    assert rig.ap.set_mode(rig.t, MAIN_AUTO, SUB_LOITER) == Result.ACCEPTED
    assert rig.ap.custom_mode == (MAIN_AUTO, SUB_LOITER)


@pytest.mark.parametrize("main", [MAIN_MANUAL, MAIN_STABILIZED, MAIN_ACRO, MAIN_ALTCTL])
def test_manual_modes_are_refused(cfg, design, main):
    rig = Rig(cfg, design)
    rig.run(0.3)
    assert rig.ap.set_mode(rig.t, main) == Result.TEMPORARILY_REJECTED
    assert rig.ap.nav == Nav.POSCTL
    assert rig.texts()[-1] == "Mode switch rejected: no manual control input"


def test_mission_and_unknown_modes_are_refused(cfg, design):
    rig = Rig(cfg, design)
    rig.run(0.3)
    assert rig.ap.set_mode(rig.t, MAIN_AUTO, SUB_MISSION) == Result.TEMPORARILY_REJECTED
    assert rig.ap.set_mode(rig.t, MAIN_AUTO, 99) == Result.DENIED
    assert rig.ap.set_mode(rig.t, 99) == Result.DENIED
    assert rig.ap.nav == Nav.POSCTL


# ----------------------------------------------------------------------------- failsafes


@pytest.mark.parametrize(
    ("action", "nav_after", "armed_after", "text"),
    [
        (px4_params.OBL_LAND, Nav.AUTO_LAND, True, "landing"),
        (px4_params.OBL_HOLD, Nav.AUTO_LOITER, True, "holding"),
        (px4_params.OBL_RETURN, Nav.AUTO_RTL, True, "returning"),
        (px4_params.OBL_TERMINATE, None, False, "terminating"),
    ],
)
def test_offboard_loss_holds_for_com_fail_act_t_then_acts(cfg, design, action, nav_after, armed_after, text):
    fail_act_s, loss_s = 1.0, 0.5
    rig = Rig(cfg, design, COM_OBL_RC_ACT=action, COM_FAIL_ACT_T=fail_act_s, COM_OF_LOSS_T=loss_s)
    rig.airborne(stream=hold_at(1.0))
    rig.pos = (0.3, 0.2, 1.0)  # away from home, so a return has somewhere to go
    rig.run(0.2)
    assert rig.ap.nav == Nav.OFFBOARD and rig.ap.failsafe is None
    rig.stream = None
    t_last = rig.t - (rig.k % 5) * rig.dt  # the last setpoint's time
    rig.run(loss_s + fail_act_s + 0.5)
    hold = first(rig.trace, lambda r: r[3] == "offboard_loss", after_s=t_last)
    assert hold is not None and hold[1] == Nav.AUTO_LOITER
    assert hold[0] - t_last == pytest.approx(loss_s, abs=2 * rig.dt)
    assert "Failsafe: no offboard signal, holding" in rig.texts()
    assert f"Failsafe action: {text}" in rig.texts()
    # Nothing but the hold until COM_FAIL_ACT_T has passed.
    during = [r for r in rig.trace if hold[0] <= r[0] < hold[0] + fail_act_s - rig.dt]
    assert during and all(r[1] == Nav.AUTO_LOITER and r[2] for r in during)
    if armed_after:
        assert rig.ap.armed and rig.ap.nav == nav_after
        assert rig.ap.failsafe == "offboard_loss" and rig.ap.system_status == STATE_CRITICAL
        acted = first(rig.trace, lambda r: r[1] == nav_after, after_s=hold[0] + rig.dt) if nav_after != Nav.AUTO_LOITER else None
        if acted is not None:
            assert acted[0] - hold[0] == pytest.approx(fail_act_s, abs=2 * rig.dt)
    else:
        off = first(rig.trace, lambda r: not r[2], after_s=hold[0])
        assert off is not None and off[0] - hold[0] == pytest.approx(fail_act_s, abs=2 * rig.dt)
        assert rig.motors == (0.0, 0.0, 0.0, 0.0)
        assert "Disarmed (flight termination)" in rig.texts()


def test_offboard_stream_back_during_the_hold_cancels_the_failsafe(cfg, design):
    rig = Rig(cfg, design, COM_FAIL_ACT_T=2.0, COM_OF_LOSS_T=0.5)
    sp = hold_at(1.0)
    rig.airborne(stream=sp)
    rig.stream = None
    rig.run(0.8)
    assert rig.ap.failsafe == "offboard_loss" and rig.ap.nav == Nav.AUTO_LOITER
    rig.stream = sp
    rig.run(0.2)
    assert rig.ap.failsafe is None and rig.ap.nav == Nav.OFFBOARD
    assert "Offboard signal regained" in rig.texts()
    rig.run(2.5)  # past the old deadline: no action ran
    assert rig.ap.nav == Nav.OFFBOARD and not any(t.startswith("Failsafe action") for t in rig.texts())


def test_position_loss_in_flight_descends_on_the_barometer(cfg, design):
    rig = Rig(cfg, design)
    rig.airborne()  # POSCTL
    hover = rig.ap.params["MPC_THR_HOVER"]
    rig.vision = False
    t_cut = rig.t
    rig.run(VISION_TIMEOUT_S + 0.2)
    lost = first(rig.trace, lambda r: r[3] == "position_loss", after_s=t_cut)
    assert lost is not None and lost[1] == Nav.DESCEND
    # The newest vision sample was up to one 50 Hz period before the cut.
    assert 0.0 < lost[0] - t_cut <= VISION_TIMEOUT_S + 0.02 + 2 * rig.dt
    assert rig.ap.custom_mode == (MAIN_AUTO, SUB_LAND)  # DESCEND reports as AUTO_LAND, as PX4 does
    assert rig.ap.landed_state == LandedState.LANDING
    assert rig.ap.system_status == STATE_CRITICAL
    # Level and below hover thrust: the barometer says it is not yet sinking.
    tgt = rig.ap.attitude_target
    assert tgt.roll_rad == 0.0 and tgt.pitch_rad == 0.0 and tgt.thrust < hover
    assert "Vision position estimate lost" in rig.texts()


def test_auto_disarm_com_disarm_land_after_touchdown(cfg, design):
    rig = Rig(cfg, design, COM_DISARM_LAND=1.0)
    rig.airborne()
    assert rig.ap.land(rig.t) == Result.ACCEPTED and rig.ap.nav == Nav.AUTO_LAND
    rig.run(0.2)
    rig.pos, rig.contact = (0.0, 0.0, 0.0), True
    t_down = rig.t
    rig.run(1.5)
    off = first(rig.trace, lambda r: not r[2], after_s=t_down)
    assert off is not None and off[0] - t_down == pytest.approx(1.0, abs=2 * rig.dt)
    assert "Disarmed (auto-disarm: landed)" in rig.texts()


def test_auto_disarm_com_disarm_prflt_without_take_off(cfg, design):
    rig = Rig(cfg, design, COM_DISARM_PRFLT=0.5)
    rig.run(0.3)
    assert rig.ap.arm(rig.t) == Result.ACCEPTED
    t_arm = rig.t
    rig.run(0.8)
    off = first(rig.trace, lambda r: not r[2], after_s=t_arm)
    assert off is not None and off[0] - t_arm == pytest.approx(0.5, abs=2 * rig.dt)
    assert "Disarmed (auto-disarm: no take-off)" in rig.texts()


# ----------------------------------------------------------------------------- inputs


def test_vision_is_rejected_when_ekf2_ev_ctrl_disables_it(cfg, design):
    rig = Rig(cfg, design, EKF2_EV_CTRL=0)
    rig.run(0.3)
    assert rig.ap.vision_accepted == 0 and rig.ap.vision_rejected == 15
    assert not rig.ap.position_valid and rig.ap.position_m is None
    # Switched off in flight: the estimate goes invalid at once and the vehicle descends.
    rig2 = Rig(cfg, design)
    rig2.airborne()
    assert rig2.ap.vision_accepted > 0
    rig2.ap.params.set("EKF2_EV_CTRL", 0)
    rejected = rig2.ap.vision_rejected
    rig2.run(0.1)
    assert rig2.ap.vision_rejected > rejected
    assert not rig2.ap.position_valid and rig2.ap.nav == Nav.DESCEND


@pytest.mark.parametrize(
    "sp",
    [
        AttitudeSetpoint(LEVEL, thrust=math.nan),
        AttitudeSetpoint(LEVEL, body_rates_radps=(None, None, math.inf), thrust=0.5),
        AttitudeSetpoint((math.nan, 0.0, 0.0, 0.0), thrust=0.5),
        AttitudeSetpoint((0.0, 0.0, 0.0, 0.0), thrust=0.5),  # not a rotation
        AttitudeSetpoint(None),  # every field ignored: nothing to fly
        PositionSetpoint(position_m=(0.0, math.nan, 1.0)),
        PositionSetpoint(position_m=(0.0, 0.0, 1.0), yaw_rad=-math.inf),
        PositionSetpoint(),  # every field ignored
    ],
)
def test_a_non_finite_or_empty_setpoint_is_rejected_counted_and_not_fresh(cfg, design, sp):
    rig = Rig(cfg, design)
    rig.run(0.3)
    assert not rig.send(sp)
    assert rig.ap.setpoints_rejected == 1
    assert not rig.ap.offboard_setpoint_fresh(rig.t)  # a rejected setpoint keeps no stream alive
    assert rig.ap.set_mode(rig.t, MAIN_OFFBOARD) == Result.TEMPORARILY_REJECTED


def test_a_rejected_setpoint_in_flight_never_reaches_the_motors(cfg, design):
    good = AttitudeSetpoint(LEVEL, thrust=0.5)
    rig = Rig(cfg, design)
    rig.airborne(stream=good)
    rig.stream = AttitudeSetpoint(LEVEL, thrust=math.nan)
    rig.run(0.3)  # run() asserts every motor command finite
    assert rig.ap.setpoints_rejected >= 10
    assert math.isfinite(rig.ap.thrust)


# ----------------------------------------------------------------------------- attitude staleness


def test_a_stale_attitude_setpoint_is_replaced_by_a_hold(cfg, design):
    rig = Rig(cfg, design, COM_OF_LOSS_T=1.0)
    hover = rig.ap.params["MPC_THR_HOVER"]
    roll = 0.3
    sp = AttitudeSetpoint(quat_from_euler(roll, 0.0, 0.0), thrust=0.4 * hover)  # banked, descending
    rig.airborne(stream=sp)
    assert rig.ap.nav == Nav.OFFBOARD
    assert rig.ap.attitude_target.roll_rad == pytest.approx(roll, abs=1e-6)
    assert rig.ap.attitude_target.thrust == pytest.approx(0.4 * hover)
    assert rig.ap.position_target is None  # flown as given, no position loop
    rig.stream = None
    t_last = rig.t - (rig.k % 5) * rig.dt
    flown = []
    for _ in range(round(0.3 / rig.dt)):
        rig.run(rig.dt)
        flown.append((rig.t - t_last, rig.ap.attitude_target, rig.ap.position_target))
    fresh = [f for f in flown if f[0] <= ATTITUDE_SETPOINT_VALID_S - 1e-9]
    stale = [f for f in flown if f[0] > ATTITUDE_SETPOINT_VALID_S + 1e-9]
    assert fresh and all(abs(f[1].roll_rad - roll) < 1e-6 for f in fresh)
    # Stale: a position hold where the vehicle is, level-ish and near hover thrust,
    # still in OFFBOARD (the loss failsafe is COM_OF_LOSS_T away).
    assert stale and all(f[2] is not None for f in stale)
    assert all(abs(f[1].roll_rad) < 0.1 for f in stale)
    assert all(f[1].thrust > 0.8 * hover for f in stale)
    assert rig.ap.nav == Nav.OFFBOARD and rig.ap.failsafe is None
    assert stale[0][2].position_m == pytest.approx(rig.pos, abs=0.05)


def test_a_stale_attitude_setpoint_without_vision_holds_height_level(cfg, design):
    rig = Rig(cfg, design, COM_OF_LOSS_T=1.0)
    hover = rig.ap.params["MPC_THR_HOVER"]
    rig.airborne(stream=AttitudeSetpoint(quat_from_euler(0.3, 0.0, 0.0), thrust=0.4 * hover))
    rig.vision = False
    rig.stream = None
    rig.run(VISION_TIMEOUT_S + 0.1)
    assert not rig.ap.position_valid and rig.ap.nav == Nav.OFFBOARD  # attitude offboard needs no position
    tgt = rig.ap.attitude_target
    assert tgt.roll_rad == 0.0 and tgt.pitch_rad == 0.0
    assert tgt.thrust == pytest.approx(hover, rel=0.05)  # climb 0 on a steady barometer


# ----------------------------------------------------------------------------- closed loop


def test_closed_loop_takeoff_land_and_auto_disarm_in_sim_uav(cfg, design):
    """Through the quadrotor model: AUTO_TAKEOFF to MIS_TAKEOFF_ALT, land, and the
    auto-disarm COM_DISARM_LAND after the gear touches."""
    uav = SimUav(cfg, "uav1", t0_s=0.0, design=design)
    ap = uav.ap
    samples = []

    def run(seconds):
        for _ in range(round(seconds / uav.dt_s)):
            if uav.k % 10 == 0:  # vision at 50 Hz from truth, as the direct mocap path
                ap.vision(uav.t_s, stamp_s=uav.t_s, position_m=uav.quad.position_m,
                          quaternion_wxyz=uav.quad.quaternion_wxyz)
            uav.step()
            samples.append((uav.t_s, uav.quad.position_m[2], uav.quad.landed, ap.armed))

    run(0.3)
    assert ap.takeoff(uav.t_s, 1.0) == Result.ACCEPTED
    assert ap.arm(uav.t_s) == Result.ACCEPTED
    run(3.0)
    assert uav.quad.position_m[2] == pytest.approx(1.0, abs=0.1)  # at height in 3 s
    # The mode hands over to AUTO_LOITER only once the shaped reference is within 1e-6 m
    # of the target (an exponential approach): ~7 s after arming for 1 m today.
    run(5.0)
    assert ap.nav == Nav.AUTO_LOITER and "Takeoff complete, holding" in [t for _, t in ap.events]
    assert uav.quad.position_m[2] == pytest.approx(1.0, abs=0.1)
    t_land = uav.t_s
    assert ap.land(t_land) == Result.ACCEPTED
    run(6.0)
    touch = first(samples, lambda r: r[2], after_s=t_land)
    off = first(samples, lambda r: not r[3], after_s=t_land)
    assert touch is not None and off is not None
    assert off[0] - touch[0] == pytest.approx(ap.params["COM_DISARM_LAND"], abs=0.1)
