"""The simulated autopilot in ArduPilot flavour (issue 10), driven directly: ArduCopter
mode numbers, SET_ATTITUDE_TARGET's two thrust semantics (GUID_OPTIONS bit 3), the EKF
origin before vision, the GCS failsafe (FS_GCS_ENABLE / FS_GCS_TIMEOUT), GUID_TIMEOUT,
and the parameter table's wire rules. No MAVLink, no physics: synthetic sensors on a
simulated clock, as tests/unit/test_autopilot.py does for PX4."""

from __future__ import annotations

import math

import pytest

from gcs.adapters.links import flavours as fl
from gcs.config import load_config, params_from
from gcs.core.control.fuzzy import FuzzyAttitudeController, design_for
from gcs.core.control.position import PositionPIDParams
from gcs.core.estimation import EstimatorParams
from vehicles_sim.autopilot import ardupilot_params as apm
from vehicles_sim.autopilot.ardupilot_params import ArduPilotParams
from vehicles_sim.autopilot.commander import Autopilot
from vehicles_sim.autopilot.px4_params import Params
from vehicles_sim.autopilot.types import AttitudeSetpoint, Nav, PositionSetpoint, Result
from vehicles_sim.params import quadrotor_params

LEVEL = (1.0, 0.0, 0.0, 0.0)
MODE = {name: number for number, name in fl.ARDUCOPTER_MODES.items()}
ORIGIN = (473977420, 85455940, 488000)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def design(cfg):
    return design_for(cfg)


class Rig:
    """An ArduPilot-flavoured :class:`Autopilot` on a simulated clock at the attitude
    rate; vision (50 Hz) and the GCS heartbeat (1 Hz) run while their flags are on."""

    def __init__(self, cfg, design, *, origin: bool = True, **overrides: float) -> None:
        hover = round(quadrotor_params(cfg.uav.airframe).hover_thrust_fraction, 4)
        self.ap = Autopilot(
            airframe=quadrotor_params(cfg.uav.airframe),
            attitude=FuzzyAttitudeController(design),
            position=params_from(cfg.uav.position, PositionPIDParams),
            estimation=params_from(cfg.estimation, EstimatorParams),
            params=ArduPilotParams(defaults={"MOT_THST_HOVER": hover}, overrides=overrides),
            t_s=0.0,
        )
        if origin:
            assert self.ap.set_ekf_origin(0.0, *ORIGIN)
        self.dt = 1.0 / cfg.rates.attitude_hz
        self.k = 0
        self.pos = (0.0, 0.0, 0.0)
        self.vz = 0.0
        self.contact = True
        self.vision = True
        self.gcs = True
        self.stream: AttitudeSetpoint | PositionSetpoint | None = None

    @property
    def t(self) -> float:
        return self.k * self.dt

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.dt)):
            self.k += 1
            t = self.t
            if self.vz:
                self.pos = (self.pos[0], self.pos[1], self.pos[2] + self.vz * self.dt)
            if self.k % 5 == 0:
                if self.vision:
                    self.ap.vision(t, stamp_s=t, position_m=self.pos, quaternion_wxyz=LEVEL)
                if isinstance(self.stream, AttitudeSetpoint):
                    self.ap.attitude_setpoint(t, self.stream)
                elif self.stream is not None:
                    self.ap.position_setpoint(t, self.stream)
            if self.gcs and (self.k - 1) % round(1.0 / self.dt) == 0:
                self.ap.gcs_heartbeat(t)
            motors = self.ap.update(t, rpy_rad=(0.0, 0.0, 0.0), rates_radps=(0.0, 0.0, 0.0),
                                    baro_alt_m=self.pos[2], ground_contact=self.contact)
            assert all(math.isfinite(m) for m in motors)

    def texts(self) -> list[str]:
        return [text for _, text in self.ap.events]

    def airborne_in_guided(self, stream=None, *, mode: str = "GUIDED") -> None:
        self.stream = stream
        self.run(0.3)
        assert self.ap.set_ardupilot_mode(self.t, MODE[mode]) == Result.ACCEPTED
        assert self.ap.arm(self.t) == Result.ACCEPTED
        self.pos, self.contact = (0.0, 0.0, 1.0), False
        self.run(0.3)
        assert self.ap.armed and not self.ap.landed and self.ap.ardupilot_mode == MODE[mode]


def test_modes_report_and_select_arducopter_numbers(cfg, design):
    rig = Rig(cfg, design)
    rig.run(0.3)
    assert rig.ap.ardupilot_mode == MODE["LOITER"]  # boots holding (no RC: centred sticks)
    # GUIDED without a setpoint stream is entered (ArduCopter holds), unlike PX4 OFFBOARD.
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["GUIDED"]) == Result.ACCEPTED
    assert rig.ap.ardupilot_mode == 4 and rig.ap.nav == Nav.OFFBOARD
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["GUIDED_NOGPS"]) == Result.ACCEPTED
    assert rig.ap.ardupilot_mode == 20
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["BRAKE"]) == Result.ACCEPTED
    assert rig.ap.ardupilot_mode == 17 and rig.ap.nav == Nav.AUTO_LOITER
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["LAND"]) == Result.ACCEPTED
    assert rig.ap.ardupilot_mode == 9 and rig.ap.nav == Nav.AUTO_LAND
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["STABILIZE"]) == Result.TEMPORARILY_REJECTED  # no RC
    assert rig.ap.set_ardupilot_mode(rig.t, 99) == Result.DENIED
    assert rig.ap.ardupilot_mode == 9


