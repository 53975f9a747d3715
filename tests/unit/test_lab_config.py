"""config/lab.example.toml stays a valid config (the real loader reads it), and the
outside-router topology (`hub = "router"`, `tandem router`) is configured as documented:
clients that only connect, a router that is the hub with the dictionary and the rules,
per-run credentials that only the router may make."""

import json
import pathlib

import pytest

from gcs.adapters import zenoh_security
from gcs.adapters.bus import router_settings, zenoh_settings
from gcs.config import ConfigError, load_config
from gcs.processes.check import rate_age_jitter
from gcs.processes.router import client_config

LAB = pathlib.Path(__file__).resolve().parents[2] / "config" / "lab.example.toml"


def test_lab_example_loads_with_the_real_loader():
    cfg = load_config(LAB)
    # What the file says it configures: OptiTrack through the bridge, a PX4 over UDP,
    # a ROS 2 car, every process a client of one router.
    assert cfg.mocap.source.backend == "motioncapture" and cfg.mocap.source.system == "optitrack"
    assert cfg.mocap.source.hostname and set(cfg.mocap.source.bodies) == {cfg.ugv.name, cfg.team.followers[0].name}
    assert cfg.team.followers[0].mavlink.startswith(("udp:", "udpin:"))
    assert cfg.ugv.link == "ros2"
    assert (cfg.zenoh.hub, cfg.zenoh.mode, cfg.zenoh.multicast_scouting) == ("router", "client", False)
    assert cfg.mavlink.vision_path == "gcs"  # the bridge's poses reach the UAV through the GCS


def test_lab_example_is_commented_on_every_changed_line():
    text = LAB.read_text()
    assert text.count("LAB") >= 15  # the lines a lab changes are marked


def _opts(settings, node="n"):
    conf = settings.to_zenoh(node=node)
    return {k: json.loads(conf.get_json(k)) for k in ("mode", "listen/endpoints", "connect/endpoints")}, conf


def test_router_writes_a_client_config_with_its_own_credentials(tmp_path):
    cfg = client_config(load_config(), ["tcp/0.0.0.0:7501"], tmp_path)
    z = cfg.zenoh
    assert (z.hub, z.mode, z.node_listen) == ("router", "client", [])
    assert z.connect == ["tcp/127.0.0.1:7501"]  # a wildcard listen is reached on loopback here
    assert z.security.mode == "usrpwd" and z.security.access_control
    d = tmp_path / "zenoh"
    assert (d / "dictionary.txt").stat().st_mode & 0o777 == 0o600
    assert all((d / f"{u}.password").exists() for u in zenoh_security.usernames(cfg))
    # Every tandem process is a node that only connects: no listener of its own.
    opts, _ = _opts(zenoh_settings(cfg, role="gcs"), node="gcs")
    assert opts == {"mode": "client", "listen/endpoints": [], "connect/endpoints": ["tcp/127.0.0.1:7501"]}
    # The router is the hub: zenoh's router mode, its listen endpoint, the dictionary and
    # the access rules, and no user of its own.
    opts, conf = _opts(router_settings(cfg))
    assert opts == {"mode": "router", "listen/endpoints": ["tcp/0.0.0.0:7501"], "connect/endpoints": []}
    usrpwd = json.loads(conf.get_json("transport/auth/usrpwd"))
    assert usrpwd["dictionary_file"] and usrpwd.get("user") is None and usrpwd.get("password") is None
    assert json.loads(conf.get_json("access_control"))["default_permission"] == "deny"


def test_a_lab_config_keeps_the_routers_address(tmp_path):
    cfg = client_config(load_config(LAB), ["tcp/0.0.0.0:7447"], tmp_path)
    assert cfg.zenoh.connect == ["tcp/192.168.1.10:7447"]


def test_only_the_router_makes_credentials_for_an_outside_router(tmp_path):
    cfg = load_config(overrides={"zenoh": {"hub": "router", "mode": "client"}})
    with pytest.raises(ConfigError) as e:
        zenoh_security.provision_run_credentials(cfg, tmp_path, hub="supervisor")  # what tandem run asks
    assert e.value.key == "zenoh.security.mode" and "tandem router" in e.value.reason
    with pytest.raises(ConfigError) as e:
        load_config(overrides={"zenoh": {"hub": "router", "connect": []}})
    assert e.value.key == "zenoh.connect" and "router's endpoint" in e.value.reason


def test_rate_age_jitter_of_arrivals():
    t = [0, 10_000_000, 20_000_000, 32_000_000]  # ns: gaps 10, 10, 12 ms
    rate, age, jitter, gap = rate_age_jitter(t, 40_000_000)
    assert rate == pytest.approx(3 / 0.032)
    assert age == pytest.approx(8.0) and gap == pytest.approx(12.0)
    assert jitter == pytest.approx(((4 / 9 + 4 / 9 + 16 / 9) / 3) ** 0.5)
    assert rate_age_jitter([], 1)[1] == float("inf")
