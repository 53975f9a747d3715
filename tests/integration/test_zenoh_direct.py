"""The GCS's direct Zenoh endpoint (``zenoh.direct_endpoints``, issue 12), over real
sessions: with tandem run's per-run credentials the mocap and the UGV also connect
straight to the GCS, so a pose and a drive command take one hop instead of two through
the hub, and the GCS applies the hub's rules to them there: the link is no way around
the hub's authentication or access control.
"""

from __future__ import annotations

import json
import pathlib
import time

import pytest
import zenoh

from gcs.adapters import zenoh_security
from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.schemas import DriveCmd, MocapPose, Truth, UgvState
from gcs.config import Config, ConfigError, config_from_dict, config_to_dict, load_config
from gcs.processes.launcher import resolve_ports
from helpers import wait_until as wait_for

pytestmark = pytest.mark.timeout(90)

ZERO = (0.0, 0.0, 0.0)
IDENT = (1.0, 0.0, 0.0, 0.0)


def secured(tmp_path: pathlib.Path) -> Config:
    return zenoh_security.provision_run_credentials(resolve_ports(load_config()), tmp_path, hub="supervisor")


@pytest.fixture
def run_cfg(tmp_path):
    """tandem run's secured config; a long tmp_path puts the socket in a private
    temporary folder, removed afterwards as tandem run removes it."""
    cfg = secured(tmp_path)
    yield cfg
    zenoh_security.remove_socket_folder(cfg)


def bus(cfg: Config, role: str, node: str | None = None) -> Bus:
    return Bus(zenoh_settings(cfg, role=role), deployment=cfg.deployment.name, node=node or role)