def test_guided_needs_a_position_guided_nogps_does_not(cfg, design):
    rig = Rig(cfg, design)
    rig.vision = False
    rig.run(0.3)
    assert not rig.ap.position_valid
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["GUIDED"]) == Result.TEMPORARILY_REJECTED
    assert any("GUIDED needs a position estimate" in t for t in rig.texts())
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["GUIDED_NOGPS"]) == Result.ACCEPTED
    assert rig.ap.arm(rig.t) == Result.ACCEPTED


def test_vision_waits_for_the_ekf_origin(cfg, design):
    rig = Rig(cfg, design, origin=False)
    rig.run(0.5)
    assert not rig.ap.position_valid and rig.ap.vision_accepted == 0 and rig.ap.vision_rejected > 10
    assert any("waiting for origin" in t for t in rig.texts())
    assert rig.ap.set_ekf_origin(rig.t, *ORIGIN)
    assert not rig.ap.set_ekf_origin(rig.t, 0, 0, 0)  # the first origin stays
    rig.run(0.3)
    assert rig.ap.position_valid and rig.ap.ekf_origin == ORIGIN


def test_vision_needs_externalnav_as_the_position_source(cfg, design):
    rig = Rig(cfg, design, EK3_SRC1_POSXY=3)  # GPS
    rig.run(0.5)
    assert not rig.ap.position_valid and rig.ap.vision_accepted == 0


def test_attitude_thrust_is_a_climb_rate_unless_guid_options_bit_3(cfg, design):
    rig = Rig(cfg, design)
    hover = rig.ap.params["MOT_THST_HOVER"]
    rig.airborne_in_guided(AttitudeSetpoint(LEVEL, thrust=0.5), mode="GUIDED_NOGPS")
    rig.run(0.5)
    # 0.5 = hold the height: about hover thrust, not half of full thrust by accident.
    assert rig.ap.attitude_target.thrust == pytest.approx(hover, abs=0.02)
    rig.stream = AttitudeSetpoint(LEVEL, thrust=1.0)  # climb at WPNAV_SPEED_UP (2.5 m/s)
    rig.run(0.2)
    assert rig.ap.attitude_target.thrust > hover + 0.2
    rig.vz = 2.5  # the vehicle climbs as asked: the vertical-speed loop is back at hover
    rig.run(1.0)
    assert rig.ap.attitude_target.thrust == pytest.approx(hover, abs=0.03)
    rig.vz = 0.0
    rig.stream = AttitudeSetpoint(LEVEL, thrust=0.0)  # descend at WPNAV_SPEED_DN
    rig.run(0.3)
    assert rig.ap.attitude_target.thrust < hover - 0.1

    rig2 = Rig(cfg, design, GUID_OPTIONS=apm.GUID_OPTIONS_THRUST_AS_THRUST)
    rig2.airborne_in_guided(AttitudeSetpoint(LEVEL, thrust=0.3))
    rig2.run(0.3)
    assert rig2.ap.attitude_target.thrust == pytest.approx(0.3)  # thrust as thrust, as PX4


def test_climb_rate_of_thrust_follows_arducopter(cfg, design):
    # A real Autopilot (a compiled build's methods take no stand-in ``self``).
    ap = Rig(cfg, design).ap
    up, dn = ap.params["MPC_Z_VEL_MAX_UP"], ap.params["MPC_Z_VEL_MAX_DN"]
    assert up > 0.0 and dn > 0.0
    f = ap._climb_rate_of
    assert f(0.5) == 0.0
    assert f(1.0) == pytest.approx(up) and f(0.75) == pytest.approx(0.5 * up)
    assert f(0.0) == pytest.approx(-dn) and f(0.25) == pytest.approx(-0.5 * dn)
    assert f(7.0) == pytest.approx(up)  # clipped to 0..1 first


def test_gcs_failsafe_lands_after_fs_gcs_timeout(cfg, design):
    rig = Rig(cfg, design, GUID_OPTIONS=8)
    rig.airborne_in_guided(AttitudeSetpoint(LEVEL, thrust=0.5))
    rig.gcs = False
    rig.run(rig.ap.params["FS_GCS_TIMEOUT"] - 1.5)
    assert rig.ap.failsafe is None and rig.ap.ardupilot_mode == MODE["GUIDED"]
    rig.run(2.0)
    assert rig.ap.failsafe == "gcs_loss" and rig.ap.ardupilot_mode == MODE["LAND"]
    assert "GCS Failsafe: Land" in rig.texts()
    rig.gcs = True
    rig.run(1.1)
    # Cleared when the heartbeat returns, but ArduCopter stays in the failsafe's mode.
    assert rig.ap.failsafe is None and rig.ap.ardupilot_mode == MODE["LAND"]
    assert "GCS Failsafe Cleared" in rig.texts()


