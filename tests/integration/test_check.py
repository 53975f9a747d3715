"""`tandem check` against `tandem sim` (the simulated vehicles alone, real processes over
Zenoh and MAVLink on loopback): every item passes; a wrong MAVLink port and a body the
mocap does not have fail those items, and only those, with exit 1."""

import json
import os
import queue
import signal
import threading
import time

import natnet_server as natnet  # tests/natnet_server.py: a broken module must fail, not skip
import pytest
from conftest import write_config_in
from helpers import processes_mentioning, tandem

from gcs.config import config_from_dict, config_to_dict, load_config, save_config
from gcs.processes.launcher import free_port

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def sim_config(tmp_path_factory):
    """`tandem sim` on free ports; yields the config it printed (with its credentials)."""
    d = tmp_path_factory.mktemp("check")
    # Signed MAVLink, as a lab should fly: the check's link signs and must see signed frames.
    _, path = write_config_in(d, {"mavlink": {"signing_key_hex": "5a" * 32}})
    out = d / "sim"
    p = tandem("sim", "--config", str(path), "--out", str(out))
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in p.stdout], daemon=True).start()
    try:
        end = time.monotonic() + 90
        while True:
            assert time.monotonic() < end and p.poll() is None, f"tandem sim not up: {p.stderr.read() if p.poll() is not None else ''}"
            try:
                if "vehicles up" in lines.get(timeout=0.2):
                    break
            except queue.Empty:
                pass
        yield out / "config.toml"
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)  # tandem sim stops its vehicles on Ctrl-C
            try:
                p.wait(timeout=20)
            except Exception:  # noqa: BLE001 - whatever happened, nothing may outlive the test
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        assert processes_mentioning(str(out)) == []


def _check(path, *extra):
    p = tandem("check", "--config", str(path), *extra)
    try:
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode, stdout, stderr


def test_check_against_tandem_sim_all_pass(sim_config):
    rc, stdout, stderr = _check(sim_config, "--json")
    doc = json.loads(stdout)
    assert rc == 0 and doc["ok"] is True, f"{stdout}\n{stderr}"
    assert doc["schema"] == "tandem.check.v1"
    names = [i["name"] for i in doc["items"]]
    assert names == ["zenoh", "mocap ugv1", "mocap uav1", "ugv ugv1", "uav1 heartbeat", "uav1 vision",
                     "uav1 failsafe", "uav1 signing", "uav1 clock"]
    assert all(set(i) == {"name", "ok", "detail"} and i["ok"] for i in doc["items"])
    by = {i["name"]: i["detail"] for i in doc["items"]}
    # The figures the issue names: rate, age, jitter; heartbeat fields; TIMESYNC offset.
    assert " Hz, age " in by["mocap uav1"] and "jitter" in by["mocap uav1"]
    assert by["uav1 heartbeat"].startswith("px4, sysid 1,") and "disarmed" in by["uav1 heartbeat"]
    assert "COM_OF_LOSS_T" in by["uav1 failsafe"] and "COM_OBL_RC_ACT" in by["uav1 failsafe"]
    assert "offset" in by["uav1 clock"] and "ms" in by["uav1 clock"]
    assert by["uav1 signing"].startswith("on: ") and ", 0 rejected" in by["uav1 signing"]
    # One host, one monotonic clock: the simulated autopilot's TIMESYNC offset is ~0.
    offset_ms = float(by["uav1 clock"].split("offset ")[1].split(" ms")[0])
    assert abs(offset_ms) < 5.0