def stranger(endpoint: str, user: str | None = None, password: str | None = None) -> zenoh.Session:
    """A session aimed at the GCS's direct endpoint, as an outsider opens one."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(conf)


def pose(seq: int) -> MocapPose:
    return MocapPose(t_ns=time.monotonic_ns(), seq=seq, body="uav1", position_m=ZERO, quaternion_wxyz=IDENT,
                     tracking_valid=True)


def drive(seq: int) -> DriveCmd:
    return DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=1.0, steer_rad=0.3, valid_for_ms=500)


def test_run_credentials_give_the_gcs_a_private_socket_for_mocap_and_ugv_only(tmp_path, run_cfg):
    cfg = run_cfg
    sec = cfg.zenoh.security
    [ep] = cfg.zenoh.direct_endpoints
    assert ep.startswith("unixsock-stream/") and ep.endswith("/gcs.sock")
    users = sorted(line.split(":", 1)[0] for line in pathlib.Path(sec.direct_dictionary_file).read_text().splitlines())
    assert users == ["mocap", "ugv"]
    # tandem sim's hub is the GCS itself: nothing to skip, no direct endpoint.
    assert zenoh_security.provision_run_credentials(resolve_ports(load_config()), tmp_path / "sim", hub="gcs") \
        .zenoh.direct_endpoints == []


def test_direct_links_carry_poses_and_drive_commands_under_the_hubs_rules(run_cfg):
    cfg = run_cfg
    [ep] = cfg.zenoh.direct_endpoints
    ugv_name = cfg.ugv.name
    hub = bus(cfg, "supervisor").__enter__()
    try:
        with bus(cfg, "gcs") as gcs, bus(cfg, "ugv", ugv_name) as ugv, bus(cfg, "mocap") as mocap, \
                bus(cfg, "uav", "uav1") as uav:
            k = gcs.keys
            poses = gcs.subscribe(k.mocap_pose("uav1"), MocapPose, depth=256)
            states = gcs.subscribe(k.ugv_state(ugv_name), UgvState, depth=256)
            uav_truth = gcs.subscribe(k.truth("uav1"), Truth, depth=256)
            drives = ugv.subscribe(k.drive(ugv_name), DriveCmd, depth=256)
            elsewhere = ugv.session.declare_subscriber("other/**", zenoh.handlers.FifoChannel(256))
            # The mocap and the UGV are the GCS's direct neighbours; the UAV is not.
            gcs_zid = str(gcs.session.info.zid())
            assert wait_for(lambda: gcs_zid in {str(z) for z in mocap.session.info.routers_zid()}, 10.0)
            assert wait_for(lambda: gcs_zid in {str(z) for z in ugv.session.info.routers_zid()}, 10.0)
            assert gcs_zid not in {str(z) for z in uav.session.info.routers_zid()}
            alive = gcs.watch_alive()
            assert wait_for(lambda: {ugv_name, "mocap", "uav1"} <= alive.poll(), 10.0), "nodes did not join"
            time.sleep(0.5)  # the subscriptions have reached every router

            # Valid credentials, keys the role does not own: dropped on the direct link too
            # (the GCS would otherwise relay them to the hub under its own name).
            ugv_forged_pose = ugv.publisher(k.mocap_pose("uav1"), MocapPose)
            mocap_forged_drive = mocap.publisher(k.drive(ugv_name), DriveCmd)
            mocap_forged_state = mocap.session.declare_publisher(k.ugv_state(ugv_name))
            for i in range(25):
                ugv_forged_pose.put(pose(i + 1))
                mocap_forged_drive.put(drive(i + 1))
                mocap_forged_state.put(b"{}", encoding=zenoh.Encoding(UgvState.encoding()))
                mocap.session.put("other/x", b"x")
                time.sleep(0.02)
            time.sleep(0.3)
            assert poses.drain() == [] and drives.drain() == [] and states.malformed == 0
            assert states.drain() == [] and elsewhere.try_recv() is None

            # Outsiders at the socket: no credentials, or a user the hub knows but the
            # GCS's direct dictionary does not (a UAV's).
            # Each opened inside its own `with`: a failed assertion closes it too.
            zdir = cfg.zenoh.security.credentials_dir
            for creds in ((), ("uav-uav1", zenoh_security.read_password(zdir, "uav-uav1"))):
                with stranger(ep, *creds) as s:
                    time.sleep(0.5)
                    assert list(s.info.peers_zid()) == [] and list(s.info.routers_zid()) == []

            # Each role's own keys get through, and so does what crosses the hub.
            pose_pub = mocap.publisher(k.mocap_pose("uav1"), MocapPose, express=True)
            drive_pub = gcs.publisher(k.drive(ugv_name), DriveCmd, command=True)
            truth_pub = uav.publisher(k.truth("uav1"), Truth)
            seq = 0

            def delivered():
                nonlocal seq
                seq += 1
                pose_pub.put(pose(seq))
                drive_pub.put(drive(seq))
                truth_pub.put(Truth(t_ns=1, seq=seq, vehicle="uav1", position_m=ZERO, quaternion_wxyz=IDENT,
                                    velocity_mps=ZERO, rates_radps=ZERO))
                return poses.drain() and drives.drain() and uav_truth.drain()

            assert wait_for(delivered, 10.0)

            # Without the hub the mocap -> GCS -> UGV path still works: it is the direct one.
            hub.__exit__(None, None, None)
            time.sleep(0.5)
            poses.drain(), drives.drain()

            def direct_only():
                nonlocal seq
                seq += 1
                pose_pub.put(pose(seq))
                drive_pub.put(drive(seq))
                return poses.drain() and drives.drain()

            assert wait_for(direct_only, 10.0)
    finally:
        hub.close()


def test_a_direct_user_cannot_keep_the_ugv_alive(run_cfg):
    """The mocap, connected straight to the GCS, declares the UGV's liveliness token: the
    GCS's direct rules refuse it as the hub's do, so the UGV's going is seen."""
    cfg = run_cfg
    ugv_name = cfg.ugv.name
    with bus(cfg, "supervisor"), bus(cfg, "gcs") as gcs, bus(cfg, "mocap") as mocap:
        ugv = bus(cfg, "ugv", ugv_name).__enter__()
        try:
            gcs_zid = str(gcs.session.info.zid())
            assert wait_for(lambda: gcs_zid in {str(z) for z in mocap.session.info.routers_zid()}, 10.0)
            k = gcs.keys
            tokens = [mocap.session.liveliness().declare_token(k.alive(n)) for n in (ugv_name, "ugvX")]
            alive = gcs.watch_alive()
            assert wait_for(lambda: {ugv_name, "mocap"} <= alive.poll(), 10.0), alive.poll()
            time.sleep(1.0)
            assert "ugvX" not in alive.poll()
            ugv.close()
            assert wait_for(lambda: ugv_name not in alive.poll(), 10.0), "a dead UGV still counts alive"
            for t in tokens:
                t.undeclare()
        finally:
            ugv.close()


def test_the_gcs_with_direct_endpoints_has_no_other_listener(run_cfg):
    """The GCS's direct rules take any link of another protocol than unixsock-stream for
    its own link to the hub; the reviewer's probe gave the GCS a TCP listener too
    (node_listen), where a session with the UGV's credentials had a forged mocap pose
    accepted. That config is refused, and the GCS listens on its socket only."""
    cfg = run_cfg
    d = config_to_dict(cfg)
    d["zenoh"]["node_listen"] = ["tcp/127.0.0.1:0"]
    with pytest.raises(ConfigError) as e:
        config_from_dict(d, source="<probe>")
    assert e.value.key == "zenoh.node_listen" and "direct_endpoints" in e.value.reason
    settings = zenoh_settings(cfg, role="gcs")
    assert settings.listen == tuple(cfg.zenoh.direct_endpoints) and not settings.autoconnect
