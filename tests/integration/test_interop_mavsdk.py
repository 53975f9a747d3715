"""MAVSDK (the C++ library behind ``mavsdk`` 4.x, the offboard API many labs use) flies
the simulated autopilot: connect, position telemetry, arm, offboard position
setpoints to 1 m, land, auto-disarm.

MAVSDK sends no vision, so the node runs with ``--vision-from-truth`` (its onboard
"perfect mocap"), as it would in SITL with MAVSDK or QGroundControl alone.
"""

from __future__ import annotations

import math
import time

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.info import Info  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

pytestmark = pytest.mark.timeout(90)


def poll(fn, pred, timeout_s: float, period_s: float = 0.05):
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = fn()
        if pred(last):
            return last
        time.sleep(period_s)
    return None


def test_mavsdk_arms_flies_offboard_to_1m_lands_and_disarms(itest, write_config, spawn):
    cfg, path = write_config({"sim": {"uav": {"params": {"COM_DISARM_LAND": 1.0}}}})
    spawn.uav(path, "uav1", "--vision-from-truth")
    port = itest.mavlink_port(cfg)
    start = cfg.team.followers[0].start_m  # ENU x (east), y (north)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert sdk.add_any_connection(f"udpout://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        system = sdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
        # Position telemetry (LOCAL_POSITION_NED): the start, in NED.
        pv = poll(tel.position_velocity_ned, lambda p: abs(p.position.east_m - start[0]) < 0.05, 5.0)
        assert pv is not None, "no position telemetry"
        assert pv.position.north_m == pytest.approx(start[1], abs=0.05)
        assert pv.position.down_m == pytest.approx(0.0, abs=0.05)
        assert tel.flight_mode() == FlightMode.POSCTL
        version = Info(system).get_version()
        assert version.flight_sw_major == 1

        # Take-off height through MAVSDK's parameter client (MIS_TAKEOFF_ALT), then arm and
        # take off (AUTO.TAKEOFF, then AUTO.LOITER: MAVSDK's TAKEOFF and HOLD).
        action.set_takeoff_altitude(0.5)
        assert action.get_takeoff_altitude() == pytest.approx(0.5)
        action.arm()
        assert poll(tel.armed, bool, 3.0)
        action.takeoff()
        assert poll(tel.flight_mode, lambda m: m == FlightMode.TAKEOFF, 3.0)
        assert poll(tel.flight_mode, lambda m: m == FlightMode.HOLD, 8.0), "take-off did not end in HOLD"
        assert tel.position_velocity_ned().position.down_m == pytest.approx(-0.5, abs=0.1)
        yaw_deg = tel.attitude_euler().yaw_deg
        target = PositionNedYaw(pv.position.north_m, pv.position.east_m, -1.0, yaw_deg)
        offboard.set_position_ned(target)  # MAVSDK streams it at 20 Hz from here on
        offboard.start()
        assert poll(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0)
        up = poll(tel.position_velocity_ned, lambda p: p.position.down_m < -0.97, 10.0)
        assert up is not None, "never reached 1 m"
        assert poll(tel.landed_state, lambda s: s == LandedState.IN_AIR, 2.0)
        time.sleep(1.0)
        p = tel.position_velocity_ned().position
        assert p.down_m == pytest.approx(-1.0, abs=0.05)
        assert math.hypot(p.north_m - target.north_m, p.east_m - target.east_m) < 0.05

        action.land()
        assert poll(tel.flight_mode, lambda m: m == FlightMode.LAND, 3.0)
        assert poll(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 8.0), "did not land"
        assert poll(lambda: not tel.armed(), bool, 4.0), "did not disarm after landing"
        assert tel.position_velocity_ned().position.down_m == pytest.approx(0.0, abs=0.05)
    finally:
        sdk.destroy()
