"""Zenoh authentication and access control over real sessions on 127.0.0.1.

The threat (a tester's finding): anyone on the network could publish fake mocap poses
(fly the UAV away) or DriveCmds (override the UGV's brake). Per-run credentials make
zenoh's hub refuse a session without them, and its access rules refuse a put on a key
its sender's role does not own, so neither reaches the GCS or the UGV.
"""

from __future__ import annotations

import json
import pathlib
import stat
import threading
import time

import pytest
import zenoh

from gcs.adapters import zenoh_security
from gcs.adapters.bus import Bus, zenoh_settings
from gcs.adapters.schemas import DriveCmd, MocapPose, Truth, encode
from gcs.config import Config, load_config
from gcs.processes.launcher import resolve_ports, run_vehicles

pytestmark = pytest.mark.timeout(60)


def secured(tmp_path: pathlib.Path, hub: str = "gcs") -> Config:
    return zenoh_security.provision_run_credentials(resolve_ports(load_config()), tmp_path, hub=hub)


def bus(cfg: Config, role: str, node: str | None = None) -> Bus:
    return Bus(zenoh_settings(cfg, role=role), deployment=cfg.deployment.name, node=node or role)


def raw_session(cfg: Config, user: str | None = None, password: str | None = None) -> zenoh.Session:
    """A session as a stranger would open one: the hub's address, optional credentials.
    Peer mode, so opening succeeds even when no link can be made (the connection is what
    the hub refuses)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.zenoh.connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(conf)


def drive(seq: int, speed_mps: float = 1.0) -> bytes:
    return encode(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=speed_mps, steer_rad=0.3, valid_for_ms=500))


def pose(seq: int, body: str = "uav1") -> bytes:
    return encode(MocapPose(t_ns=time.monotonic_ns(), seq=seq, body=body, position_m=(9.0, 9.0, 9.0),
                            quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), tracking_valid=True))


def put_for(session: zenoh.Session, key: str, make, duration_s: float, encoding: str) -> None:
    enc = zenoh.Encoding(encoding)
    t_end = time.monotonic() + duration_s
    seq = 0
    while time.monotonic() < t_end:
        seq += 1
        session.put(key, make(seq), encoding=enc)
        time.sleep(0.02)


def wait_for(pred, timeout_s: float, period_s: float = 0.02):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(period_s)
    return None


def test_provisioned_files_are_private_and_the_run_config_names_them(tmp_path):
    cfg = secured(tmp_path)
    sec = cfg.zenoh.security
    assert sec.mode == "usrpwd" and cfg.zenoh.mode == "router" and cfg.zenoh.node_listen == []
    zdir = pathlib.Path(sec.credentials_dir)
    assert stat.S_IMODE(zdir.stat().st_mode) == 0o700
    users = zenoh_security.usernames(cfg)
    assert {"gcs", "ugv", "mocap", "uav-uav1", "viewer", "supervisor"} <= set(users)
    passwords = {u: zenoh_security.read_password(zdir, u) for u in users}
    assert len(set(passwords.values())) == len(users)  # one random password each
    for p in [*zdir.iterdir()]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    lines = pathlib.Path(sec.dictionary_file).read_text().splitlines()
    assert sorted(lines) == sorted(f"{u}:{pw}" for u, pw in passwords.items())
    # A second run gets other passwords.
    other = secured(tmp_path / "other")
    assert zenoh_security.read_password(other.zenoh.security.credentials_dir, "gcs") != passwords["gcs"]


def test_without_the_runs_credentials_no_drive_command_gets_through(tmp_path):
    cfg = secured(tmp_path, hub="supervisor")
    zdir = cfg.zenoh.security.credentials_dir
    key = f"tandem/{cfg.deployment.name}/{cfg.ugv.name}/cmd/drive"
    with bus(cfg, "supervisor") as hub, bus(cfg, "ugv", cfg.ugv.name) as ugv, bus(cfg, "gcs") as gcs:
        assert hub.settings.listen == tuple(cfg.zenoh.gcs_listen)
        got = ugv.subscribe(key, DriveCmd, depth=256)
        strangers = [
            raw_session(cfg),  # no credentials at all
            raw_session(cfg, "gcs", "not-the-password"),  # the right user, a wrong password
            raw_session(cfg, "gcs", zenoh_security.read_password(zdir, "ugv")),  # another user's password
        ]
        try:
            time.sleep(1.0)
            for s in strangers:
                # The hub refused the link: the stranger has nobody to talk to.
                assert list(s.info.peers_zid()) == [] and list(s.info.routers_zid()) == []
                put_for(s, key, drive, 0.5, DriveCmd.encoding())
        finally:
            for s in strangers:
                s.close()
        time.sleep(0.3)
        assert got.drain() == []
        assert got.malformed == 0
        # The GCS's own user does get through, over the same hub: the path works.
        pub = gcs.publisher(key, DriveCmd, command=True)
        seq = 0

        def sent_and_seen():
            nonlocal seq
            seq += 1
            pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=0.5, steer_rad=0.0, valid_for_ms=200))
            return got.drain()

        assert wait_for(sent_and_seen, 10.0)


def test_ugv_credentials_cannot_fake_mocap_or_drive_but_each_role_its_own(tmp_path):
    cfg = secured(tmp_path, hub="gcs")
    dep, ugv_name = cfg.deployment.name, cfg.ugv.name
    with bus(cfg, "gcs") as gcs, bus(cfg, "ugv", ugv_name) as ugv, bus(cfg, "mocap") as mocap, \
            bus(cfg, "uav", "uav1") as uav:
        k = gcs.keys
        mocap_seen = gcs.subscribe(f"{k.root}/mocap/*/pose", MocapPose, depth=256)
        drive_seen_by_gcs = gcs.subscribe(k.drive(ugv_name), DriveCmd, depth=256)
        drive_seen_by_uav = uav.subscribe(k.drive(ugv_name), DriveCmd, depth=256)
        truth_seen = mocap.subscribe(k.truth_all(), Truth, depth=256)
        alive = gcs.watch_alive()
        assert wait_for(lambda: {ugv_name, "mocap", "uav1"} <= alive.poll(), 10.0), "nodes did not join"
        time.sleep(0.5)  # the subscriptions have reached every router
        # ugv's valid credentials, keys it does not own: the hub drops the puts.
        put_for(ugv.session, k.mocap_pose("uav1"), pose, 0.5, MocapPose.encoding())
        put_for(ugv.session, k.drive(ugv_name), drive, 0.5, DriveCmd.encoding())
        put_for(uav.session, k.mocap_pose("uav1"), pose, 0.3, MocapPose.encoding())
        time.sleep(0.3)
        assert mocap_seen.drain() == [] and mocap_seen.malformed == 0
        assert drive_seen_by_gcs.drain() == [] and drive_seen_by_uav.drain() == []
        # Each role on its own keys does get through (so the silence above is the rules).
        zero = (0.0, 0.0, 0.0)
        truth = Truth(t_ns=1, seq=1, vehicle=ugv_name, position_m=zero, quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
                      velocity_mps=zero, rates_radps=zero)
        ugv_truth = ugv.publisher(k.truth(ugv_name), Truth)
        mocap_pub = mocap.publisher(k.mocap_pose("uav1"), MocapPose, express=True)
        gcs_drive = gcs.publisher(k.drive(ugv_name), DriveCmd, command=True)

        def each_role_delivers():
            ugv_truth.put(truth)
            mocap_pub.put(MocapPose(t_ns=time.monotonic_ns(), seq=1, body="uav1", position_m=zero,
                                    quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), tracking_valid=True))
            gcs_drive.put(DriveCmd(t_ns=time.monotonic_ns(), seq=1, speed_mps=0.0, steer_rad=0.0, valid_for_ms=100))
            return truth_seen.drain() and mocap_seen.drain() and drive_seen_by_uav.drain()

        assert wait_for(each_role_delivers, 10.0)


def test_tandem_sim_with_run_credentials_a_stranger_moves_nothing(tmp_path):
    """tandem sim's vehicles (UGV, mocap, UAV autopilot) with fresh credentials; the test
    is the GCS (the hub). A stranger without credentials, and an insider with the UGV's,
    try to drive the UGV and to inject a mocap pose: the UGV stays at rest and the GCS
    sees only the real mocap's poses; then the GCS's own command moves it."""
    cfg = resolve_ports(load_config())
    out = tmp_path / "sim"
    stop = threading.Event()
    rc: list[int] = []
    sim = threading.Thread(target=lambda: rc.append(run_vehicles(None, cfg, out_dir=out, stop=stop)), daemon=True)
    sim.start()
    try:
        assert wait_for(lambda: (out / "config.toml").exists(), 10.0)
        run_cfg = load_config(out / "config.toml")
        sec = run_cfg.zenoh.security
        assert sec.mode == "usrpwd" and pathlib.Path(sec.dictionary_file).parent == out.resolve() / "zenoh"
        text = (out / "config.toml").read_text()
        for user in zenoh_security.usernames(run_cfg):  # the config names the files, never a password
            assert zenoh_security.read_password(sec.credentials_dir, user) not in text
        dep, ugv_name = run_cfg.deployment.name, run_cfg.ugv.name
        with bus(run_cfg, "gcs") as gcs:
            k = gcs.keys
            truth = gcs.subscribe(k.truth(ugv_name), Truth, depth=1024)
            poses = gcs.subscribe(f"{k.root}/mocap/*/pose", MocapPose, depth=1024)
            alive = gcs.watch_alive()
            assert wait_for(lambda: {ugv_name, "mocap"} <= alive.poll(), 30.0), "vehicles did not join the hub"
            assert wait_for(lambda: truth.drain(), 10.0)
            start = wait_for(lambda: truth.latest(), 5.0)
            insider_pw = zenoh_security.read_password(sec.credentials_dir, "ugv")
            stranger, insider = raw_session(run_cfg), raw_session(run_cfg, "ugv", insider_pw)
            try:
                for s in (stranger, insider):
                    put_for(s, k.drive(ugv_name), drive, 1.0, DriveCmd.encoding())
                    put_for(s, k.mocap_pose("uav1"), pose, 0.3, MocapPose.encoding())
            finally:
                stranger.close()
                insider.close()
            seen = truth.drain()
            assert seen, "truth stopped"
            moved = max(abs(a - b) for tr in seen for a, b in zip(tr.position_m, start.position_m))
            assert moved < 1e-3, f"the UGV moved {moved:.3f} m on a stranger's command"
            assert max(abs(v) for tr in seen for v in tr.velocity_mps) < 1e-3
            got = poses.drain()
            assert got, "the real mocap went silent"
            assert all(p.position_m != (9.0, 9.0, 9.0) for p in got), "an injected pose reached the GCS"
            # The GCS's own command does move it: the silence above was the security.
            pub = gcs.publisher(k.drive(ugv_name), DriveCmd, command=True)
            seq = 0

            def driven():
                nonlocal seq
                seq += 1
                pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=seq, speed_mps=0.3, steer_rad=0.0, valid_for_ms=300))
                now = truth.drain()
                return now and max(abs(v) for v in now[-1].velocity_mps) > 0.05

            assert wait_for(driven, 10.0), "the GCS's own command did not move the UGV"
    finally:
        stop.set()
        sim.join(30.0)
    assert not sim.is_alive()
    assert rc == [0]


def _make_certs(d: pathlib.Path) -> dict[str, pathlib.Path]:
    """A throw-away CA and a server certificate for localhost/127.0.0.1 (openssl CLI)."""
    import subprocess

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=30)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "1",
        "-subj", "/CN=tandem-test-ca")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "srv.key", "-out", "srv.csr", "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run("x509", "-req", "-in", "srv.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", "srv.pem",
        "-days", "1", "-extfile", "ext.cnf")
    return {"ca": d / "ca.pem", "cert": d / "srv.pem", "key": d / "srv.key"}


@pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="needs the openssl CLI for test certificates")
def test_tls_hub_with_run_credentials(tmp_path):
    """The hub on a tls/ endpoint (what a WiFi link would use): a node with the CA and
    its credentials gets through; a stranger with the CA but no credentials does not."""
    from gcs.processes.launcher import free_port

    certs = _make_certs(tmp_path)
    ep = f"tls/localhost:{free_port('tcp')}"
    cfg = load_config(overrides={"zenoh": {"gcs_listen": [ep], "connect": [ep], "security": {"tls": {
        "enabled": True, "root_ca_certificate": str(certs["ca"]), "listen_certificate": str(certs["cert"]),
        "listen_private_key": str(certs["key"]), "connect_certificate": "", "connect_private_key": "",
        "enable_mtls": False}}}})
    cfg = zenoh_security.provision_run_credentials(cfg, tmp_path / "run")
    key = f"tandem/{cfg.deployment.name}/{cfg.ugv.name}/cmd/drive"
    with bus(cfg, "gcs") as gcs, bus(cfg, "ugv", cfg.ugv.name) as ugv:
        got = ugv.subscribe(key, DriveCmd, depth=64)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs["ca"])))
        with zenoh.open(conf) as stranger:
            time.sleep(1.0)
            put_for(stranger, key, drive, 0.5, DriveCmd.encoding())
        assert got.drain() == []
        pub = gcs.publisher(key, DriveCmd, command=True)

        def seen():
            pub.put(DriveCmd(t_ns=time.monotonic_ns(), seq=1, speed_mps=0.0, steer_rad=0.0, valid_for_ms=100))
            return got.drain()

        assert wait_for(seen, 10.0), "no delivery over TLS with the run's credentials"


def test_no_user_keeps_another_node_alive_with_its_liveliness_token(tmp_path):
    """A token on ``alive/<ugv>`` keeps the UGV alive at the GCS (zenoh_links.py), so a
    forged one would stop the ``ugv_lost`` failsafe from ever firing: the hub accepts a
    token only on the sender's own nodes (the reviewer's probe, the read-only viewer)."""
    cfg = secured(tmp_path, hub="supervisor")
    ugv_name = cfg.ugv.name
    with bus(cfg, "supervisor") as _hub, bus(cfg, "gcs") as gcs, bus(cfg, "uav", "uav1"), \
            bus(cfg, "viewer", "check") as viewer:
        ugv = bus(cfg, "ugv", ugv_name).__enter__()
        try:
            k = gcs.keys
            tokens = [viewer.session.liveliness().declare_token(k.alive(n)) for n in (ugv_name, "uav7")]
            time.sleep(0.5)
            alive = gcs.watch_alive()  # history: the tokens declared before it
            # The viewer's own node, the UGV's and the UAV's own tokens do get through.
            assert wait_for(lambda: {ugv_name, "uav1", "check"} <= alive.poll(), 10.0), alive.poll()
            tokens.append(viewer.session.liveliness().declare_token(k.alive("uav9")))  # live, not history
            time.sleep(1.0)
            assert not {"uav7", "uav9"} & alive.poll(), alive.poll()
            ugv.close()  # the real UGV goes: the GCS must see it go, whatever the viewer holds
            assert wait_for(lambda: ugv_name not in alive.poll(), 10.0), "a dead UGV still counts alive"
            for t in tokens:
                t.undeclare()
        finally:
            ugv.close()
