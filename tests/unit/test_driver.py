"""The one station driver (gcs/processes/driver.py) over small in-process fakes of the
outside things it talks to (gcs/core/interfaces.py: UavLink, UgvLink, TruthSource).
The driver, the station and the recorder are the real ones; the fakes only record what
reaches them and answer like an autopilot that does what it is told."""

from __future__ import annotations

import itertools
import json
import math

import msgspec
import pytest

from gcs.adapters.recorder import RunRecorder
from gcs.config import load_config
from gcs.core.control.position import AttitudeTarget, PositionReference
from gcs.core.frames import quat_from_euler
from gcs.core.interfaces import DriveCommand, TruthState, UavStatus, UgvStatus
from gcs.core.mission import Phase
from gcs.processes.driver import TELEMETRY_SCHEMA, PoseSample, StationDriver

MOCAP_HZ = 100.0


class FakeUav:
    """A UavLink: every call lands in ``log`` (shared, to check the order across links);
    commands change the status the way an obliging autopilot would."""

    def __init__(self, name: str, log: list, *, fail_commands: bool = False) -> None:
        self.name, self.log, self.fail = name, log, fail_commands
        self.status = UavStatus(connected=True, armed=False, offboard=False, landed=True, mode="POSCTL")
        self.attitude: list[AttitudeTarget] = []
        self.position: list[PositionReference] = []
        self.vision: list[tuple[int, tuple, tuple]] = []

    def uav_status(self) -> UavStatus:
        return self.status

    def send_attitude_target(self, target: AttitudeTarget) -> bool:
        self.log.append((self.name, "attitude"))
        self.attitude.append(target)
        return True

    def send_position_target(self, ref: PositionReference) -> bool:
        self.log.append((self.name, "position"))
        self.position.append(ref)
        return True

    def send_vision_pose(self, t_ns, position_m, quaternion_wxyz) -> bool:
        self.log.append((self.name, "vision"))
        self.vision.append((t_ns, tuple(position_m), tuple(quaternion_wxyz)))
        return True

    def _command(self, what: str, **change) -> str:
        self.log.append((self.name, what))
        if self.fail:
            raise ConnectionError(f"{what}: link down")
        self.status = self.status._replace(**change)
        return what

    def set_mode_offboard(self):
        return self._command("set_mode_offboard", offboard=True, mode="OFFBOARD")

    def arm(self):
        return self._command("arm", armed=True, landed=False)  # it lifts off at once

    def disarm(self):
        return self._command("disarm", armed=False)

    def land(self):
        return self._command("land", offboard=False, mode="AUTO_LAND")


class FakeUgv:
    def __init__(self, log: list) -> None:
        self.log = log
        self.drives: list[tuple[int, DriveCommand]] = []

    def send_drive(self, t_ns: int, cmd: DriveCommand) -> None:
        self.log.append(("ugv", "drive"))
        self.drives.append((t_ns, cmd))

    def ugv_status(self, now_ns: int) -> UgvStatus:
        return UgvStatus(alive=True, speed_mps=0.0)


class FakeTruth:
    def __init__(self, states: dict[str, TruthState]) -> None:
        self.states = states

    def truth(self) -> dict[str, TruthState]:
        return dict(self.states)


@pytest.fixture(scope="module")
def base_cfg():
    return load_config()


def with_mavlink(cfg, **change):
    return msgspec.structs.replace(cfg, mavlink=msgspec.structs.replace(cfg.mavlink, **change))


