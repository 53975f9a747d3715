"""[zenoh.security]: the default loads; bad values and paths are ConfigErrors naming the
file, the key and the reason; the generated access rules say what docs/security.md says."""

import json
import pathlib

import pytest
import zenoh

from gcs.adapters import zenoh_security
from gcs.adapters.bus import zenoh_settings
from gcs.config import ConfigError, load_config


def sec(**fields):
    return {"zenoh": {"security": fields}}


def test_default_is_per_run_with_access_control():
    s = load_config().zenoh.security
    assert s.mode == "per_run" and s.access_control and not s.tls.enabled
    assert load_config().zenoh.hub == "gcs"


@pytest.mark.parametrize(
    ("overrides", "key", "reason"),
    [
        (sec(mode="tls-please"), "zenoh.security.mode", "Invalid enum value"),
        (sec(mode="usrpwd"), "zenoh.security", "credentials_dir is required"),
        (sec(mode="usrpwd", credentials_dir="/nonexistent/zenoh"), "zenoh.security", "no such folder"),
        (sec(mode="none", access_control=True), "zenoh.security", "access_control needs authentication"),
        (sec(password="hunter2"), "zenoh.security.password", "unknown field"),
        (sec(tls={"enabled": True}), "zenoh.security.tls", "root_ca_certificate is required"),
        ({"zenoh": {"hub": "anyone"}}, "zenoh.hub", "Invalid enum value"),
        ({"zenoh": {"mode": "mesh"}}, "zenoh.mode", "Invalid enum value"),
    ],
)
def test_bad_security_values_name_file_key_reason(overrides, key, reason):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=overrides)
    assert e.value.key == key
    assert reason in e.value.reason
    assert e.value.path.endswith("default.toml")


def test_bad_paths_are_named(tmp_path):
    creds = tmp_path / "creds"
    creds.mkdir()
    with pytest.raises(ConfigError) as e:
        load_config(overrides=sec(mode="usrpwd", credentials_dir=str(creds), dictionary_file=str(tmp_path / "nope")))
    assert e.value.key == "zenoh.security" and "dictionary_file: no such file" in e.value.reason
    with pytest.raises(ConfigError) as e:
        load_config(overrides=sec(mode="usrpwd", credentials_dir=str(creds), access_control=True))
    assert "access_control needs dictionary_file" in e.value.reason
    ca = tmp_path / "ca.pem"
    ca.write_text("x")
    with pytest.raises(ConfigError) as e:
        load_config(overrides=sec(tls={"enabled": True, "root_ca_certificate": str(ca),
                                       "listen_certificate": str(ca)}))
    assert e.value.key == "zenoh.security.tls" and "go together" in e.value.reason
    with pytest.raises(ConfigError) as e:
        load_config(overrides=sec(tls={"enabled": True, "root_ca_certificate": str(tmp_path / "missing.pem")}))
    assert "root_ca_certificate: no such file" in e.value.reason


def test_a_lab_config_with_its_own_files_loads(tmp_path):
    creds = tmp_path / "creds"
    creds.mkdir()
    (creds / "ugv.password").write_text("s3cret\n")
    cfg = load_config(overrides=sec(mode="usrpwd", credentials_dir=str(creds), dictionary_file="",
                                    access_control=False))
    # A vehicle reads only its own file; no dictionary, no rules (the lab's router has them).
    opts = dict(zenoh_settings(cfg, role="ugv")._security_options("ugv1"))
    assert json.loads(opts["transport/auth/usrpwd"]) == {"user": "ugv", "password": "s3cret"}
    assert "access_control" not in opts
    with pytest.raises(RuntimeError, match="mocap.password"):
        zenoh_settings(cfg, role="mocap")._security_options("mocap")


def test_tls_paths_pass_through_to_zenoh(tmp_path):
    files = {k: tmp_path / f"{k}.pem" for k in ("ca", "cert", "key")}
    for p in files.values():
        p.write_text("x")
    cfg = load_config(overrides=sec(mode="none", access_control=False, tls={
        "enabled": True, "root_ca_certificate": str(files["ca"]), "connect_certificate": str(files["cert"]),
        "connect_private_key": str(files["key"]), "enable_mtls": True}))
    opts = dict(zenoh_settings(cfg, role="gcs")._security_options("gcs"))
    assert "transport/auth/usrpwd" not in opts
    assert json.loads(opts["transport/link/tls/root_ca_certificate"]) == str(files["ca"])
    assert json.loads(opts["transport/link/tls/enable_mtls"]) is True
    conf = zenoh.Config()
    for k, v in opts.items():
        conf.insert_json5(k, v)  # zenoh knows every key we write


def test_access_rules_give_each_role_only_its_own_keys():
    cfg = load_config()
    acl = zenoh_security.access_control(cfg)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s["usernames"] for s in acl["subjects"]}
    root = f"tandem/{cfg.deployment.name}"

    def puts_of(user):
        out = []
        for pol in acl["policies"]:
            if any(user in subjects[s] for s in pol["subjects"]):
                for r in pol["rules"]:
                    if "put" in rules[r]["messages"] and "ingress" in rules[r]["flows"]:
                        out += rules[r]["key_exprs"]
        return sorted(out)

    assert puts_of("gcs") == sorted([f"{root}/*/cmd/**", f"{root}/gcs/**"])
    assert puts_of("mocap") == [f"{root}/mocap/**"]
    assert puts_of("ugv") == sorted([f"{root}/{cfg.ugv.name}/state", f"{root}/sim/{cfg.ugv.name}/**"])
    assert puts_of("uav-uav1") == [f"{root}/sim/uav1/**"]
    assert puts_of("viewer") == [] and puts_of("supervisor") == []
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(acl))  # zenoh accepts the block as written