def test_gcs_failsafe_action_rtl_and_disabled(cfg, design):
    rig = Rig(cfg, design, FS_GCS_ENABLE=apm.FS_GCS_RTL)
    rig.airborne_in_guided(PositionSetpoint(position_m=(0.0, 0.0, 1.0), yaw_rad=0.0))
    rig.gcs = False
    rig.run(6.0)
    assert rig.ap.ardupilot_mode == MODE["RTL"]
    rig = Rig(cfg, design, FS_GCS_ENABLE=apm.FS_GCS_DISABLED)
    rig.airborne_in_guided(PositionSetpoint(position_m=(0.0, 0.0, 1.0), yaw_rad=0.0))
    rig.gcs = False
    rig.run(6.0)
    assert rig.ap.failsafe is None and rig.ap.ardupilot_mode == MODE["GUIDED"]


def test_no_gcs_failsafe_before_a_gcs_was_heard_and_disarm_on_the_ground(cfg, design):
    rig = Rig(cfg, design, DISARM_DELAY=0)  # no auto-disarm: only the failsafe may disarm
    rig.gcs = False
    rig.run(0.3)
    assert rig.ap.set_ardupilot_mode(rig.t, MODE["GUIDED"]) == Result.ACCEPTED
    assert rig.ap.arm(rig.t) == Result.ACCEPTED
    rig.run(6.0)
    assert rig.ap.armed  # never heard a GCS: nothing to lose
    rig.ap.gcs_heartbeat(rig.t)
    rig.run(6.0)
    assert not rig.ap.armed and "GCS Failsafe - Disarming" in rig.texts()


def test_guid_timeout_holds_a_stale_position_stream(cfg, design):
    rig = Rig(cfg, design)
    # A velocity stream in x (ArduCopter's guided velocity control), height held.
    rig.airborne_in_guided(PositionSetpoint(position_m=(None, 0.0, 1.0), velocity_mps=(0.5, 0.0, 0.0), yaw_rad=0.0))
    rig.run(0.5)
    assert rig.ap.position_target.velocity_mps[0] > 0.2  # flying the stream's velocity
    rig.stream = None
    rig.run(rig.ap.params["GUID_TIMEOUT"] - 0.5)
    assert rig.ap.position_target.velocity_mps[0] > 0.2  # still the last target
    rig.run(6.0)
    # Past GUID_TIMEOUT the vehicle stops and holds where it was (this rig's vehicle
    # stays at x = 0), still in GUIDED (no mode change); the stream would have run on.
    assert abs(rig.ap.position_target.velocity_mps[0]) < 0.05
    assert abs(rig.ap.position_target.position_m[0]) < 0.1
    assert rig.ap.ardupilot_mode == MODE["GUIDED"] and rig.ap.failsafe is None


def test_position_loss_in_guided_lands(cfg, design):
    rig = Rig(cfg, design, GUID_OPTIONS=8)
    rig.airborne_in_guided(AttitudeSetpoint(LEVEL, thrust=0.5))
    rig.vision = False
    rig.run(1.0)
    assert rig.ap.failsafe == "position_loss" and rig.ap.ardupilot_mode == MODE["LAND"]


def test_parameter_table_names_and_wire_rules():
    p = ArduPilotParams(defaults={"SYSID_THISMAV": 7}, overrides={"LAND_SPEED": 80, "ANGLE_MAX": 2500})
    for name in ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "GUID_TIMEOUT", "GUID_OPTIONS", "EK3_SRC1_POSXY", "SYSID_MYGCS"):
        assert p.spec(name) is not None, name
    assert p.spec("COM_OF_LOSS_T") is None and p.index("MPC_LAND_SPEED") == -1  # PX4 names are not on the wire
    # The shared flight code's reads, derived with ArduPilot's units (cm/s, cdeg).
    assert p["MPC_LAND_SPEED"] == pytest.approx(0.8) and p["MPC_TILTMAX_AIR"] == pytest.approx(25.0)
    assert p["MAV_SYS_ID"] == 7 and p["EKF2_EV_CTRL"] != 0
    assert p.set("VISO_TYPE", 0)[0] and p["EKF2_EV_CTRL"] == 0  # derived values follow a set
    spec = p.spec("FS_GCS_ENABLE")
    assert spec.param_type == apm.MAV_PARAM_TYPE_INT8
    assert p.wire_value(spec, 5.0) == 5.0  # cast, not PX4's byte-wise integer
    assert p.value_from_set(spec, 9, 3.0) == 3.0  # a REAL32-typed set of an INT8 is cast
    assert Params.value_from_set(Params.spec("COM_OBL_RC_ACT"), 9, 3.0) is None  # PX4 refuses it
    with pytest.raises(ValueError):
        ArduPilotParams(overrides={"COM_OF_LOSS_T": 1.0})