class World:
    """A static scene seen by a mocap at ``MOCAP_HZ``: the UGV at its start, each UAV at
    its start at height ``uav_z``; one driver cycle per frame."""

    def __init__(self, cfg, *, recorder=None, truth=None, fail_commands=False) -> None:
        self.cfg = cfg
        self.log: list = []
        self.uavs = {f.name: FakeUav(f.name, self.log, fail_commands=fail_commands) for f in cfg.team.followers}
        self.ugv = FakeUgv(self.log)
        self.driver = StationDriver(cfg, uavs=self.uavs, ugv=self.ugv, truth=truth, recorder=recorder)
        self.yaw = self.driver.station.path.heading_at(0.0)
        self.k = 0
        self.uav_z = 0.0
        self.follow = False
        """Teleport the UAVs to their reference height each cycle (a perfect autopilot)."""
        self.outs = []
        self.snaps: list[tuple[Phase, PositionReference | None, AttitudeTarget | None]] = []
        """uav1's (phase, reference, setpoint) as each cycle left them: the station reuses
        its output's per-follower views, so ``outs`` shows only the latest values."""

    def samples(self, t_s: float) -> list[PoseSample]:
        t_ns = int(round(t_s * 1e9))
        q = quat_from_euler(0.0, 0.0, self.yaw)
        bodies = [(self.cfg.ugv.name, (*self.cfg.ugv.start_m, 0.15))]
        bodies += [(f.name, (*f.start_m, self.uav_z)) for f in self.cfg.team.followers]
        # Exposed 2 ms before it reaches the GCS, which cycles on its arrival.
        return [PoseSample(b, t_ns - 2_000_000, self.k, p, q, True, t_ns) for b, p in bodies]

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds * MOCAP_HZ)):
            self.k += 1
            t = self.k / MOCAP_HZ
            self.log.append(("cycle", t))
            out = self.driver.cycle(t, self.samples(t))
            self.outs.append(out)
            ref = out.followers["uav1"].reference
            self.snaps.append((out.phase, ref, out.setpoints.get("uav1")))
            if self.follow and ref is not None:
                self.uav_z = ref.position_m[2]


def calls(log, name):
    return [what for who, what in log if who == name]


def test_requests_go_out_through_dispatch_to_the_links_commands(base_cfg):
    w = World(base_cfg)
    w.run(0.1)
    assert w.outs[-1].phase == Phase.ARMING
    assert calls(w.log, "uav1") == ["attitude"] * len(calls(w.log, "uav1"))  # setpoints first, no command yet
    w.uav_z = 0.0
    w.run(1.0)
    cmds = [c for c in calls(w.log, "uav1") if c not in ("attitude", "position", "vision")]
    # OFFBOARD, then ARM once the autopilot reports it (dispatch maps Action -> method).
    assert cmds[:2] == ["set_mode_offboard", "arm"]
    st = w.uavs["uav1"].status
    assert st.offboard and st.armed
    assert w.outs[-1].phase == Phase.TAKEOFF


def test_a_link_that_raises_on_a_command_does_not_stop_the_cycle(base_cfg):
    w = World(base_cfg, fail_commands=True)
    w.run(1.5)
    assert "set_mode_offboard" in calls(w.log, "uav1")  # asked, it raised, and again on retry
    assert calls(w.log, "uav1").count("set_mode_offboard") == 2
    assert len(w.ugv.drives) == 150  # every cycle still drove the UGV


def test_attitude_targets_go_out_each_cycle_in_attitude_mode(base_cfg):
    cfg = with_mavlink(base_cfg, setpoint_mode="attitude")
    w = World(cfg)
    w.run(2.0)
    u = w.uavs["uav1"]
    computed = [sp for _, _, sp in w.snaps if sp is not None]
    assert len(computed) > 150 and len(u.attitude) == len(computed) and u.position == []
    for sent, sp in zip(u.attitude, computed):
        assert sent is sp  # what the station computed, unmodified
        assert all(map(math.isfinite, (sent.roll_rad, sent.pitch_rad, sent.yaw_rad, sent.thrust)))


def test_position_targets_go_out_in_position_mode_once_there_is_a_reference(base_cfg):
    cfg = with_mavlink(base_cfg, setpoint_mode="position")
    w = World(cfg)
    w.run(2.0)
    u = w.uavs["uav1"]
    assert w.outs[-1].phase == Phase.TAKEOFF
    with_ref = [ref for _, ref, sp in w.snaps if sp is not None and ref is not None]
    assert len(with_ref) > 100 and u.position == with_ref
    # Without a reference (the idle stream before take-off) it is the attitude target.
    no_ref = [sp for _, ref, sp in w.snaps if sp is not None and ref is None]
    assert no_ref and u.attitude == no_ref
    # Take-off climbs: the position target's height rises.
    assert u.position[-1].position_m[2] > u.position[0].position_m[2]