def test_check_fails_a_wrong_mavlink_port_and_an_unknown_body(sim_config, tmp_path):
    d = config_to_dict(load_config(sim_config))
    uav1 = d["team"]["followers"][0]
    ghost = {**uav1, "name": "ghost", "sysid": 7, "start_m": [-2.6, -0.2],
             "mavlink": f"udp:127.0.0.1:{free_port('udp')}"}
    uav1["mavlink"] = f"udp:127.0.0.1:{free_port('udp')}"  # nobody there
    d["team"]["followers"].append(ghost)
    bad = save_config(config_from_dict(d, source="<test>"), tmp_path / "bad.toml")
    t0 = time.monotonic()
    rc, stdout, stderr = _check(bad)
    assert rc == 1, f"{stdout}\n{stderr}"
    status = {line[6:24].strip(): line[:4] for line in stdout.splitlines() if line[:4] in ("PASS", "FAIL")}
    assert status["mocap ghost"] == "FAIL" and status["uav1 heartbeat"] == "FAIL"
    assert status["ghost heartbeat"] == "FAIL"
    # What is really there still passes: the check judges item by item.
    assert status["zenoh"] == status["mocap ugv1"] == status["mocap uav1"] == status["ugv ugv1"] == "PASS"
    assert "check: " in stdout and "failed" in stdout.splitlines()[-1]
    assert time.monotonic() - t0 < 30  # bounded by the heartbeat timeout and the windows


def _motive_config(tmp_path, motive, *, connect_timeout_s: float):
    """A config whose mocap is the tests' NatNet server, through `tandem mocap-bridge`."""
    return write_config_in(tmp_path, {
        "mocap": {"source": {"backend": "motioncapture", "system": "optitrack", "hostname": "127.0.0.1",
                             "options": {"port_command": str(motive.command_port)},
                             "connect_timeout_s": connect_timeout_s}},
        "mavlink": {"vision_path": "gcs", "heartbeat_timeout_s": 0.5},
        "zenoh": {"security": {"mode": "none", "access_control": False}},
    })


def test_check_fails_the_mocap_items_when_the_bridge_server_never_answers(tmp_path):
    """backend = "motioncapture": the check runs `tandem mocap-bridge` as its child; a
    Motive that never answers the handshake fails the bodies within connect_timeout_s + 2 s."""
    from gcs.processes.check import run_check

    with natnet.NatNetServer(silent=True) as motive:
        cfg, path = _motive_config(tmp_path, motive, connect_timeout_s=2.0)
        t0 = time.monotonic()
        items = {i.name: i for i in run_check(cfg, config_path=path)}
        elapsed_s = time.monotonic() - t0
    assert not items["mocap ugv1"].ok and not items["mocap uav1"].ok
    assert "mocap-bridge" in items["mocap uav1"].detail, items["mocap uav1"].detail
    assert elapsed_s < 2.0 + 2.0, f"{elapsed_s:.1f} s"  # the issue: within connect_timeout_s + 2 s
    assert processes_mentioning(str(path)) == []  # the bridge child is gone


def test_check_judges_the_bodies_a_mocap_bridge_publishes(tmp_path):
    """The same child against a Motive that streams: each body's item passes with its figures."""
    from gcs.processes.check import run_check

    with natnet.NatNetServer(rate_hz=120.0) as motive:
        motive.set_body("ugv1", (-2.0, 0.15, 0.2), (0.0, 0.0, 0.0, 1.0))  # Motive's Y-up frame
        motive.set_body("uav1", (-2.3, 0.05, 0.2), (0.0, 0.0, 0.0, 1.0))
        cfg, path = _motive_config(tmp_path, motive, connect_timeout_s=5.0)
        items = {i.name: i for i in run_check(cfg, config_path=path)}
    for body in ("ugv1", "uav1"):
        assert items[f"mocap {body}"].ok, items[f"mocap {body}"].detail
        assert " Hz, age " in items[f"mocap {body}"].detail
    assert processes_mentioning(str(path)) == []


def test_check_fails_only_the_body_the_mocap_does_not_stream(tmp_path):
    """backend = "motioncapture" with a Motive that streams ugv1 but not uav1's rigid
    body: uav1's mocap item fails (no pose), ugv1's passes."""
    from gcs.processes.check import run_check

    with natnet.NatNetServer(rate_hz=120.0) as motive:
        motive.set_body("ugv1", (-2.0, 0.15, 0.2), (0.0, 0.0, 0.0, 1.0))  # Motive's Y-up frame
        cfg, path = _motive_config(tmp_path, motive, connect_timeout_s=5.0)
        items = {i.name: i for i in run_check(cfg, config_path=path)}
    assert items["mocap ugv1"].ok, items["mocap ugv1"].detail
    assert not items["mocap uav1"].ok and "no pose" in items["mocap uav1"].detail, items["mocap uav1"].detail
    assert processes_mentioning(str(path)) == []