def test_per_run_provisioning_leaves_other_modes_alone(tmp_path):
    cfg = load_config(overrides=sec(mode="none", access_control=False))
    assert zenoh_security.provision_run_credentials(cfg, tmp_path) is cfg
    assert not (tmp_path / "zenoh").exists()
    out = zenoh_security.provision_run_credentials(load_config(), tmp_path, hub="supervisor")
    assert out.zenoh.hub == "supervisor" and out.zenoh.mode == "router"
    assert pathlib.Path(out.zenoh.security.dictionary_file).is_file()


def _ingress_keys(acl, user, message):
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s.get("usernames", []) for s in acl["subjects"]}
    out = []
    for pol in acl["policies"]:
        if any(user in subjects[s] for s in pol["subjects"]):
            for r in pol["rules"]:
                if message in rules[r]["messages"] and "ingress" in rules[r]["flows"]:
                    out += rules[r]["key_exprs"]
    return sorted(out)


def test_each_user_declares_liveliness_only_for_its_own_nodes():
    # A token on alive/<ugv> keeps the UGV "alive" at the GCS (ugv_lost never fires):
    # only the UGV's own user may hold it, on the hub and on the GCS's direct link.
    cfg = load_config()
    root = f"tandem/{cfg.deployment.name}"
    for acl in (zenoh_security.access_control(cfg), zenoh_security.direct_access_control(cfg)):
        assert _ingress_keys(acl, "ugv", "liveliness_token") == [f"{root}/alive/{cfg.ugv.name}"]
        assert _ingress_keys(acl, "mocap", "liveliness_token") == sorted(
            f"{root}/alive/{n}" for n in ("mocap", "mocap-bridge", "mocap-faulty"))
        for user in ("viewer", "supervisor", "gcs", "uav-uav1"):
            keys = _ingress_keys(acl, user, "liveliness_token")
            assert f"{root}/alive/{cfg.ugv.name}" not in keys and f"{root}/**" not in keys
        # Nobody may declare a queryable or answer a query (a reply speaks for another node).
        for user in zenoh_security.usernames(cfg):
            for m in ("declare_queryable", "reply", "query"):
                assert _ingress_keys(acl, user, m) == [], (user, m)
    hub = zenoh_security.access_control(cfg)
    assert _ingress_keys(hub, "viewer", "liveliness_token") == [f"{root}/alive/check"]
    assert _ingress_keys(hub, "uav-uav1", "liveliness_token") == [f"{root}/alive/uav1"]
    for acl in (hub, zenoh_security.direct_access_control(cfg)):
        zenoh.Config().insert_json5("access_control", json.dumps(acl))  # zenoh accepts it


def test_every_bus_node_is_one_its_user_may_declare_alive():
    # The table of alive_nodes must follow the code: a new Bus(..., node="x") whose user
    # may not declare alive/x would be refused its liveliness token by the hub.
    import re

    cfg = load_config()
    root = pathlib.Path(__file__).resolve().parents[2]
    call = re.compile(r'Bus\(zenoh_settings\(cfg, role="(\w+)"\)[^\n]*node="([\w-]+)"')
    found = []
    for path in [*(root / "gcs").rglob("*.py"), *(root / "vehicles_sim").rglob("*.py")]:
        for role, node in call.findall(path.read_text(encoding="utf-8")):
            found.append((role, node))
            assert node in zenoh_security.alive_nodes(cfg, zenoh_security.username(role, "uav1")), (path, role, node)
    assert ("mocap", "mocap") in found and ("viewer", "check") in found


@pytest.mark.parametrize(("zenoh_overrides", "key"), [
    ({"node_listen": ["tcp/127.0.0.1:0"]}, "zenoh.node_listen"),
    ({"node_listen": [], "connect": ["unixsock-stream//tmp/hub.sock"]}, "zenoh.connect"),
])
def test_direct_endpoints_refuse_another_listener_or_a_unixsock_hub(zenoh_overrides, key):
    with pytest.raises(ConfigError) as e:
        load_config(overrides={"zenoh": {"direct_endpoints": ["unixsock-stream//tmp/gcs.sock"],
                                         "security": {"mode": "none", "access_control": False}, **zenoh_overrides}})
    assert e.value.key == key and "direct_endpoints" in e.value.reason and e.value.path.endswith("default.toml")


def test_a_long_run_path_puts_the_socket_in_a_private_folder_removed_at_the_end(tmp_path):
    import os
    import stat

    deep = tmp_path / ("x" * 100)
    cfg = zenoh_security.provision_run_credentials(load_config(), deep, hub="supervisor")
    [ep] = cfg.zenoh.direct_endpoints
    folder = zenoh_security.socket_folder(cfg)
    try:
        assert folder is not None and ep == f"unixsock-stream/{folder / 'gcs.sock'}"
        assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700  # not the umask's
        assert len(ep.split("/", 1)[1]) < 100
    finally:
        zenoh_security.remove_socket_folder(cfg)
    assert not folder.exists()
    # A short run path keeps the socket in the run's own zenoh/ folder: nothing to remove.
    short = zenoh_security.provision_run_credentials(load_config(), tmp_path / "r", hub="supervisor")
    assert zenoh_security.socket_folder(short) is None
    zenoh_security.remove_socket_folder(short)
    assert (tmp_path / "r" / "zenoh").is_dir()