def test_a_drive_command_goes_out_every_cycle_stamped_with_the_cycle_time(base_cfg):
    w = World(base_cfg)
    w.run(0.5)
    assert len(w.ugv.drives) == 50
    assert [t for t, _ in w.ugv.drives] == [int(round(k / MOCAP_HZ * 1e9)) for k in range(1, 51)]
    assert all(cmd == o.drive for (_, cmd), o in zip(w.ugv.drives, w.outs))
    assert all(cmd.speed_mps == 0.0 for _, cmd in w.ugv.drives)  # the car waits for the UAV
    w.driver.halt_ugv(123)
    assert w.ugv.drives[-1] == (123, DriveCommand(0.0, 0.0))


def test_each_cycle_sends_the_drive_before_the_setpoints(base_cfg):
    # Issue 12: the UGV's command has the longer path after the GCS (a Zenoh hop), so
    # it leaves first; the UAVs' setpoints follow in the same cycle.
    w = World(base_cfg)
    w.run(0.5)
    starts = [j for j, e in enumerate(w.log) if e[0] == "cycle"] + [len(w.log)]
    checked = 0
    for a, b in itertools.pairwise(starts):
        cycle = w.log[a + 1:b]
        sends = [e for e in cycle if e[1] in ("drive", "attitude", "position")]
        if ("uav1", "attitude") in cycle:
            assert sends[0] == ("ugv", "drive"), cycle
            checked += 1
    assert checked >= 40


def test_a_ugv_link_that_raises_still_lets_the_setpoints_out_then_raises(base_cfg):
    # The drive goes first; a UGV link that fails must not cost the UAVs that cycle's
    # setpoints (as when the drive went last), and the error still reaches the loop.
    w = World(base_cfg)
    w.run(0.3)

    def broken(t_ns, cmd):
        w.log.append(("ugv", "drive-failed"))
        raise RuntimeError("zenoh session closed")

    w.ugv.send_drive = broken
    before = len(w.log)
    with pytest.raises(RuntimeError, match="zenoh session closed"):
        w.run(0.01)
    tail = w.log[before:]
    assert ("ugv", "drive-failed") in tail
    assert ("uav1", "attitude") in tail[tail.index(("ugv", "drive-failed")):]


def test_vision_is_forwarded_at_vision_hz_only_with_vision_path_gcs(base_cfg):
    cfg = with_mavlink(base_cfg, vision_path="gcs", vision_hz=30.0)
    w = World(cfg)
    w.run(2.0)
    v = w.uavs["uav1"].vision
    # 100 Hz mocap, 30 Hz asked: 60 in 2 s (not 50, as every 2nd frame would give).
    assert len(v) == pytest.approx(60, abs=1)
    gaps = {round((b[0] - a[0]) / 1e6) for a, b in zip(v, v[1:])}
    assert gaps <= {30, 40}
    assert v[-1][1] == pytest.approx((*cfg.team.followers[0].start_m, 0.0))
    assert all((t_ns + 2_000_000) % 10_000_000 == 0 for t_ns, _, _ in v)  # the sender's stamps, passed on
    assert "vision" not in calls(w.log, "ugv")
    # Within a cycle, vision goes out after the setpoint and the drive (not on the mocap -> setpoint path).
    i = w.log.index(("uav1", "vision"))
    cycle_start = max(j for j in range(i) if w.log[j][0] == "cycle")
    between = w.log[cycle_start:i]
    assert ("uav1", "attitude") in between and ("ugv", "drive") in between

    direct = World(with_mavlink(base_cfg, vision_path="direct"))
    direct.run(1.0)
    assert direct.uavs["uav1"].vision == []


def test_vision_is_not_forwarded_for_a_rejected_pose(base_cfg):
    cfg = with_mavlink(base_cfg, vision_path="gcs", vision_hz=50.0)
    w = World(cfg)
    w.run(0.5)
    n = len(w.uavs["uav1"].vision)
    # A frame whose stamp is far in the future of its arrival is rejected by the estimator.
    w.k += 1
    t = w.k / MOCAP_HZ
    bad = [s._replace(t_ns=s.arrival_ns + 10**9) for s in w.samples(t)]
    w.driver.cycle(t, bad)
    assert len(w.uavs["uav1"].vision) == n


def test_telemetry_rows_and_events_reach_the_run_folder(base_cfg, tmp_path):
    f = base_cfg.team.followers[0]
    truth = FakeTruth({
        base_cfg.ugv.name: TruthState((*base_cfg.ugv.start_m, 0.15), (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), 0.0),
        f.name: TruthState((*f.start_m, 0.01), (0.01, -0.02, 0.5), (0.0, 0.0, 0.0), 0.0),
    })
    with RunRecorder(tmp_path) as rec:
        w = World(base_cfg, recorder=rec, truth=truth)
        w.run(1.0)
    rows = [json.loads(x) for x in (tmp_path / "telemetry.jsonl").read_text().splitlines()]
    assert len(rows) == 100
    r = rows[-1]
    assert set(r) == {"schema", "t_s", "phase", "drive", "s_ref_m", "est", "setpoint", "ref", "truth"}
    assert r["schema"] == TELEMETRY_SCHEMA == "tandem.telemetry.v1"
    assert r["t_s"] == 1.0 and r["phase"] == "takeoff"
    assert r["drive"] == [0.0, 0.0]
    assert set(r["est"]) == {base_cfg.ugv.name, f.name} and len(r["est"][f.name]) == 4  # x, y, z, yaw
    assert r["est"][f.name][:2] == pytest.approx(list(f.start_m), abs=1e-3)
    assert len(r["setpoint"][f.name]) == 4  # roll, pitch, yaw, thrust
    assert len(r["ref"][f.name]) == 3
    assert r["truth"][f.name] == [round(v, 4) for v in (*f.start_m, 0.01, 0.01, -0.02, 0.5)]
    assert [row["phase"] for row in rows][0] in ("preflight", "arming")
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    phases = [e["to"] for e in events if e["kind"] == "phase"]
    assert phases[:2] == ["arming", "takeoff"]
    assert w.driver.events == events  # the in-memory list is what the file holds


def test_a_failsafe_event_stays_a_failsafe_in_the_run_folder(base_cfg, tmp_path):
    with RunRecorder(tmp_path) as rec:
        w = World(base_cfg, recorder=rec)
        w.follow = True
        for _ in range(1000):
            w.run(0.01)
            if w.snaps[-1][0] == Phase.HOVER:
                break
        assert w.snaps[-1][0] == Phase.HOVER
        w.uavs["uav1"].status = w.uavs["uav1"].status._replace(armed=False)  # disarmed in flight
        w.run(0.05)
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    fs = [e for e in events if e["kind"] == "failsafe"]
    assert fs and fs[0]["data_kind"] == "uav_disarmed"
    assert w.driver.completed is False


def test_finish_writes_metrics_json_with_the_extras(base_cfg, tmp_path):
    with RunRecorder(tmp_path) as rec:
        w = World(base_cfg, recorder=rec)
        w.run(0.5)
        m = w.driver.finish(sim_time_s=0.5, wall_time_s=0.01, extra={"stop_reason": "test", "counters": {"x": 1}})
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["schema"] == "tandem.metrics.v1" and on_disk["completed"] is False
    assert on_disk["stop_reason"] == "test" and on_disk["counters"] == {"x": 1}
    assert on_disk["realtime_factor"] == 50.0
    # No cooperative phase was flown: the errors are unknown (null), not zero.
    assert on_disk["ugv"]["lateral_max_m"] is None and math.isnan(m["ugv"]["lateral_max_m"])
    assert not list(tmp_path.glob("*.tmp"))
    assert (tmp_path / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # also for a run that never flew


def test_finish_without_a_recorder_only_returns_the_document(base_cfg, tmp_path):
    w = World(base_cfg)
    w.run(0.1)
    m = w.driver.finish(sim_time_s=0.1, wall_time_s=0.0)
    assert m["schema"] == "tandem.metrics.v1" and m["realtime_factor"] == 0.0
